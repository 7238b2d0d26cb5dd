"""A job's worker key (issue 36): a worker started by hand with the run's `worker.key` proves it
without sending it and is trusted as one of the job's own (no probation, nothing computed twice);
a worker with a wrong key is not trusted and serves nothing; a keyed worker takes no item from
a job that does not prove the key back (a rogue answering on the job's key gets nothing from it).
Every run's history equals an undisturbed run's."""
import json
import os
import stat
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common.wire.envelope import (Credential, Item, NoWork, ProtocolError, Proof, Request, member_mac)  # noqa: E402
from common.wire.jobkey import KeyFileError, key_at, read_key  # noqa: E402
from helpers import assert_same_run, free_port, reference_run  # noqa: E402

RUN = ["--name", "kw", "--seed", "31", "--population", "120", "--generations", "15"]
reference = reference_run(RUN)

KEY = bytes(range(32))
ZID = "2659641953b982714d1524b04912b50e"


def test_the_key_file_is_made_once_for_its_user_only_and_bad_files_are_refused(tmp_path):
    path = tmp_path / "worker.key"
    key = key_at(path)
    assert len(key) == 32 and key_at(path) == key == read_key(path)  # made once, then read
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    for text in ("", "zz" * 32, "ab" * 31, "ab" * 33):
        (tmp_path / "bad").write_text(text)
        with pytest.raises(KeyFileError, match="does not hold a worker key"):
            read_key(tmp_path / "bad")
    with pytest.raises(KeyFileError, match="cannot read"):
        read_key(tmp_path / "absent")


def test_member_proofs_and_acks_round_trip_and_old_messages_stay_the_same_bytes():
    cred = Credential(7, bytes(16))
    plain = Proof.make("j1", cred, 3, ZID)
    keyed = Proof.make("j1", cred, 3, ZID, KEY)
    assert plain.member is None and keyed.member == member_mac(KEY, "j1", 7, ZID, "member")
    assert member_mac(KEY, "j1", 7, ZID, "member") != member_mac(KEY, "j1", 7, ZID, "ack")  # two sides
    assert member_mac(KEY, "j1", 8, ZID, "member") != keyed.member  # bound to one identity
    req = Request.decode(Request("w", auth=[keyed], to=ZID, keyed=True).encode())
    assert req.keyed and req.auth[0].member == keyed.member
    assert b"keyed" not in Request("w", auth=[plain]).encode() and b"member" not in Request("w", auth=[plain]).encode()
    ack = member_mac(KEY, "j1", 7, ZID, "ack")
    it = Item.decode(Item("j1", 1, 1, bytes(16), "ga", b"x", ack=ack).encode())
    assert it.ack == ack and Item.decode(Item("j1", 1, 1, bytes(16), "ga", b"x").encode()).ack is None
    assert NoWork.decode(NoWork("j1", ack=ack).encode()).ack == ack
    import msgpack

    raw = msgpack.unpackb(Request("w", auth=[keyed]).encode(), raw=False)
    raw["auth"][0]["member"] = b"short"
    with pytest.raises(ProtocolError, match="member"):
        Request.decode(msgpack.packb(raw, use_bin_type=True))
    raw = msgpack.unpackb(Request("w", keyed=True).encode(), raw=False)
    raw["keyed"] = "yes"
    with pytest.raises(ProtocolError, match="keyed"):
        Request.decode(msgpack.packb(raw, use_bin_type=True))


def test_an_identity_that_proves_the_key_is_trusted_and_a_wrong_one_stays_on_probation():
    from coordinator.pool.identities import Identities
    from coordinator.pool.peers import Peers
    from coordinator.pool.policy import ItemPolicy

    peers = Peers(ItemPolicy())
    ids = Identities("j1", ZID, peers, key=KEY)
    for job_key, trusted in ((KEY, True), (bytes(32), False), (None, False)):
        ident, cred, _ = ids.of(Request("w"))  # first contact: a credential
        assert cred is not None and ids.ack(ident) is None
        ident, _, _ = ids.of(Request("w", auth=[Proof.make("j1", cred, 1, ZID, job_key)]))
        assert (ident.name in peers.trusted) == trusted
        assert ids.ack(ident) == (member_mac(KEY, "j1", ident.id, ZID, "ack") if trusted else None)
    assert ids.wrong_keys == 1
    keyless = Identities("j2", ZID, Peers(ItemPolicy()))  # a job without a key trusts no member proof
    ident, cred, _ = keyless.of(Request("w"))
    ident, _, _ = keyless.of(Request("w", auth=[Proof.make("j2", cred, 1, ZID, KEY)]))
    assert ident.name not in keyless.peers.trusted and keyless.ack(ident) is None


