"""The one progress display (coordinator.progress.Progress) of runs, studies and sweeps: when it
prints, what a terminal receives, and the ETA arithmetic; then each command's thin formatter
on it.  A fake clock and an in-memory stream: no sleeps, no timed assertions."""
import io
import json
import math

import pytest

from coordinator.progress import Progress, eta_s, fmt_duration
from helpers import Clock


def display(tty: bool, quiet: bool = False, tty_s: float = 0.5, plain_s: float = 30.0):
    clock, out = Clock(), io.StringIO()
    return Progress(quiet, tty_s=tty_s, plain_s=plain_s, stream=out, tty=tty, clock=clock), clock, out


# ------------------------------------------------------------------------------ when it prints

def test_not_a_terminal_prints_nothing_before_the_interval_except_the_final_line():
    p, clock, out = display(tty=False)
    for dt in (0.0, 1.0, 29.9):
        clock.t = 1000.0 + dt
        assert not p.show(["early"])
    assert out.getvalue() == ""
    assert p.show(["last"], final=True)
    assert out.getvalue() == "last\n"


def test_not_a_terminal_prints_once_per_interval_counted_from_the_last_line():
    p, clock, out = display(tty=False)
    shown = []
    for s in range(0, 95):  # a show every second for 95 s
        clock.t = 1000.0 + s
        if p.show([f"t={s}"]):
            shown.append(s)
    assert shown == [30, 60, 90]
    assert out.getvalue() == "t=30\nt=60\nt=90\n"


def test_not_a_terminal_joins_several_lines_into_one_log_line():
    p, clock, out = display(tty=False)
    p.show(["run a", "run b", "study: total"], final=True)
    assert out.getvalue() == "run a | run b | study: total\n"


def test_an_infinite_interval_prints_only_forced_and_final_lines():
    p, clock, out = display(tty=False, plain_s=math.inf)
    clock.t += 1e9
    assert not p.show(["never"])
    assert p.show(["forced"], force=True) and p.show(["final"], final=True)
    assert out.getvalue() == "forced\nfinal\n"


@pytest.mark.parametrize("tty", [True, False])
def test_quiet_prints_nothing(tty):
    p, clock, out = display(tty=tty, quiet=True, tty_s=0.0, plain_s=0.0)
    clock.t += 100
    assert not p.due(force=True)
    assert not p.show(["a"]) and not p.show(["b", "c"], force=True) and not p.show(["d"], final=True)
    p.close()
    assert out.getvalue() == ""


def test_a_terminal_redraws_at_most_every_tty_interval():
    p, clock, out = display(tty=True, tty_s=0.5)
    clock.t += 0.25
    assert not p.show(["x"])
    clock.t += 0.25
    assert p.show(["y"])
    clock.t += 0.25
    assert not p.show(["z"]) and p.show(["forced"], force=True)
    assert out.getvalue() == "y\x1b[K\rforced\x1b[K"


# ------------------------------------------------------------------------------ what a terminal receives

def test_a_terminal_redraws_one_line_in_place_and_close_ends_it():
    p, clock, out = display(tty=True, tty_s=0.0)
    p.show(["gen 1"])
    p.show(["gen 2"])
    p.close()
    assert out.getvalue() == "gen 1\x1b[K\rgen 2\x1b[K\n"
    p.close()  # nothing more: no block is drawn
    assert out.getvalue().endswith("gen 2\x1b[K\n")


def test_a_terminal_redraw_moves_the_cursor_up_over_the_previous_block():
    """The cursor rests at the end of a block's last line, so a redraw goes back up to its
    first line: previous line count - 1 lines up, to column 1 (ANSI CPL, ESC [ n F)."""
    p, clock, out = display(tty=True, tty_s=0.0)
    p.show(["a1", "a2", "a3"])
    assert out.getvalue() == "a1\x1b[K\na2\x1b[K\na3\x1b[K"
    n = len(out.getvalue())
    p.show(["b1", "b2", "b3", "b4"])
    assert out.getvalue()[n:] == "\x1b[2F" + "b1\x1b[K\nb2\x1b[K\nb3\x1b[K\nb4\x1b[K"
    n = len(out.getvalue())
    p.show(["c1", "c2"])  # shorter: up over all four, and what is left of them cleared
    assert out.getvalue()[n:] == "\x1b[3F" + "c1\x1b[K\nc2\x1b[K" + "\x1b[J"
    n = len(out.getvalue())
    p.show(["d"])
    assert out.getvalue()[n:] == "\x1b[1F" + "d\x1b[K" + "\x1b[J"


