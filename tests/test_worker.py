"""The worker's handling of one item: errors become error results, and an item that runs over
its time budget is reported and ends the process's service."""
import time

import numpy as np
import pytest

from common.model.params import ModelParams
from common.wire.envelope import Item
from common.wire.tmaze import EpisodesPayload, EpisodeOutcomes, GAPayload
from common.compute import Job, prepare
from worker.loop import OverBudget, run_item


def item(kind="episodes", body=b""):
    return Item("j", 3, 1, bytes(range(16)), kind, body)


def test_an_item_is_computed_and_its_budget_follows_from_its_size():
    g = np.random.default_rng(2).uniform(-0.3, 0.3, (2, 360))
    ep = EpisodesPayload(g, np.array([0, 1]), np.array([3, 0]), np.array([0, 4]), np.full((2, 12), 0.5), ModelParams(t_max=300))
    assert prepare("episodes", ep.encode()).steps == 2 * 300
    res = run_item(prepare, item(body=ep.encode()))
    assert res.kind == "ok" and res.lease == bytes(range(16)) and res.agent_steps > 0
    assert len(EpisodeOutcomes.decode(res.body).judgment) == 2
    chunk = GAPayload(g, {"task1": np.arange(1, 4), "task2": np.arange(1, 3), "task3": np.ones((1, 2), int)}, ModelParams())
    assert prepare("ga", chunk.encode()).steps == 2 * 6 * 500


def test_bad_items_become_error_results():
    res = run_item(prepare, item("ga", b"\x00junk"))
    assert res.kind == "error" and "ProtocolError" in res.error
    assert "unknown payload kind" in run_item(prepare, item("nonsense")).error

    def failing(kind, body, fetch=None):
        def run():
            raise FloatingPointError("boom")
        return Job([run], lambda parts: parts[0], 10)

    assert "FloatingPointError: boom" in run_item(failing, item()).error


def test_an_item_over_its_budget_is_reported_as_an_error():
    def slow(kind, body, fetch=None):
        return Job([lambda: time.sleep(3)], lambda parts: (b"", 1, 1), 1000)

    with pytest.raises(OverBudget) as over:
        run_item(slow, item(), base_s=0.2, rate=1e6)
    res = over.value.args[0]
    assert res.kind == "error" and "time budget" in res.error and res.lease == bytes(range(16))


def _offspring_item(parents, pop, start, count, arr, generation=4):
    from common.wire.tmaze import OffspringPayload, digest, genome_bytes

    return OffspringPayload(digest(genome_bytes(parents)), len(parents), 9, generation, 0.05, start, count,
                       digest(genome_bytes(pop[start + count - 1])), arr, ModelParams())


def test_offspring_items_score_the_genomes_the_ga_bred():
    """An offspring item (parents by digest, rows rebuilt here) scores exactly what a GA item
    with the same genomes does, for rows among the elites, across them and among children; a
    wrong blob, a blob that cannot be fetched, or rows that rebuild differently are errors."""
    from common.evolve import offspring
    from common.wire.tmaze import OffspringPayload, GAScores, genome_bytes

    rng = np.random.default_rng(5)
    parents = rng.uniform(-0.3, 0.3, (3, 360))
    pop = offspring(parents, 9, 4, 0.05, 0, 12)
    arr = {"task1": np.array([3, 7]), "task2": np.array([12]), "task3": np.array([[2, 9]])}
    blob = genome_bytes(parents)
    fetched = []

    def fetch(d):
        fetched.append(d)
        return blob

    for start, count in ((0, 2), (1, 5), (3, 9), (11, 1)):
        it = _offspring_item(parents, pop, start, count, arr)
        got = run_item(prepare, item("ga-offspring", it.encode()), fetch)
        want = run_item(prepare, item("ga", GAPayload(pop[start:start + count], arr, ModelParams()).encode()))
        assert got.kind == "ok", got.error
        assert np.array_equal(GAScores.decode(got.body).scores, GAScores.decode(want.body).scores)
    assert len(fetched) == 4 and fetched[0] == it.parents
    it = _offspring_item(parents, pop, 3, 4, arr)
    assert "does not match its digest" in run_item(prepare, item(it.kind, it.encode()), lambda d: blob[:-8] + bytes(8)).error
    assert "needs its job's blobs" in run_item(prepare, item(it.kind, it.encode())).error
    other = OffspringPayload(**{**it.__dict__, "scale": 0.06})  # the job bred with another scale
    assert "differ from the job's" in run_item(prepare, item(it.kind, other.encode()), fetch).error


