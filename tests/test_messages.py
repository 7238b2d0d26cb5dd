"""Messages round-trip, and every malformed one is refused with a reason."""
import msgpack
import numpy as np
import pytest

from common.messages import (NoWork, ProtocolError, WorkItem, WorkRequest, WorkResult, decode_reply)


def ga_item(n=3):
    g = np.random.default_rng(0).uniform(-1, 1, (n, 360))
    return WorkItem(job="j1", item=5, kind="ga", genomes=g, generation=4,
                    arrangements={"task1": np.arange(1, 11), "task2": np.arange(11, 21),
                                  "task3": np.arange(1, 21).reshape(10, 2)})


def test_items_results_and_requests_round_trip():
    it = ga_item()
    back = decode_reply(it.encode())
    assert isinstance(back, WorkItem) and np.array_equal(back.genomes, it.genomes)
    assert back.generation == 4 and np.array_equal(back.arrangements["task3"], it.arrangements["task3"])
    ep = WorkItem(job="j", item=1, kind="episodes", genomes=it.genomes, genome_index=np.array([0, 2]),
                  left=np.array([3, 0]), right=np.array([0, 4]), x0=np.full((2, 12), 0.5))
    back = WorkItem.decode(ep.encode())
    assert np.array_equal(back.genome_index, [0, 2]) and np.array_equal(back.right, [0, 4])
    res = WorkResult(job="j1", item=5, kind="ga", agent_steps=10, elapsed_s=0.5, generation=4,
                     scores=np.array([[1, 2, 3, 6]]))
    req = WorkRequest.decode(WorkRequest("w1", res).encode())
    assert req.worker == "w1" and np.array_equal(req.result.scores, [[1, 2, 3, 6]])
    assert isinstance(decode_reply(NoWork("j1", 30).encode()), NoWork)


@pytest.mark.parametrize("data", [b"", b"\x00garbage\xff", ga_item().encode()[:-7], msgpack.packb([1, 2]),
                                  msgpack.packb({"v": 99, "t": "item"}), msgpack.packb({"v": 1, "t": "what"})])
def test_garbage_truncated_and_wrong_version_are_refused(data):
    with pytest.raises(ProtocolError):
        decode_reply(data)
    with pytest.raises(ProtocolError):
        WorkRequest.decode(data)


def _tamper(msg: bytes, **changes) -> bytes:
    obj = msgpack.unpackb(msg, raw=False)
    obj.update(changes)
    return msgpack.packb(obj, use_bin_type=True)


def test_wrong_genome_length_and_nan_genes_are_refused():
    raw = ga_item(2).encode()
    with pytest.raises(ProtocolError, match="bytes"):
        WorkItem.decode(_tamper(raw, genomes=b"\x00" * (359 * 8 * 2)))
    bad = np.zeros((2, 360))
    bad[1, 7] = np.nan
    with pytest.raises(ProtocolError, match="NaN"):
        WorkItem.decode(_tamper(raw, genomes=bad.tobytes()))
    with pytest.raises(ProtocolError):
        WorkItem.decode(_tamper(raw, n=-1))
    with pytest.raises(ProtocolError):
        WorkItem.decode(_tamper(raw, kind="bogus"))


def test_results_with_wrong_shapes_or_inconsistent_scores_are_refused():
    good = WorkResult(job="j", item=1, kind="ga", agent_steps=1, elapsed_s=0.1, generation=1,
                      scores=np.array([[1, 2, 3, 6]]))
    obj = good.to_obj()
    bad_total = dict(obj, scores=np.array([[1, 2, 3, 7]], dtype="<i8").tobytes())
    with pytest.raises(ProtocolError, match="total"):
        WorkResult.from_obj(bad_total)
    with pytest.raises(ProtocolError):
        WorkResult.from_obj(dict(obj, scores=b"\x01\x02"))
    with pytest.raises(ProtocolError):
        WorkResult.from_obj(dict(obj, elapsed_s=float("nan")))
    with pytest.raises(ProtocolError):
        WorkResult.from_obj(dict(obj, agent_steps=-3))
