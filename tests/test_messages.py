"""Messages round-trip, every malformed one is refused with a reason, and the wire layer
compiles nothing."""
import subprocess
import sys

import msgpack
import numpy as np
import pytest

from common.model.params import ModelParams
from common.wire.codec import ProtocolError
from common.wire.envelope import VERSION, Item, NoWork, Request, Result, decode_reply
from common.wire.tmaze import (MAX_ITEM_AGENT_STEPS, EpisodesPayload, EpisodeOutcomes, GAPayload, GAScores,
                               max_units_episodes, max_units_ga)

LEASE = bytes(range(16))


def ga_chunk(n=3):
    g = np.random.default_rng(0).uniform(-1, 1, (n, 360))
    return GAPayload(g, {"task1": np.arange(1, 11), "task2": np.arange(11, 21),
                       "task3": np.arange(1, 21).reshape(10, 2)}, ModelParams(t_max=300))


def ga_item(n=3):
    return Item("j1", 5, 4, LEASE, "ga", ga_chunk(n).encode())


def _tamper(msg: bytes, **changes) -> bytes:
    obj = msgpack.unpackb(msg, raw=False)
    obj.update(changes)
    return msgpack.packb(obj, use_bin_type=True)


def test_envelopes_and_payloads_round_trip():
    it = decode_reply(ga_item().encode())
    assert isinstance(it, Item) and (it.job, it.item, it.batch, it.lease, it.kind) == ("j1", 5, 4, LEASE, "ga")
    chunk = GAPayload.decode(it.body)
    assert np.array_equal(chunk.genomes, ga_chunk().genomes) and chunk.params == ModelParams(t_max=300)
    assert np.array_equal(chunk.arrangements["task3"], np.arange(1, 21).reshape(10, 2)) and chunk.maze is None
    ep = EpisodesPayload(chunk.genomes, np.array([0, 2]), np.array([3, 0]), np.array([0, 4]), np.full((2, 12), 0.5),
                      ModelParams(), "maze text")
    back = EpisodesPayload.decode(ep.encode())
    assert np.array_equal(back.genome_index, [0, 2]) and np.array_equal(back.right, [0, 4]) and back.maze == "maze text"
    res = Result("j1", 5, 4, LEASE, "ok", agent_steps=10, elapsed_s=0.5, body=GAScores(np.array([[1, 2, 3, 6]])).encode())
    req = Request.decode(Request("w1", res).encode())
    assert req.worker == "w1" and req.result.lease == LEASE and req.result.batch == 4
    assert np.array_equal(GAScores.decode(req.result.body).scores, [[1, 2, 3, 6]])
    out = EpisodeOutcomes(np.array([0, 1, 2], np.int8), np.array([5, 6, 7]), np.array([0, 1, 0]), np.array([0, 1, 3], np.int8))
    assert np.array_equal(EpisodeOutcomes.decode(out.encode()).perceived, [0, 1, 3])
    assert isinstance(decode_reply(NoWork("j1", 30).encode()), NoWork)


def test_a_results_agent_steps_travel_under_the_wire_key_work():
    """`Result.agent_steps` is the Python name; on the wire it is still `work` (PROTOCOL.md section
    0), byte for byte as before the rename, so older and newer peers read each other's results."""
    res = Result("j1", 5, 4, LEASE, "ok", agent_steps=1234, elapsed_s=0.5, body=b"rows")
    data = Request("w1", res).encode()
    wire = msgpack.unpackb(data, raw=False)["result"]
    assert wire["work"] == 1234 and "agent_steps" not in wire
    assert list(wire) == ["job", "item", "batch", "lease", "kind", "work", "elapsed_s", "body", "error"]
    old = {"job": "j1", "item": 5, "batch": 4, "lease": LEASE, "kind": "ok", "work": 1234, "elapsed_s": 0.5,
           "body": b"rows", "error": ""}  # what a peer from before the rename sends
    old_request = msgpack.packb({"v": VERSION, "t": "req", "worker": "w1", "wait": False, "result": old,
                                 "auth": [], "to": None}, use_bin_type=True)
    assert data == old_request
    assert Request.decode(old_request).result.agent_steps == 1234
    assert Result.from_obj(old) == res
    told = Result("j1", 5, 4, LEASE, "ok", agent_steps=1234, elapsed_s=0.5, body=b"rows", simulated=600)
    wire = msgpack.unpackb(Request("w1", told).encode(), raw=False)["result"]
    assert wire["simulated"] == 600 and Request.decode(Request("w1", told).encode()).result.simulated == 600
    assert Result.from_obj(old).simulated == 0  # not told


@pytest.mark.parametrize("data", [b"", b"\x00garbage\xff", ga_item().encode()[:-7], msgpack.packb([1, 2]),
                                  msgpack.packb({"v": 99, "t": "item"}), msgpack.packb({"v": 2, "t": "what"}),
                                  msgpack.packb({"v": True, "t": "req", "worker": "w"}),  # True is not version 1
                                  msgpack.packb({str(k): k for k in range(100_000)})])  # a huge map
