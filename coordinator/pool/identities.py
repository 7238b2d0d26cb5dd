"""The identities a job gives its workers: a number and a secret key each, handed out in a
credential to a request that brings no valid proof (or, to the workers the job starts itself,
at their start: those are trusted).  A request acts under the identity its proof shows; a proof
that does not check, or whose counter is not above the last (a replay), is refused.  A job with
a worker key (RUN_DIR/worker.key) trusts, as its own, an identity whose proof also shows that
key (`Proof.member`): a member (the user's own workers on other machines); a member proof that
does not check changes nothing (the identity stays on probation).  At most MAX_IDENTS are kept:
past that the longest silent ones that hold nothing are forgotten, never a quarantined or a
trusted one.
"""
from __future__ import annotations

import hmac
import secrets
from collections import OrderedDict
from dataclasses import dataclass, replace

from common.wire.envelope import KEY_BYTES, Credential, LocalIdentity, Request, member_mac

from .peers import Peers

MAX_IDENTS = 10_000  # identities kept; past this, the longest silent one that holds nothing is forgotten


class Refused(ValueError):
    """A request's proof does not hold: the message says why."""


@dataclass(frozen=True)
class Ident:
    """An identity this job gave: its number, secret key, the highest request counter seen, and
    the name it is shown under (the name the worker gave, and the number)."""

    id: int
    key: bytes
    claimed: str
    n: int = 0

    @property
    def name(self) -> str:
        return f"{self.claimed[:180]}#{self.id}"


class Identities:
    def __init__(self, job: str, zid: str, peers: Peers, most: int = MAX_IDENTS, key: bytes | None = None):
        self.job, self.zid, self.peers, self.most = job, zid, peers, most
        self.key = key  # the job's worker key, if it has one
        self.known: OrderedDict[int, Ident] = OrderedDict()  # by number, the most recently heard last
        self.by_claim: dict[str, set[str]] = {}  # a name workers gave -> the identities using it
        self.members: set[int] = set()  # identities that proved the job's key
        self.wrong_keys = 0  # member proofs that did not check
        self.next = 1

    def __len__(self) -> int:
        return len(self.known)

    @property
    def given(self) -> int:
        return self.next - 1

    def of(self, req: Request) -> tuple[Ident, Credential | None, list[str]]:
        """The identity `req` acts under, the credential to hand out if it is new, and the names
        of the identities forgotten to make room for it.  Raises Refused."""
        p = req.proof(self.job, self.zid)
        if p is not None:
            ident = self.known.get(p.id)
            if ident is not None:  # (a proof of an identity forgotten gets a new one)
                if not p.valid(ident.key):
                    raise Refused(f"the proof for identity {p.id} does not check")
                if p.n <= ident.n:
                    raise Refused(f"request counter {p.n} of identity {p.id} is not above the last ({ident.n})")
                ident = self.known[p.id] = replace(ident, n=p.n)
                self.known.move_to_end(p.id)
                if p.member is not None and p.id not in self.members:
                    self._join(ident, p.member)
                return ident, None, []
        ident = self._new(req.worker)
        return ident, Credential(ident.id, ident.key), self._forget()

    def _join(self, ident: Ident, member: bytes) -> None:
        """A proof of identity `ident` shows a member proof: if it checks under the job's key, the
        identity is one of the job's own from now on."""
        if self.key is not None and hmac.compare_digest(member_mac(self.key, self.job, ident.id, self.zid, "member"),
                                                        member):
            self.members.add(ident.id)
            self.peers.trust(ident.name)
        else:
            self.wrong_keys += 1

    def ack(self, ident: Ident) -> bytes | None:
        """The job's answer to a member (its proof of the key), for every reply to it; None for others."""
        if ident.id not in self.members:
            return None
        return member_mac(self.key, self.job, ident.id, self.zid, "ack")

    def is_new(self, req: Request) -> bool:
        """Whether `req` would be given a new identity (it proves none this job knows)."""
        p = req.proof(self.job, self.zid)
        return p is None or p.id not in self.known

    def local(self, n: int) -> list[LocalIdentity]:
        """`n` identities for the worker processes this job starts itself, handed to them at their
        start (never over the network): trusted, so none of their results is computed a second
        time (docs/DEPLOY.md, threat model)."""
        out = []
        for k in range(n):
            ident = self._new(f"local-{k + 1}")
            self.peers.trust(ident.name)
            out.append(LocalIdentity(self.job, self.zid, Credential(ident.id, ident.key)))
        return out

    def _new(self, claimed: str) -> Ident:
        ident = Ident(self.next, secrets.token_bytes(KEY_BYTES), claimed)  # a secret, never seeded
        self.next += 1
        self.known[ident.id] = ident
        self.by_claim.setdefault(ident.claimed, set()).add(ident.name)
        return ident

    def _forget(self) -> list[str]:
        """Keep at most `most` identities: forget the longest silent ones that hold no lease, never
        a quarantined one (it stays refused) nor a trusted one; their names.  The oldest is at the
        head: one that must be kept goes to the tail (it is looked past until all others were), so
        that a new identity costs one step here, not a walk over every identity kept."""
        tries, gone = 0, []
        while len(self.known) > self.most and tries <= 1000:
            tries += 1
            num, ident = next(iter(self.known.items()))
            peer = self.peers.records.get(ident.name)
            if ident.name in self.peers.trusted or ident.name in self.peers.liars or (peer is not None and peer.held):
                self.known.move_to_end(num)
                continue
            del self.known[num]
            self.peers.forget(ident.name)
            gone.append(ident.name)
            names = self.by_claim.get(ident.claimed)
            if names is not None:
                names.discard(ident.name)
                if not names:
                    del self.by_claim[ident.claimed]
        return gone
