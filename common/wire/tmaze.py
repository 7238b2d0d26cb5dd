"""The T-maze payloads the pool carries in its envelopes (common/wire/envelope.py).

    kind "ga"           GAPayload -> GAScores              genomes scored on a generation's arrangements
    kind "ga-offspring" OffspringPayload -> GAScores       the same, genomes rebuilt from their parents
    kind "episodes"     EpisodesPayload -> EpisodeOutcomes given episodes, one outcome each

Every payload is bounded (genomes, episodes and the agent-steps an item can ask for), so no
item a client may send can keep a worker busy or its memory full for long.  A client's whole
batch is a `GAWork` (a generation's genomes) or an `EpisodeWork` (episodes): the `Work` of the
pool client (coordinator/pool/client.py), which cuts it into these payloads within the bounds
(`max_units_ga`, `max_units_episodes`) and reads the results back as rows.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.evolve import MAX_MUTATION, genome_arrangements, offspring
from common.model.genome import GENOME_LEN, N_IN
from common.model.params import MAX_POSITIONS, MAX_T_MAX, MAX_TRIALS, ModelParams, totals
from common.settings import SettingsError, from_mapping, to_mapping

from .codec import MAX_MESSAGE_BYTES, MAX_TEXT, ProtocolError, array, count, digest, get, pack, to_bytes, unpack
from .keys import DIGEST_BYTES

MAX_ITEM_GENOMES = 10_000  # genomes in one item
MAX_ITEM_EPISODES = 1_000_000  # episodes one item may run (memory: about 150 bytes each)
# episodes x t_max of one item: one genome at the largest settings (3 tasks x MAX_TRIALS x
# MAX_T_MAX), about a second of one core if every episode ran to t_max (the pool's items hold
# about 0.25 s of work).  It bounds what a worker gives any one item before starting it: a larger
# one, from whoever, is refused at its decode; and so how long a job may wait for a worker busy
# with another job's item.
MAX_ITEM_AGENT_STEPS = 3 * MAX_TRIALS * MAX_T_MAX


def max_units_ga(trials: int, t_max: int) -> int:
    """The most genomes a GA item may hold (each runs up to 3 x trials episodes of t_max)."""
    per = 3 * trials
    return max(1, min(MAX_ITEM_GENOMES, MAX_ITEM_EPISODES // per, MAX_ITEM_AGENT_STEPS // (per * t_max)))


EPISODE_BYTES = 4 + 2 + 2 + 8 * N_IN  # one episode of an episodes item on the wire: gi, left, right, x0
MESSAGE_ROOM = MAX_TEXT + 64 * 1024  # bytes of a message left for the rest of an item (maze text, envelope)


def max_units_episodes(t_max: int, genome_bytes: int = 0) -> int:
    """The most episodes an item may hold: within the decoders' bounds, and few enough that the
    item, with its `genome_bytes` of genomes, fits one message (10^6 episodes would not)."""
    fit = (MAX_MESSAGE_BYTES - MESSAGE_ROOM - genome_bytes) // EPISODE_BYTES
    return max(1, min(MAX_ITEM_EPISODES, MAX_ITEM_AGENT_STEPS // t_max, fit))


def _params(obj: dict) -> ModelParams:
    raw = get(obj, "params", dict)
    try:
        return from_mapping(ModelParams, raw, "model parameters")
    except SettingsError as exc:
        raise ProtocolError(f"bad model parameters: {exc}") from None


def _maze_text(obj: dict) -> str | None:
    maze = obj.get("maze")
    if maze is not None and (not isinstance(maze, str) or len(maze) > MAX_TEXT):
        raise ProtocolError("field 'maze' must be text (a maze file) or nil")
    return maze


def _genomes(obj: dict, limit: int = MAX_ITEM_GENOMES) -> np.ndarray:
    n = count(obj, "n", limit)
    return array(obj, "genomes", np.float64, (n, GENOME_LEN), finite=True)


def genome_bytes(genomes: np.ndarray) -> bytes:
    """Genomes as they travel and are digested: little-endian float64, row after row."""
    return to_bytes(genomes, np.float64)


def _genome_fields(genomes: np.ndarray) -> dict:
    """The fields `_genomes` reads."""
    return {"n": int(len(genomes)), "genomes": genome_bytes(genomes)}


def _model_fields(params: ModelParams, maze: str | None) -> dict:
    """The fields `_params` and `_maze_text` read."""
    return {"params": to_mapping(params), "maze": maze}


@dataclass(frozen=True)
class DrawnArrangements:
    """Arrangements "per-genome": row i of an item is genome start + i of `generation` of the run
    of `seed`, and draws its own set where it is scored (common/evolve.py
    `genome_arrangements`), so an item carries four integers instead of its genomes' sets."""

    seed: int
    generation: int
    start: int
    trials: int

    def draw(self, count: int, positions: int) -> dict:
        return genome_arrangements(self.seed, self.generation, self.trials, positions, self.start, count)