def test_garbage_truncated_huge_and_wrong_version_are_refused(data):
    with pytest.raises(ProtocolError):
        decode_reply(data)
    with pytest.raises(ProtocolError):
        Request.decode(data)


def test_wrong_genome_length_nan_genes_and_bad_leases_are_refused():
    body = ga_chunk(2).encode()
    with pytest.raises(ProtocolError, match="bytes"):
        GAPayload.decode(_tamper(body, genomes=b"\x00" * (359 * 8 * 2)))
    bad = np.zeros((2, 360))
    bad[1, 7] = np.nan
    with pytest.raises(ProtocolError, match="NaN"):
        GAPayload.decode(_tamper(body, genomes=bad.tobytes()))
    with pytest.raises(ProtocolError):
        GAPayload.decode(_tamper(body, n=-1))
    with pytest.raises(ProtocolError, match="model parameters"):
        GAPayload.decode(_tamper(body, params={"t_max": 10**9}))  # past the bound every part obeys
    with pytest.raises(ProtocolError, match="model parameters"):
        GAPayload.decode(_tamper(body, params={"gamma": 1.0}))
    item = ga_item().encode()
    with pytest.raises(ProtocolError, match="lease"):
        Item.decode(_tamper(item, lease=b"short"))
    with pytest.raises(ProtocolError, match="job id"):
        Item.decode(_tamper(item, job="a/b"))


def test_items_past_their_work_budget_are_refused():
    """No client can ask a worker for more than MAX_ITEM_AGENT_STEPS, and the clients' own
    item sizes stay inside it for every setting the CLI accepts."""
    big = EpisodesPayload(np.zeros((1, 360)), np.zeros(100, int), np.zeros(100, int), np.zeros(100, int),
                       np.full((100, 12), 0.5), ModelParams(t_max=10_000))
    obj = msgpack.unpackb(big.encode(), raw=False)
    n = MAX_ITEM_AGENT_STEPS // 10_000 + 1
    obj.update(e=n, gi=b"\x00" * 4 * n, left=b"\x00" * 2 * n, right=b"\x00" * 2 * n, x0=b"\x00" * 96 * n)
    with pytest.raises(ProtocolError):
        EpisodesPayload.decode(msgpack.packb(obj, use_bin_type=True))
    # the costly item of issue 36's rogue (about 2 x 10^9 agent-steps: 6,667 genomes of 30 trials of
    # 10,000 steps) is refused at its decode, before anything is built
    rng = np.random.default_rng(1)
    costly = GAPayload(rng.uniform(-1, 1, (6667, 360)), {"task1": np.ones(10, int), "task2": np.ones(10, int),
                                                         "task3": np.ones((10, 2), int)}, ModelParams(t_max=10_000))
    with pytest.raises(ProtocolError, match="agent-steps"):
        GAPayload.decode(costly.encode())
    assert max_units_ga(1000, 10_000) >= 1 and max_units_ga(1000, 10_000) * 3000 * 10_000 <= MAX_ITEM_AGENT_STEPS
    assert max_units_episodes(10_000) * 10_000 <= MAX_ITEM_AGENT_STEPS


def test_the_largest_episodes_item_fits_one_message():
    """A sweep's items are cut small enough to send: at short t_max the episode bound (10^6,
    about 104 MB) would not fit a 64 MiB message, so the item size is held below it too."""
    from common.wire.codec import MAX_MESSAGE_BYTES
    from common.wire.tmaze import EpisodeWork

    n = 1_000_000
    genomes = np.zeros((200, 360))
    work = EpisodeWork(EpisodesPayload(genomes, np.zeros(n, int), np.ones(n, int), np.zeros(n, int),
                                       np.full((n, 12), 0.5), ModelParams(t_max=10)))
    assert work.max_units < n
    body = work.body(0, work.max_units)
    assert len(body) <= MAX_MESSAGE_BYTES
    assert EpisodesPayload.decode(body).genome_index.shape == (work.max_units,)


def test_results_with_wrong_shapes_or_inconsistent_scores_are_refused():
    with pytest.raises(ProtocolError, match="total"):
        GAScores.decode(GAScores(np.array([[1, 2, 3, 7]])).encode())
    with pytest.raises(ProtocolError):
        GAScores.decode(_tamper(GAScores(np.array([[1, 2, 3, 6]])).encode(), scores=b"\x01\x02"))
    good = Result("j", 1, 1, LEASE, "ok", agent_steps=1, elapsed_s=0.1).to_obj()
    for bad in (dict(good, elapsed_s=float("nan")), dict(good, elapsed_s=1e300), dict(good, work=-3),
                dict(good, kind="maybe"), dict(good, lease=b"")):
        with pytest.raises(ProtocolError):
            Result.from_obj(bad)
    with pytest.raises(ProtocolError):
        EpisodeOutcomes.decode(_tamper(EpisodeOutcomes(np.array([3], np.int8), np.array([1]), np.array([0]),
                                                       np.array([0], np.int8)).encode()))