def test_a_keyed_worker_takes_only_items_whose_job_proves_the_key():
    """A worker's side: an item with the job's ack is taken, one without it (a rogue, or a job
    with another key) is refused after its decode, whatever it carries."""
    from worker.loop import Answers, Credentials

    class Reply:
        def __init__(self, msg, sid):
            class Ok:
                key_expr = "tmaze/job/j1/work"

                class payload:
                    @staticmethod
                    def to_bytes():
                        return msg.encode()
            self.ok, self.err, self.replier_id = Ok, None, type("R", (), {"zid": sid})()

    creds = Credentials(job_key=KEY)
    creds.learn("j1", ZID, Credential(5, bytes(16)))
    good = Item("j1", 1, 1, bytes(16), "ga", b"x", ack=member_mac(KEY, "j1", 5, ZID, "ack"))
    for msg, taken in ((good, 1), (Item("j1", 2, 1, bytes(16), "ga", b"x"), 0),
                       (Item("j1", 3, 1, bytes(16), "ga", b"x", ack=member_mac(bytes(32), "j1", 5, ZID, "ack")), 0)):
        answers = Answers("tmaze/job/*/work", creds=creds)
        answers.feed(Reply(msg, ZID))
        assert len(answers.items) == taken
    unkeyed = Credentials()
    answers = Answers("tmaze/job/*/work", creds=unkeyed)
    answers.feed(Reply(Item("j1", 2, 1, bytes(16), "ga", b"x"), ZID))
    assert len(answers.items) == 1  # without a key, as before


def _key_of(c, out: Path, timeout: float = 120.0) -> Path:
    """The run's worker.key, once the run has made it (and said so in its events)."""
    end = time.time() + timeout
    while True:
        keys = list(out.glob("*/worker.key"))
        if keys and keys[0].stat().st_size:
            return keys[0]
        assert time.time() < end and c.p.poll() is None, c.stderr()
        time.sleep(0.05)


@pytest.mark.slow
def test_keyed_workers_started_by_hand_are_trusted_as_the_jobs_own(reference, procs, tmp_path):
    """`--workers 0` and two workers started by hand with the run's key: nothing of theirs is
    computed again (no probation), the events tell the worker command, and the history is the
    undisturbed run's."""
    port = free_port()
    out = tmp_path / "runs"
    c = procs.coordinator(out, *RUN, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    key = _key_of(c, out)
    procs.worker(port, 1, "--key", str(key))
    procs.worker(port, 1, "--key", str(key))
    assert c.wait(300) == 0, c.stderr()
    summary = json.loads(c.all_lines[-1])["summary"]
    assert summary["workers"] >= 1 and summary["evaluated_in_process"] == 0 and summary["rechecks"] == 0, summary
    assert summary["liars"] == []
    assert_same_run(reference, Path(summary["run_dir"]))
    events = [json.loads(x) for x in (Path(summary["run_dir"]) / "events.jsonl").read_text().splitlines()]
    pool = next(e for e in events if e["event"] == "pool")
    assert pool["worker_command"] == f"worker --connect tcp/127.0.0.1:{port} --key {key}"


@pytest.mark.slow
def test_a_worker_with_a_wrong_key_serves_nothing_and_is_not_trusted(reference, procs, tmp_path):
    """One local worker and one started by hand with another job's key: the stranger gets no
    item (it would not take one), says why, and the history is the undisturbed run's."""
    port = free_port()
    out = tmp_path / "runs"
    wrong = tmp_path / "other.key"
    key_at(wrong)
    c = procs.coordinator(out, *RUN, "--workers", "1", "--listen", f"tcp/127.0.0.1:{port}")
    _key_of(c, out)
    w = procs.worker(port, 1, "--key", str(wrong), "--log-level", "WARNING")
    assert c.wait(300) == 0, c.stderr()
    summary = json.loads(c.all_lines[-1])["summary"]
    assert summary["workers"] == 1 and summary["evaluated_in_process"] == 0, summary  # only the local worker
    assert summary["wrong_keys"] >= 1  # its proofs of the key were counted, and refused
    assert_same_run(reference, Path(summary["run_dir"]))
    w.stop()
    assert "does not prove the worker key" in w.stderr()


def test_the_identities_kept_are_bounded_and_the_ones_that_matter_are_never_forgotten():
    """Past `most` identities the longest silent ones are forgotten, oldest first, never a trusted
    one, a quarantined one or one that holds a lease (issue 36: a flood of fresh identities made
    each new one walk the whole table; now one step)."""
    from coordinator.pool.identities import Identities
    from coordinator.pool.peers import Peers
    from coordinator.pool.policy import ItemPolicy

    peers = Peers(ItemPolicy())
    ids = Identities("j1", ZID, peers, most=5)
    (own,) = ids.local(1)
    liar, _, _ = ids.of(Request("liar"))
    peers.quarantine(liar.name, "lied")
    holder, _, _ = ids.of(Request("holder"))
    peers.hold(holder.name, 1)
    names = []
    for k in range(1000):
        ident, cred, gone = ids.of(Request(f"flood-{k}"))
        names.append(ident.name)
        assert len(ids) <= 5 and cred is not None
    kept = {i.name for i in ids.known.values()}
    assert {f"local-1#{own.cred.id}", liar.name, holder.name} <= kept
    assert kept - {f"local-1#{own.cred.id}", liar.name, holder.name} == set(names[-2:])  # the newest