def _ga_fields(arrangements, params: ModelParams, maze: str | None) -> dict:
    a = arrangements
    head = _model_fields(params, maze)
    if isinstance(a, DrawnArrangements):
        return {**head, "arr": "per-genome", "arr_seed": int(a.seed), "arr_generation": int(a.generation),
                "arr_start": int(a.start), "trials": int(a.trials)}
    return {**head, "k1": len(a["task1"]), "k2": len(a["task2"]), "k3": len(a["task3"]),
            "task1": to_bytes(a["task1"], np.int16), "task2": to_bytes(a["task2"], np.int16),
            "task3": to_bytes(a["task3"], np.int16)}


def _ga_read(obj: dict, n: int) -> tuple[dict | DrawnArrangements, ModelParams, str | None]:
    """(arrangements, params, maze) of a GA payload scoring n genomes, within the item bounds."""
    params = _params(obj)
    mode = obj.get("arr", "shared")
    if mode == "per-genome":
        seed = get(obj, "arr_seed", int)
        if not -2**63 <= seed < 2**63:
            raise ProtocolError("field 'arr_seed' is outside the int64 range")
        k = count(obj, "trials", MAX_TRIALS)
        arr = DrawnArrangements(seed, count(obj, "arr_generation", 2**62), count(obj, "arr_start", 2**62), k)
        k1 = k2 = k3 = k
    elif mode == "shared":
        k1, k2, k3 = (count(obj, k, MAX_TRIALS) for k in ("k1", "k2", "k3"))
        arr = {"task1": array(obj, "task1", np.int16, (k1,), lo=1, hi=MAX_POSITIONS).astype(np.int64),
               "task2": array(obj, "task2", np.int16, (k2,), lo=1, hi=MAX_POSITIONS).astype(np.int64),
               "task3": array(obj, "task3", np.int16, (k3, 2), lo=1, hi=MAX_POSITIONS).astype(np.int64)}
    else:
        raise ProtocolError("field 'arr' must be \"shared\" or \"per-genome\"")
    if n * (k1 + k2 + k3) > MAX_ITEM_EPISODES or n * (k1 + k2 + k3) * params.t_max > MAX_ITEM_AGENT_STEPS:
        raise ProtocolError(f"ga item asks for more than {MAX_ITEM_EPISODES} episodes or "
                            f"{MAX_ITEM_AGENT_STEPS} agent-steps")
    return arr, params, _maze_text(obj)


@dataclass
class GAPayload:
    """Genomes of one generation, scored on its arrangements."""

    genomes: np.ndarray  # (n, 360) float64
    arrangements: dict | DrawnArrangements  # shared {"task1": (k,), "task2": (k,), "task3": (k, 2)}
    params: ModelParams
    maze: str | None = None  # maze file text, None for the built-in maze (stem5-climb53-pair)

    kind = "ga"

    def encode(self) -> bytes:
        return pack({**_genome_fields(self.genomes), **_ga_fields(self.arrangements, self.params, self.maze)})

    @classmethod
    def decode(cls, body: bytes) -> "GAPayload":
        obj = unpack(body, "ga payload")
        genomes = _genomes(obj)
        return cls(genomes, *_ga_read(obj, len(genomes)))