def test_the_wire_imports_neither_numba_nor_the_kernel():
    """Decoding a message on the coordinator must not compile anything."""
    code = ("import sys; import common.wire.envelope, common.wire.tmaze, common.wire.keys, common.wire.zconfig, "
            "common.wire.codec; import coordinator.pool.queue, coordinator.router; "
            "bad = [m for m in ('numba', 'llvmlite', 'common.model.kernel', 'common.model.evaluate') if m in sys.modules]; "
            "print(','.join(bad) or 'clean')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "clean"


def test_layers_import_downward_only():
    """common/ imports neither the coordinator nor the worker, and the coordinator not the
    worker (the compute function both use lives in common/)."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    above = {"common": ("coordinator", "worker"), "coordinator": ("worker",)}
    found = []
    for layer, banned in above.items():
        for f in sorted((root / layer).rglob("*.py")):
            for node in ast.walk(ast.parse(f.read_text(), str(f))):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else []
                found += [f"{f.relative_to(root)}: {n}" for n in names if n.split(".")[0] in banned]
    assert found == []


def test_offspring_items_round_trip_and_bad_fields_are_refused():
    from common.wire.tmaze import OffspringPayload

    arr = {"task1": np.arange(1, 4), "task2": np.arange(4, 6), "task3": np.array([[1, 2]])}
    it = OffspringPayload(bytes(range(32)), 10, -5, 7, 0.01, 990, 10, bytes(32), arr, ModelParams(t_max=300), "maze text")
    back = OffspringPayload.decode(it.encode())
    assert (back.parents, back.n_parents, back.seed, back.generation, back.scale, back.start, back.n, back.last,
            back.params, back.maze) == (it.parents, 10, -5, 7, 0.01, 990, 10, bytes(32), it.params, "maze text")
    assert all(np.array_equal(back.arrangements[k], arr[k]) for k in arr)
    body = it.encode()
    for field, value, why in (("parents", b"short", "digest"), ("last", bytes(31), "digest"), ("n", 0, "row"), ("e", 0, "parent"),
                              ("scale", float("nan"), "scale"), ("scale", -1.0, "scale"), ("seed", 2**63, "int64"),
                              ("n", 10**9, "outside"), ("params", {"t_max": 10**9}, "model parameters")):
        with pytest.raises(ProtocolError, match=why):
            OffspringPayload.decode(_tamper(body, **{field: value}))
    with pytest.raises(ProtocolError, match="does not match"):
        it.parents_of(np.zeros((10, 360)).tobytes())


def test_requests_and_proofs_name_the_session_they_are_for():
    """`Request.to` and `Proof.to` name a Zenoh session (lowercase hex) or none; a request is for
    the session it names, and a job finds the proof of its own session among several for its id."""
    from common.wire.envelope import Credential, Proof

    cred, other = Credential(7, bytes(16)), Credential(7, bytes(range(16)))
    mine, theirs = "2659641953b982714d1524b04912b50e", "7641b9bd45e03e2aeabb60aeb7c025c5"
    req = Request.decode(Request("w1", auth=[Proof.make("j1", other, 3, theirs), Proof.make("j1", cred, 4, mine)],
                                 to=mine).encode())
    assert req.to == mine and req.for_session(mine) and not req.for_session(theirs)
    p = req.proof("j1", mine)
    assert p.to == mine and p.n == 4 and p.valid(cred.key)
    assert req.proof("j1", "abc") is None  # both proofs name another session
    old = Request.decode(Request("w1", auth=[Proof.make("j1", cred, 1)]).encode())  # no session named: any
    assert old.to is None and old.for_session(mine) and old.proof("j1", mine).n == 1
    for bad in ("", "ABC", "x" * 10, "a" * 33, 5, True, ["a"]):
        with pytest.raises(ProtocolError, match="session id"):
            Request.decode(_tamper(Request("w1").encode(), to=bad))
        raw = msgpack.unpackb(Request("w1", auth=[Proof.make("j1", cred, 1)]).encode(), raw=False)
        raw["auth"][0]["to"] = bad
        with pytest.raises(ProtocolError, match="session id"):
            Request.decode(msgpack.packb(raw, use_bin_type=True))


def test_local_identities_round_trip_and_a_malformed_value_is_refused():
    """The identities a job gives the workers it starts (in their environment): encoded and
    decoded as they were; anything else is a ProtocolError the worker reports and ignores."""
    from common.wire.envelope import Credential, LocalIdentity

    ids = [LocalIdentity("job-1", "a1b2c3", Credential(7, bytes(range(16)))),
           LocalIdentity("job-1", "a1b2c3", Credential(8, bytes(16)))]
    assert LocalIdentity.decode_all(LocalIdentity.encode_all(ids)) == ids
    for bad in ("", "{", "{}", "[1]", '[{"job": "j", "id": 1, "key": "00"}]',
                '[{"job": "j", "session": "a1", "id": 1, "key": "zz"}]',
                '[{"job": "a/b", "session": "a1", "id": 1, "key": "' + "00" * 16 + '"}]',
                '[{"job": "j", "session": "A1", "id": 1, "key": "' + "00" * 16 + '"}]',
                '[{"job": "j", "session": "a1", "id": -1, "key": "' + "00" * 16 + '"}]'):
        with pytest.raises(ProtocolError):
            LocalIdentity.decode_all(bad)
