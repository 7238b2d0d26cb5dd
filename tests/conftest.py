import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))  # `import reference`

import pytest  # noqa: E402


@pytest.fixture
def procs(tmp_path):
    """Processes a test starts (helpers.Procs), every one stopped at the end."""
    from helpers import Procs

    ps = Procs(tmp_path)
    yield ps
    ps.close()