@dataclass
class OffspringPayload:
    """Rows start..start+n-1 of a generation bred from its parents (common/evolve.py
    `offspring`), scored on its arrangements.  The parents travel once per worker and
    generation as a blob of the job (named by its digest, fetched on a cache miss); `last` is
    the digest of the item's last genome as the job computes it (its draws lie deepest in the
    stream), so a worker whose numpy draws differently says so instead of scoring other genomes."""

    parents: bytes  # digest of the parents blob: E x 360 float64 (genome_bytes)
    n_parents: int  # E
    seed: int
    generation: int  # the parents' generation (its mutation draws)
    scale: float  # mutation: U(-scale, scale)
    start: int
    n: int
    last: bytes  # digest of genome_bytes(row start + n - 1)
    arrangements: dict | DrawnArrangements
    params: ModelParams
    maze: str | None = None

    kind = "ga-offspring"

    def encode(self) -> bytes:
        return pack({"parents": bytes(self.parents), "e": int(self.n_parents), "seed": int(self.seed),
                     "generation": int(self.generation), "scale": float(self.scale), "start": int(self.start),
                     "n": int(self.n), "last": bytes(self.last),
                     **_ga_fields(self.arrangements, self.params, self.maze)})

    @classmethod
    def decode(cls, body: bytes) -> "OffspringPayload":
        obj = unpack(body, "ga-offspring payload")
        dig = {k: get(obj, k, bytes) for k in ("parents", "last")}
        if any(len(v) != DIGEST_BYTES for v in dig.values()):
            raise ProtocolError(f"fields 'parents' and 'last' must be {DIGEST_BYTES}-byte digests")
        e = count(obj, "e", MAX_ITEM_GENOMES)
        if e == 0:
            raise ProtocolError("an offspring item needs at least one parent")
        seed = get(obj, "seed", int)
        if not -2**63 <= seed < 2**63:
            raise ProtocolError("field 'seed' is outside the int64 range")
        scale = get(obj, "scale", float)
        if not (np.isfinite(scale) and 0.0 <= scale <= MAX_MUTATION):
            raise ProtocolError(f"field 'scale' must be within 0..{MAX_MUTATION}")
        n = count(obj, "n", MAX_ITEM_GENOMES)
        if n == 0:
            raise ProtocolError("an offspring item needs at least one row")
        return cls(dig["parents"], e, seed, count(obj, "generation", 2**62), scale,
                   count(obj, "start", 2**62), n, dig["last"], *_ga_read(obj, n))

    def parents_of(self, blob: bytes) -> np.ndarray:
        """The parents from their blob, checked against the digest this item names."""
        if digest(blob) != self.parents:
            raise ProtocolError("the parents blob does not match its digest")
        return array({"p": blob}, "p", np.float64, (self.n_parents, GENOME_LEN), finite=True)


@dataclass
class GAScores:
    scores: np.ndarray  # (n, 4) int64: task1, task2, task3, total

    def encode(self) -> bytes:
        return pack({"n": int(len(self.scores)), "scores": to_bytes(self.scores, np.int64)})

    @classmethod
    def decode(cls, body: bytes, bounds: tuple | None = None) -> "GAScores":
        """`bounds` (from `score_bounds`): each task's score must lie within what the score rule
        allows, or the result is refused."""
        obj = unpack(body, "ga result")
        n = count(obj, "n", MAX_ITEM_GENOMES)
        scores = array(obj, "scores", np.int64, (n, 4))
        if n and not (scores[:, 3] == totals(scores[:, :3])).all():
            raise ProtocolError("result scores: total is not task1 + task2 + task3")
        if n and bounds is not None:
            lo, hi = bounds
            bad = (scores[:, :3] < lo) | (scores[:, :3] > hi)
            if bad.any():
                row, task = map(int, np.argwhere(bad)[0])
                raise ProtocolError(f"result scores: task {task + 1} score {int(scores[row, task])} is outside "
                                    f"{int(lo[task])}..{int(hi[task])}, what the score rule allows")
        return cls(scores)


def score_bounds(params: ModelParams, trials: int) -> tuple[np.ndarray, np.ndarray]:
    """The lowest and highest score of each task (`ModelParams.task_range`; task 3 may not run
    at all, which scores 0, inside the range)."""
    lo, hi = params.task_range(trials)
    return np.full(3, lo, dtype=np.int64), np.full(3, hi, dtype=np.int64)


@dataclass
class EpisodesPayload:
    """Episodes e = 0..E-1: genome genomes[genome_index[e]], token L at left[e], R at right[e]
    (0 absent), initial inputs x0[e]."""

    genomes: np.ndarray
    genome_index: np.ndarray
    left: np.ndarray
    right: np.ndarray
    x0: np.ndarray
    params: ModelParams
    maze: str | None = None

    kind = "episodes"

    def encode(self) -> bytes:
        return pack({**_genome_fields(self.genomes), **_model_fields(self.params, self.maze),
                     "e": int(len(self.genome_index)),
                     "gi": to_bytes(self.genome_index, np.int32), "left": to_bytes(self.left, np.int16),
                     "right": to_bytes(self.right, np.int16), "x0": to_bytes(self.x0, np.float64)})

    @classmethod
    def decode(cls, body: bytes) -> "EpisodesPayload":
        obj = unpack(body, "episodes payload")
        params = _params(obj)
        genomes = _genomes(obj)
        e = count(obj, "e", MAX_ITEM_EPISODES)
        if e * params.t_max > MAX_ITEM_AGENT_STEPS:
            raise ProtocolError(f"episodes item asks for more than {MAX_ITEM_AGENT_STEPS} agent-steps")
        n = len(genomes)
        return cls(genomes,
                   array(obj, "gi", np.int32, (e,), lo=0, hi=n - 1).astype(np.int64),
                   array(obj, "left", np.int16, (e,), lo=0, hi=MAX_POSITIONS).astype(np.int64),
                   array(obj, "right", np.int16, (e,), lo=0, hi=MAX_POSITIONS).astype(np.int64),
                   array(obj, "x0", np.float64, (e, N_IN), finite=True), params, _maze_text(obj))


