import signal
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))  # `import reference`

import pytest  # noqa: E402

# A suite started in the background (`cmd &`, nohup) inherits an ignored SIGINT, and an ignored
# signal stays ignored through exec: every process a test starts would then ignore Ctrl-C, and
# the tests that stop one with SIGINT would wait for ever.  With a handler here, exec gives the
# children the default again, as in a terminal.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture
def procs(tmp_path):
    """Processes a test starts (helpers.Procs), every one stopped at the end."""
    from helpers import Procs

    ps = Procs(tmp_path)
    yield ps
    ps.close()