def test_a_final_block_stays_on_screen_and_the_next_starts_below_it():
    p, clock, out = display(tty=True, tty_s=0.0)
    p.show(["sweep a: 5/10"])
    p.show(["sweep a: 10/10"], final=True)
    p.show(["sweep b: 1/10"])
    p.close()
    assert out.getvalue() == "sweep a: 5/10\x1b[K\rsweep a: 10/10\x1b[K\nsweep b: 1/10\x1b[K\n"


def test_stderr_is_the_default_stream(capsys):
    p = Progress(tty=False, plain_s=0.0)
    p.show(["to stderr"])
    cap = capsys.readouterr()
    assert cap.err == "to stderr\n" and cap.out == ""


# ------------------------------------------------------------------------------ ETA arithmetic

def test_eta_is_the_work_left_at_the_pace_since_the_start():
    assert eta_s(100.0, 0, 25, 100, now=110.0) == pytest.approx(30.0)  # 25 in 10 s: 75 in 30 s
    assert eta_s(100.0, 40, 50, 100, now=105.0) == pytest.approx(25.0)  # 10 in 5 s since 40 done
    assert eta_s(100.0, 0, 100, 100, now=150.0) == 0.0
    assert eta_s(100.0, 0, 120, 100, now=150.0) == 0.0  # never negative


def test_eta_is_unknown_before_any_pace():
    assert eta_s(100.0, 10, 10, 100, now=200.0) is None  # nothing done since the start
    assert eta_s(100.0, 0, 5, 100, now=100.0) is None  # no time passed


def test_durations():
    assert [fmt_duration(s) for s in (None, math.nan, math.inf, 0, 59.9, 65, 3599, 3600, 7325)] == \
        ["?", "?", "?", "0m00s", "0m59s", "1m05s", "59m59s", "1h00m", "2h02m"]


# ------------------------------------------------------------------------------ the three formatters

def gen(g, best=10, mean=4.25, workers=2):
    return {"generation": g, "best_total": best, "mean_total": mean, "workers": workers}


def test_a_run_logs_its_first_every_fiftieth_and_last_generation(capsys):
    from coordinator.ga.run import Display

    p, clock, out = display(tty=False, plain_s=math.inf)
    d = Display(False, False, 120, progress=p)
    for g in range(1, 121):
        clock.t += 0.5
        d.generation(gen(g))
    d.close()
    lines = out.getvalue().splitlines()
    assert [x.split()[1] for x in lines] == ["1/120", "50/120", "100/120", "120/120"]
    assert lines[1] == "gen 50/120  best 10  mean 4.2  2.00 gen/s  2 workers  ETA 0m35s"
    assert capsys.readouterr().out == ""  # the display is not data


def test_a_runs_line_names_its_best_agents_class_when_it_is_known():
    from coordinator.ga.run import Display

    p, clock, out = display(tty=False, plain_s=math.inf)
    d = Display(False, False, 10, progress=p)
    asked = []
    d.generation(gen(1, best=3500), lambda: asked.append(1) or "always-left")
    assert out.getvalue() == "gen 1/10  best 3500 (always-left)  mean 4.2  - gen/s  2 workers  ETA ?\n"
    clock.t += 1.0
    d.generation(gen(2, best=3500), lambda: asked.append(2) or "always-left")  # a line not shown...
    assert asked == [1] and out.getvalue().count("\n") == 1  # ...costs no measurement


def test_a_resumed_run_logs_its_first_generation_and_counts_its_pace_from_it():
    from coordinator.ga.run import Display

    p, clock, out = display(tty=False, plain_s=math.inf)
    d = Display(False, False, 100, progress=p)
    for g in range(31, 52):
        clock.t += 1.0
        d.generation(gen(g))
    assert out.getvalue().splitlines() == ["gen 31/100  best 10  mean 4.2  - gen/s  2 workers  ETA ?",
                                           "gen 50/100  best 10  mean 4.2  1.00 gen/s  2 workers  ETA 0m50s"]


