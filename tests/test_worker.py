"""The worker's handling of one item: errors become error results, and an item that runs over
its time budget is reported and ends the process's service."""
import time

import numpy as np
import pytest

from common.model.params import ModelParams
from common.wire.envelope import Item
from common.wire.tmaze import EpisodeBatch, EpisodeOutcomes, GAChunk
from worker.compute import prepare
from worker.loop import OverBudget, run_item


def item(kind="episodes", body=b""):
    return Item("j", 3, 1, bytes(range(16)), kind, body)


def test_an_item_is_computed_and_its_budget_follows_from_its_size():
    g = np.random.default_rng(2).uniform(-0.3, 0.3, (2, 360))
    ep = EpisodeBatch(g, np.array([0, 1]), np.array([3, 0]), np.array([0, 4]), np.full((2, 12), 0.5), ModelParams(t_max=300))
    run, steps = prepare("episodes", ep.encode())
    assert steps == 2 * 300
    res = run_item(prepare, item(body=ep.encode()))
    assert res.kind == "ok" and res.lease == bytes(range(16)) and res.work > 0
    assert len(EpisodeOutcomes.decode(res.body).judgment) == 2
    chunk = GAChunk(g, {"task1": np.arange(1, 4), "task2": np.arange(1, 3), "task3": np.ones((1, 2), int)}, ModelParams())
    assert prepare("ga", chunk.encode())[1] == 2 * 6 * 500


def test_bad_items_become_error_results():
    res = run_item(prepare, item("ga", b"\x00junk"))
    assert res.kind == "error" and "ProtocolError" in res.error
    assert "unknown payload kind" in run_item(prepare, item("nonsense")).error

    def failing(kind, body):
        def run():
            raise FloatingPointError("boom")
        return run, 10

    assert "FloatingPointError: boom" in run_item(failing, item()).error


def test_an_item_over_its_budget_is_reported_as_an_error():
    def slow(kind, body):
        return (lambda: (time.sleep(3), (b"", 1))[1]), 1000

    with pytest.raises(OverBudget) as over:
        run_item(slow, item(), base_s=0.2, rate=1e6)
    res = over.value.args[0]
    assert res.kind == "error" and "time budget" in res.error and res.lease == bytes(range(16))