def test_blob_cache_keeps_only_content_that_matches_its_name_and_evicts_the_oldest():
    """A blob reply is kept only if it hashes to the digest asked for (no one can plant other
    parents); a hit asks nobody; past max_bytes the least recently used blob goes."""
    import hashlib
    from types import SimpleNamespace

    from worker.loop import BlobCache

    def reply(data):
        return SimpleNamespace(ok=SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: data), key_expr="k"))

    class Session:
        def __init__(self, answers):
            self.answers, self.asked = answers, []

        def get(self, key, payload=None, timeout=None, consolidation=None):
            self.asked.append(key)
            return [reply(a) for a in self.answers]

    good, forged = b"parents" * 100, b"forged" * 100
    name = hashlib.sha256(good).digest()
    cache = BlobCache(max_bytes=2 * len(good))
    s = Session([forged, good])  # a rogue answers first
    assert cache.get(s, "ns", "job", name) == good
    assert s.asked == [f"ns/job/job/blob/{name.hex()}"]
    assert cache.get(s, "ns", "job", name) == good and len(s.asked) == 1  # a hit
    with pytest.raises(ValueError, match="could not be fetched"):
        cache.get(Session([forged]), "ns", "job", hashlib.sha256(b"x").digest(), timeout=0.1)
    others = [bytes([k]) * len(good) for k in range(2)]
    for o in others:
        cache.get(Session([o]), "ns", "job", hashlib.sha256(o).digest())
    assert name not in cache.data and len(cache.data) == 2  # the oldest went


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def _turns(hand, clock, cost, seconds):
    """Serve `hand` for `seconds` of its clock, each item costing cost[session] seconds, every
    session's hand kept full (a job with work); returns each session's seconds of the worker."""
    got = dict.fromkeys(cost, 0.0)
    end = clock.t + seconds
    while clock.t < end:
        for sid in cost:
            while not hand.by.get(sid) or len(hand.by[sid]) < 2:
                hand.add([(Item(f"job-{sid}", 1, 1, bytes(16), "ga", b""), sid)])
        _, sid = hand.pop()
        clock.t += cost[sid]
        hand.charge(sid, cost[sid])
        got[sid] += cost[sid]
    return got


def test_the_sessions_in_hand_share_the_workers_time_not_its_turns():
    """Issue 36: a session whose items cost 100 times more (a rogue's, within the item bound)
    gets the same share of the worker's time as a job's cheap items, not 100 times more, as
    taking items in turn would give it; its share is its time, whatever it pushes."""
    from worker.loop import Hand

    clock = Clock()
    hand = Hand(clock=clock)
    got = _turns(hand, clock, {"job": 0.01, "rogue": 1.0}, 120.0)
    assert 0.45 < got["job"] / (got["job"] + got["rogue"]) < 0.55, got
    # three sessions: a third each
    clock3 = Clock()
    got3 = _turns(Hand(clock=clock3), clock3, {"a": 0.02, "b": 0.5, "c": 2.0}, 300.0)
    total = sum(got3.values())
    assert all(0.28 < v / total < 0.39 for v in got3.values()), got3


