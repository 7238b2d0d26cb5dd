"""common/ops.py: the limiter counts what it held back, the waiting warning repeats at its pace
and stops when heard from, a helper-thread call hands back its value or its exception."""
import json
import logging
import threading

import pytest

from common.ops import Call, Limiter, StillWaiting, ThrottledLog, append_event, write_csv
from helpers import Clock


def test_the_limiter_lets_one_through_per_period_and_counts_the_ones_held_back():
    clock = Clock()
    limit = Limiter(1.0, clock)
    assert limit("bad") == 1  # the first stands for itself
    assert [limit("bad") for _ in range(5)] == [0] * 5
    assert limit("other") == 1  # each kind has its own period
    clock.t += 0.999
    assert limit("bad") == 0
    clock.t += 0.001
    assert limit("bad") == 7  # itself and the six held back
    clock.t += 5.0
    assert limit("bad") == 1  # nothing held back since


def test_the_throttled_log_says_how_many_lines_it_held_back(caplog):
    clock = Clock()
    say = ThrottledLog(logging.getLogger("test-ops"), 60.0, clock)
    with caplog.at_level(logging.WARNING, "test-ops"):
        assert say(logging.WARNING, "dropped %s", "a")
        for what in "bcd":
            assert not say(logging.WARNING, "dropped %s", what)
        clock.t += 60.0
        assert say(logging.ERROR, "failed %d", 5)
    assert [r.getMessage() for r in caplog.records] == ["dropped a", "failed 5 (3 more like it since the last)"]
    assert caplog.records[1].levelno == logging.ERROR


def test_the_waiting_warning_comes_after_the_silence_then_at_its_pace_until_heard():
    clock = Clock()
    warned = []
    w = StillWaiting(warned.append, 5.0, every_s=30.0, clock=clock)
    clock.t += 4.9
    assert not w.check()
    clock.t += 0.1
    assert w.check() and warned == [pytest.approx(5.0)]
    clock.t += 29.0
    assert not w.check()  # not again before every_s
    clock.t += 1.0
    assert w.check() and warned[-1] == pytest.approx(35.0)
    w.heard()
    clock.t += 4.0
    assert not w.check() and len(warned) == 2  # the silence starts again
    w.heard(clock.t - 100.0)  # an older time than the last heard changes nothing
    clock.t += 1.0
    assert not w.check()
    clock.t += 25.0  # 30 s since the last warning, silent for 30 s
    assert w.check() and warned[-1] == pytest.approx(30.0)
    assert not StillWaiting(warned.append, 0.0, clock=clock).check()  # 0: never


def test_the_waiting_warning_thread_warns_and_stops():
    warned = threading.Event()
    w = StillWaiting(lambda s: warned.set(), 0.05).start()
    assert warned.wait(5.0)
    w.stop()


def test_a_call_on_a_helper_thread_gives_its_value_or_raises_its_exception():
    gate = threading.Event()
    call = Call(lambda: gate.wait() and 42, "test-call")
    assert not call.wait(0.05)  # still running
    gate.set()
    assert call.wait(5.0) and call.result() == 42 and call.error is None

    def boom():
        raise KeyboardInterrupt("in the helper")

    failed = Call(boom, "test-call")
    assert failed.wait(5.0) and isinstance(failed.error, KeyboardInterrupt)
    with pytest.raises(KeyboardInterrupt, match="in the helper"):
        failed.result()


def test_events_are_appended_one_json_line_each_and_tables_written_with_their_header(tmp_path):
    path = tmp_path / "events.jsonl"
    append_event(path, "started", spec={"a": 1})
    append_event(path, "stopped", where=tmp_path)
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert [e["event"] for e in lines] == ["started", "stopped"]
    assert lines[0]["spec"] == {"a": 1} and lines[1]["where"] == str(tmp_path) and lines[1]["time"] > 1e9
    write_csv(tmp_path / "t.csv", ["a", "b"], [[1, "x"], [2, "y,z"]])
    assert (tmp_path / "t.csv").read_bytes() == b'a,b\r\n1,x\r\n2,"y,z"\r\n'


def test_a_worker_no_job_answers_warns_that_it_is_not_connected(caplog):
    from worker.loop import NoJobWatch

    watch = NoJobWatch(["tcp/192.0.2.1:7447"], 0.05)
    with caplog.at_level(logging.WARNING, "worker"):
        watch.start()
        try:
            for _ in range(100):
                if caplog.records:
                    break
                threading.Event().wait(0.05)
        finally:
            watch.stop()
    text = caplog.records[0].getMessage()
    assert text.startswith("no job answered for 0 s: not connected to a router at tcp/192.0.2.1:7447"), text