def test_a_runs_json_lines_are_data_on_stdout_even_when_quiet(capsys):
    from coordinator.ga.run import Display

    p, clock, out = display(tty=True, quiet=True, tty_s=0.0)
    d = Display(True, True, 10, progress=p)
    recs = [gen(g) for g in (1, 2)]
    for r in recs:
        d.generation(r)
    d.close()
    assert out.getvalue() == ""
    assert capsys.readouterr().out == "".join(json.dumps(r) + "\n" for r in recs)


def test_a_run_redraws_its_line_on_a_terminal():
    from coordinator.ga.run import Display

    p, clock, out = display(tty=True, tty_s=0.0)
    d = Display(False, False, 10, progress=p)
    for g in (1, 2):
        clock.t += 1.0
        d.generation(gen(g))
    d.close()
    assert out.getvalue() == ("gen 1/10  best 10  mean 4.2  - gen/s  2 workers  ETA ?\x1b[K\r"
                              "gen 2/10  best 10  mean 4.2  1.00 gen/s  2 workers  ETA 0m08s\x1b[K\n")


def test_a_run_says_first_where_it_writes_where_its_pool_listens_and_its_pace_starts_with_the_work():
    """The workers' start (a compile, minutes on a busy machine) is not in the ETA: the pace
    counts from the first generation's end."""
    from pathlib import Path

    from coordinator.ga.run import Display

    p, clock, out = display(tty=False, plain_s=math.inf)
    d = Display(False, False, 10, progress=p)
    d.start(Path("runs/tmaze-1"), ["tcp/127.0.0.1:4321"], 2)
    clock.t += 300.0  # compiling
    d.generation(gen(1))
    for g in range(2, 11):
        clock.t += 1.0
        d.generation(gen(g))
    lines = out.getvalue().splitlines()
    assert lines[0] == ("run runs/tmaze-1: pool at tcp/127.0.0.1:4321, 2 local workers; "
                        "`coordinator status runs/tmaze-1` shows it")
    assert lines[1].endswith("- gen/s  2 workers  ETA ?") and lines[-1].startswith("gen 10/10")
    assert "1.00 gen/s" in lines[-1]


class Slot:
    def __init__(self, text):
        self.text = text

    def status(self):
        return self.text


def test_a_study_shows_its_runs_and_total_every_interval_and_at_its_end():
    from coordinator.study.run import StudyProgress

    p, clock, out = display(tty=False, plain_s=30.0)
    s = StudyProgress(False, 200, 20, progress=p)
    slots = [Slot("a gen 5/100"), Slot("b gen 7/100")]
    clock.t += 10
    s.show(slots, 30, 0, 2)
    assert out.getvalue() == ""
    clock.t += 20
    s.show(slots, 80, 0, 2)
    assert s.eta(80) == pytest.approx(60.0)  # 60 generations in 30 s: 120 left
    s.show([], 200, 2, 2, final=True)
    assert out.getvalue().splitlines() == [
        "a gen 5/100 | b gen 7/100 | study: 0/2 runs done, 80/200 generations, 2.00 gen/s, ETA 1m00s",
        "study: 2/2 runs done, 200/200 generations, 6.00 gen/s, ETA 0m00s"]


def test_a_sweep_logs_one_line_at_its_end_and_times_each_sweep_from_its_start():
    from coordinator.analysis.commands import SweepProgress

    p, clock, out = display(tty=False, plain_s=math.inf)
    s = SweepProgress(progress=p)
    clock.t += 100  # before the first sweep: not counted in its pace
    s("default", 0, 1000)
    clock.t += 10
    s("default", 250, 1000)
    assert s.eta() == pytest.approx(30.0) and out.getvalue() == ""
    clock.t += 30
    s("default", 1000, 1000)
    s("task3", 0, 40)
    clock.t += 2
    s("task3", 40, 40)
    s.close()
    assert out.getvalue().splitlines() == ["default: 1,000/1,000 episodes  100.0%  ETA 0m00s",
                                           "task3: 40/40 episodes  100.0%  ETA 0m00s"]
