"""tests/repeat_report.py, the tally of `bash tests/run --repeat N`: a failure is counted in
every run it happened in, and a run with no report counts as failed."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import repeat_report  # noqa: E402

PASSED = '<testsuites><testsuite><testcase classname="tests.test_a" name="test_ok"/></testsuite></testsuites>'
FAILED = ('<testsuites><testsuite><testcase classname="tests.test_a" name="test_ok"/>'
          '<testcase classname="tests.test_b" name="test_flaky[2]"><failure message="assert 1 == 2">trace'
          '</failure></testcase></testsuite></testsuites>')


def test_failures_are_counted_by_run(tmp_path, capsys):
    for i, text in enumerate([FAILED, PASSED, FAILED], 1):
        (tmp_path / f"run-{i}.xml").write_text(text)
    assert repeat_report.main(tmp_path, 3) == 1
    out = capsys.readouterr().out
    assert "FAILED 2 of 3: tests.test_b::test_flaky[2] (runs 1, 3): assert 1 == 2" in out


def test_every_run_passed(tmp_path, capsys):
    for i in (1, 2):
        (tmp_path / f"run-{i}.xml").write_text(PASSED)
    assert repeat_report.main(tmp_path, 2) == 0
    assert "every run passed" in capsys.readouterr().out


def test_a_run_without_a_report_is_a_failure(tmp_path, capsys):
    (tmp_path / "run-1.xml").write_text(PASSED)
    assert repeat_report.main(tmp_path, 2) == 1
    assert "run 2: no report" in capsys.readouterr().out
