"""Property-based tests (Hypothesis): whatever bytes or structures arrive, every decoder, loader
and parser either accepts them or raises the project's own error type, never anything else."""
import io
import json
import zipfile

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from common.model.evaluate import check_arrangements
from common.model.genome import GenomeError, load_genome, save_genome
from common.model.maze import MazeError, builtin_maze, format_maze, parse_maze
from common.settings import SettingsError
from common.wire.codec import ProtocolError
from common.wire.envelope import Item, Request, Result, decode_reply
from common.wire.status import JobStatus
from common.wire.tmaze import EpisodesPayload, EpisodeOutcomes, GAPayload, OffspringPayload, GAScores
from coordinator.spec import RunSpec, flat_keys
from coordinator.study.spec import parse_study

DECODERS = (decode_reply, Request.decode, JobStatus.decode, GAPayload.decode, OffspringPayload.decode, GAScores.decode,
            EpisodesPayload.decode, EpisodeOutcomes.decode, Item.decode)
FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

scalars = (st.none() | st.booleans() | st.integers(min_value=-2**70, max_value=2**70)
           | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=20) | st.binary(max_size=64))
structures = st.recursive(scalars, lambda kids: st.lists(kids, max_size=5)
                          | st.dictionaries(st.text(max_size=10), kids, max_size=6), max_leaves=30)
MESSAGE_KEYS = ["v", "t", "job", "item", "batch", "lease", "kind", "body", "worker", "wait", "result", "retry_ms",
                "accepted", "n", "genomes", "params", "maze", "k1", "k2", "k3", "task1", "task2", "task3", "e",
                "gi", "left", "right", "x0", "scores", "judgment", "steps", "crashes", "perceived", "work",
                "elapsed_s", "error", "name", "seed", "done", "total", "unit", "workers", "rate", "eta_s"]
messages = st.dictionaries(st.sampled_from(MESSAGE_KEYS), structures, max_size=12)


def _only(errors, fn, *args):
    try:
        fn(*args)
    except errors:
        pass


@FAST
@given(st.binary(max_size=400))
def test_decoders_raise_only_protocol_errors_on_any_bytes(data):
    for decode in DECODERS:
        _only(ProtocolError, decode, data)


def _packable(obj):
    try:
        return msgpack.packb(obj, use_bin_type=True)
    except (OverflowError, TypeError, ValueError):
        return None


@FAST
@given(messages, st.sampled_from([None, 2, True, 1]), st.sampled_from([None, "req", "item", "none", "status"]))
def test_decoders_raise_only_protocol_errors_on_any_structure(obj, v, t):
    obj = dict(obj)
    if v is not None:
        obj["v"] = v
    if t is not None:
        obj["t"] = t
    data = _packable(obj)
    if data is None:
        return
    for decode in DECODERS:
        _only(ProtocolError, decode, data)
    if isinstance(obj.get("result"), dict):
        _only(ProtocolError, Result.from_obj, obj["result"])


@pytest.fixture(scope="module")
def genome_bytes():
    buf = io.BytesIO()
    save_genome(buf, np.random.default_rng(0).uniform(-1, 1, 360))
    return buf.getvalue()


@FAST
@given(data=st.data())
def test_genome_loader_raises_only_genome_errors(tmp_path_factory, genome_bytes, data):
    raw = bytearray(genome_bytes)
    how = data.draw(st.sampled_from(["flip", "truncate", "random", "npy", "zip"]))
    if how == "flip":
        for k in data.draw(st.lists(st.integers(0, len(raw) - 1), min_size=1, max_size=8)):
            raw[k] ^= 1 << data.draw(st.integers(0, 7))
    elif how == "truncate":
        raw = raw[:data.draw(st.integers(0, len(raw) - 1))]
    elif how == "random":
        raw = bytearray(data.draw(st.binary(max_size=300)))
    elif how == "npy":
        buf = io.BytesIO()
        np.save(buf, np.zeros(data.draw(st.integers(0, 400))))
        raw = bytearray(buf.getvalue())
    else:  # a zip whose members are not the five arrays
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as z:
            z.writestr(data.draw(st.sampled_from(["W1.npy", "eta.npy", "x.txt"])), data.draw(st.binary(max_size=100)))
        raw = bytearray(buf.getvalue())
    p = tmp_path_factory.mktemp("g") / "g.npz"
    p.write_bytes(bytes(raw))
    _only(GenomeError, load_genome, p)


@FAST
@given(st.dictionaries(st.sampled_from(["task1", "task2", "task3", "other"]),
                       st.recursive(st.integers(-5, 40) | st.floats() | st.booleans() | st.text(max_size=3),
                                    lambda k: st.lists(k, max_size=12), max_leaves=40), max_size=4)
       | structures)
def test_arrangement_parser_raises_only_value_errors(arr):
    _only(ValueError, check_arrangements, arr, 30)


@FAST
@given(st.text(alphabet="#.S<>LR:;, \n0123456789-tokenancphis", max_size=600))
def test_maze_parser_raises_only_maze_errors_on_any_text(text):
    _only(MazeError, parse_maze, text)


@FAST
@given(data=st.data())
def test_maze_parser_raises_only_maze_errors_on_damaged_files(data):
    text = list(format_maze(builtin_maze()))
    for _ in range(data.draw(st.integers(1, 6))):
        k = data.draw(st.integers(0, len(text) - 1))
        text[k] = data.draw(st.sampled_from(list("#.S<>\n 9,-x")))
    _only(MazeError, parse_maze, "".join(text))


@FAST
@given(st.dictionaries(st.sampled_from(flat_keys() + ["colour", "workers"]), scalars, max_size=6))
@example({"maze": "\x00"})  # a NUL in a file name once escaped as ValueError
def test_run_settings_raise_only_settings_errors(values):
    _only(SettingsError, RunSpec().with_flat, values)


@FAST
@given(st.dictionaries(st.sampled_from(["name", "seeds", "settings", "agents", "cell", "fingerprint_every", "x"]),
                       structures, max_size=6))
def test_study_files_raise_only_settings_errors(data):
    _only(SettingsError, parse_study, data)


def test_the_study_parser_is_reached_by_a_real_file():
    """(The structures above reach the parser's deeper checks too.)"""
    good = {"name": "s", "seeds": "1-3", "cell": [{"name": "a", "elites": 2}]}
    study = parse_study(json.loads(json.dumps(good)))
    assert [c.spec.ga.elites for c in study.cells] == [2] and study.cells[0].seeds == (1, 2, 3)
