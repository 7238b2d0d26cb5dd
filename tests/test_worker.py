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