def test_a_session_that_was_away_gets_the_worker_first_and_a_new_one_no_extra_turns():
    """A job back from its generation barrier (the rogue kept the worker meanwhile) is served
    first, until its share catches up; a session first heard starts level with the least served
    one in hand, so making new sessions buys nothing; the time a session took fades (a half-life)."""
    from worker.loop import SHARE_HALF_LIFE_S, Hand

    clock = Clock()
    hand = Hand(clock=clock)
    _turns(hand, clock, {"job": 0.1, "rogue": 1.0}, 20.0)  # both with work: about equal shares
    hand.pop()  # the job's hand runs out: its barrier
    while hand.by.get("job"):
        hand.pop()
    _turns(hand, clock, {"rogue": 1.0}, 5.0)  # the job at its barrier: the rogue alone
    order = []
    for _ in range(4):
        hand.add([(Item("job-rogue", 1, 1, bytes(16), "ga", b""), "rogue")])
        hand.add([(Item("job-job", 1, 1, bytes(16), "ga", b""), "job")])
        _, sid = hand.pop()
        order.append(sid)
        hand.charge(sid, 0.1)
        clock.t += 0.1
    assert order == ["job"] * 4  # its share is still below the rogue's, which took its barrier's 5 s
    least = min(hand.share(s, clock.t) for s in hand.by)
    hand.add([(Item("job-new", 1, 1, bytes(16), "ga", b""), "new")])
    assert hand.share("new", clock.t) == pytest.approx(least) and least > 1.0
    before = hand.share("rogue", clock.t)
    clock.t += SHARE_HALF_LIFE_S
    assert hand.share("rogue", clock.t) == pytest.approx(before / 2)


def test_a_delivery_a_session_holds_up_is_charged_to_it():
    """The wait for a session's answer is its time: a rogue that holds the worker's requests
    until their timeout loses its turns for that long, and the job's are taken first."""
    from common.wire.envelope import Result
    from worker.loop import Hand, Serving

    clock = Clock()
    serving = Serving.__new__(Serving)  # only its hand and its delivery
    serving.hand = Hand(clock=clock)

    def slow(result, job, to):
        clock.t += 10.0
        return [], [], 0

    serving._deliver = slow
    serving.deliver(Result("job-r", 1, 1, bytes(16), "error", error="x"), "job-r", "rogue")
    serving.hand.add([(Item("job-j", 2, 1, bytes(16), "ga", b""), "job"),
                      (Item("job-r", 2, 1, bytes(16), "ga", b""), "rogue")])
    assert serving.hand.share("rogue", clock.t) == pytest.approx(10.0)
    assert serving.hand.pop()[1] == "job"


def test_a_job_that_answers_no_delivery_is_gone_its_items_and_results_dropped(monkeypatch):
    """A coordinator killed (and resumed under a new job id) leaves its items in the workers'
    hands: once a delivery to it has gone unanswered every try, its other items and results are
    dropped instead of each being computed and delivered in vain (a few seconds apiece); an item
    from it later makes it live again."""
    import worker.loop as loop
    from common.wire.envelope import Result
    from worker.loop import Hand, Serving

    monkeypatch.setattr(loop, "ask", lambda *a, **kw: ([], [], 0))
    serving = Serving.__new__(Serving)
    serving.hand = Hand()
    serving.worker_id, serving.keyed, serving.ns = "w", False, "tmaze"
    serving.session = serving.watch = serving.sessions = None
    serving.creds = loop.Credentials()
    serving.stop = type("NoWait", (), {"wait": lambda self, s: False})()
    dead, live = ("job-d", "s1"), ("job-l", "s2")
    serving.hand.add([(Item(dead[0], k, 1, bytes(16), "ga", b""), dead[1]) for k in range(3)]
                     + [(Item(live[0], 9, 1, bytes(16), "ga", b""), live[1])])
    serving.held = {dead: Result(dead[0], 0, 1, bytes(16), "ok", body=b"x")}
    assert serving.deliver(serving.held.pop(dead), *dead) == ([], [], 0)
    assert not serving.hand.holds(dead) and serving.hand.holds(live) and dead in serving.hand.dead
    serving.hand.charge(live[1], 1.0)  # the live job had more of the worker: a wait for the gone one would be due
    assert serving.hand.awaited() is None  # but it is gone: no wait for it
    serving.hand.add([(Item(dead[0], 5, 1, bytes(16), "ga", b""), dead[1])])
    assert dead not in serving.hand.dead