@dataclass
class EpisodeOutcomes:
    judgment: np.ndarray  # (E,) int8: 0 none, 1 left, 2 right
    steps: np.ndarray
    crashes: np.ndarray
    perceived: np.ndarray  # (E,) int8: bit 0 token L, bit 1 token R

    def encode(self) -> bytes:
        return pack({"e": int(len(self.judgment)), "judgment": to_bytes(self.judgment, np.int8),
                     "steps": to_bytes(self.steps, np.int32), "crashes": to_bytes(self.crashes, np.int32),
                     "perceived": to_bytes(self.perceived, np.int8)})

    @classmethod
    def decode(cls, body: bytes) -> "EpisodeOutcomes":
        obj = unpack(body, "episodes result")
        e = count(obj, "e", MAX_ITEM_EPISODES)
        return cls(array(obj, "judgment", np.int8, (e,), lo=0, hi=2),
                   array(obj, "steps", np.int32, (e,), lo=0, hi=MAX_T_MAX),
                   array(obj, "crashes", np.int32, (e,), lo=0, hi=MAX_T_MAX),
                   array(obj, "perceived", np.int8, (e,), lo=0, hi=3))


@dataclass(eq=False)
class GAWork:
    """A generation's genomes as the units of one batch, scored on its arrangements (shared, or
    each row its own: `arrangements` None).  Items carry their rows ("ga": `genomes`, the
    initial and a resumed generation) or name them by the generation's `parents`, a blob, and
    rebuild them where they are scored with mutation `scale` in the draws of generation
    `bred_from` ("ga-offspring": each item names the digest of its last row, rebuilt here with
    the same draws, to check the worker's).  Results: `scores` (n, 4)."""

    n: int
    seed: int
    generation: int
    trials: int
    arrangements: dict | None
    params: ModelParams
    maze: str | None = None
    genomes: np.ndarray | None = None
    parents: np.ndarray | None = None
    scale: float = 0.0
    bred_from: int = 0

    def __post_init__(self):
        self.blobs = {}
        if self.parents is not None:
            if not 0 <= self.bred_from < self.generation:
                raise ValueError(f"a bred generation {self.generation} names its parents' generation, not {self.bred_from}")
            blob = genome_bytes(self.parents)
            self.named = digest(blob)
            self.blobs = {self.named: blob}
        self.kind = GAPayload.kind if self.parents is None else OffspringPayload.kind
        self.max_units = max_units_ga(self.trials, self.params.t_max)
        self.bounds = score_bounds(self.params, self.trials)

    def _arrangements(self, start: int):
        if self.arrangements is not None:
            return self.arrangements
        return DrawnArrangements(self.seed, self.generation, start, self.trials)

    def body(self, start: int, count: int) -> bytes:
        arr = self._arrangements(start)
        if self.parents is None:
            return GAPayload(self.genomes[start:start + count], arr, self.params, self.maze).encode()
        last = digest(genome_bytes(offspring(self.parents, self.seed, self.bred_from, self.scale, start + count - 1, 1)))
        return OffspringPayload(self.named, len(self.parents), self.seed, self.bred_from, self.scale, start, count,
                                last, arr, self.params, self.maze).encode()

    def blank(self) -> dict:
        return {"scores": np.full((self.n, 4), np.iinfo(np.int64).min, dtype=np.int64)}

    def read(self, data: bytes) -> dict:
        return {"scores": GAScores.decode(data, self.bounds).scores}


@dataclass(eq=False)
class EpisodeWork:
    """The episodes of `episodes` as the units of one batch: an item carries every genome and
    its range of the episode arrays.  Results: `judgment`, `steps`, `crashes`, `perceived`."""

    episodes: EpisodesPayload
    kind = EpisodesPayload.kind

    def __post_init__(self):
        self.n = len(self.episodes.genome_index)
        self.max_units = max_units_episodes(self.episodes.params.t_max, self.episodes.genomes.nbytes)
        self.blobs = {}

    def body(self, start: int, count: int) -> bytes:
        e, sl = self.episodes, slice(start, start + count)
        return EpisodesPayload(e.genomes, e.genome_index[sl], e.left[sl], e.right[sl], e.x0[sl], e.params,
                            e.maze).encode()

    def blank(self) -> dict:
        return {"judgment": np.full(self.n, -1, dtype=np.int8), "steps": np.zeros(self.n, dtype=np.int32),
                "crashes": np.zeros(self.n, dtype=np.int32), "perceived": np.zeros(self.n, dtype=np.int8)}

    def read(self, data: bytes) -> dict:
        return vars(EpisodeOutcomes.decode(data))


PAYLOADS = {GAPayload.kind: GAPayload, OffspringPayload.kind: OffspringPayload, EpisodesPayload.kind: EpisodesPayload}
