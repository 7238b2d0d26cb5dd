"""The GA setting `arrangements`: "shared" (one set per generation, as before) or "per-genome"
(each genome its own set, drawn from (seed, generation, genome index) wherever it is scored)."""
from pathlib import Path

import numpy as np
import pytest

import reference as R
from common.evolve import ARRANGE, arrangements, genome_arrangements, offspring, rng_for
from common.model.evaluate import evaluate_population
from common.model.genome import load_genome, random_genomes, split
from common.settings import SettingsError
from common.wire.codec import ProtocolError
from common.wire.tmaze import DrawnArrangements, GAPayload, OffspringPayload, GAScores, digest, genome_bytes
from coordinator.ga.ga import GA
from coordinator.spec import GASettings, RunSpec
from helpers import assert_same_run, undisturbed_run
from common.compute import compute, compute_many, prepare


def test_a_genome_draws_the_same_set_alone_or_among_others():
    whole = genome_arrangements(5, 17, 10, 30, 0, 40)
    for start, count in ((0, 1), (7, 3), (39, 1), (12, 20)):
        part = genome_arrangements(5, 17, 10, 30, start, count)
        for k in whole:
            assert np.array_equal(part[k], whole[k][start:start + count])
    assert whole["task1"].shape == (40, 10) and whole["task3"].shape == (40, 10, 2)
    assert whole["task1"].min() == 1 and whole["task3"].max() == 30
    # genomes differ from each other, generations and seeds from each other
    assert len({tuple(r) for r in whole["task1"]}) == 40
    assert not np.array_equal(whole["task1"], genome_arrangements(5, 18, 10, 30, 0, 40)["task1"])
    assert not np.array_equal(whole["task1"], genome_arrangements(6, 17, 10, 30, 0, 40)["task1"])


def test_shared_arrangements_are_the_draws_they_always_were():
    """Old runs replay identically: the shared set is still drawn from (seed, generation, ARRANGE)
    in the order task 1, task 2, task 3."""
    rng = rng_for(3, 9, ARRANGE)
    old = {"task1": rng.integers(1, 31, 10), "task2": rng.integers(1, 31, 10), "task3": rng.integers(1, 31, (10, 2))}
    ga = GA(GASettings(seed=3), positions=30)
    for k in old:
        assert np.array_equal(arrangements(3, 9, 10, 30)[k], old[k])
        assert np.array_equal(ga.arrangements(9)[k], old[k])
        assert np.array_equal(ga.arrangements_of(9, 4, 2)[k], old[k])
    pg = GA(GASettings(seed=3, arrangements="per-genome"), positions=30)
    assert np.array_equal(pg.arrangements_of(9, 4, 2)["task2"], genome_arrangements(3, 9, 10, 30, 4, 2)["task2"])


@pytest.fixture(scope="module")
def gated():
    """Genomes of the initial range of which some pass the task-3 gate on their own sets."""
    g = random_genomes(np.random.default_rng(11), 400)
    arr = genome_arrangements(2, 1, 10, 30, 0, 400)
    scores, _ = evaluate_population(g, arr)
    through = np.flatnonzero((scores[:, 0] > 0) & (scores[:, 1] > 0))
    shut = np.flatnonzero(~((scores[:, 0] > 0) & (scores[:, 1] > 0)))
    assert len(through) >= 3 and len(shut) >= 1, "the workload must exercise both sides of the gate"
    pick = np.concatenate([through[:3], shut[:1]])
    return g[pick], {k: v[pick] for k, v in arr.items()}


def test_per_genome_scores_match_the_reference_genome_by_genome(gated):
    genomes, arr = gated
    scores, _ = evaluate_population(genomes, arr)
    for i, g in enumerate(genomes):
        ref = R.evaluate_genome(split(g), arr["task1"][i].tolist(), arr["task2"][i].tolist(),
                                [tuple(p) for p in arr["task3"][i].tolist()])
        assert list(scores[i]) == [ref["task1"], ref["task2"], ref["task3"], ref["total"]], i
    assert (scores[:3, 2] != 0).any()  # task 3 ran on the genomes' own pairs


def test_a_shared_set_scores_like_the_same_set_given_to_every_genome(gated):
    genomes, _ = gated
    shared = arrangements(4, 2, 10, 30)
    own = {k: np.repeat(v[None], len(genomes), axis=0) for k, v in shared.items()}
    assert np.array_equal(evaluate_population(genomes, shared)[0], evaluate_population(genomes, own)[0])


def test_offspring_item_draws_its_rows_sets_on_the_worker_and_stays_small():
    parents = random_genomes(np.random.default_rng(1), 10)
    blob = genome_bytes(parents)
    seed, gen, start, n = 9, 4, 30, 20
    rows = offspring(parents, seed, gen - 1, 0.01, start, n)
    item = OffspringPayload(digest(blob), 10, seed, gen - 1, 0.01, start, n, digest(genome_bytes(rows[-1])),
                       DrawnArrangements(seed, gen, start, 10), RunSpec().model, None)
    body = item.encode()
    assert len(body) < 400  # four integers instead of 20 sets of 40 Positions
    back = OffspringPayload.decode(body)
    assert back.arrangements == DrawnArrangements(seed, gen, start, 10)
    got = GAScores.decode(prepare(OffspringPayload.kind, body, fetch={digest(blob): blob}.get).run()[0]).scores
    want, _ = evaluate_population(rows, genome_arrangements(seed, gen, 10, 30, start, n))
    assert np.array_equal(got, want)
    chunk = GAPayload(rows, DrawnArrangements(seed, gen, start, 10), RunSpec().model, None)
    assert np.array_equal(GAScores.decode(prepare(GAPayload.kind, chunk.encode()).run()[0]).scores, want)


@pytest.mark.parametrize("per_genome", [False, True])
def test_the_coordinator_s_units_computed_together_equal_each_computed_alone(per_genome):
    """compute_many (the elites the coordinator confirms, in one kernel call) gives each item's
    result body byte for byte as compute does, with shared or per-genome arrangements."""
    kept = sorted((Path(__file__).parent.parent / "docs/study/paper/runs").glob("default-*/best/*.npz"))
    parents = np.stack([load_genome(f) for f in kept[:10]])  # evolved genomes: scores that differ
    blob = genome_bytes(parents)
    fetch = {digest(blob): blob}.get
    seed, gen = 5, 7
    shared = arrangements(seed, gen, 10, 30)
    bodies = []
    for u in (0, 3, 4, 9, 17, 18, 250, 501, 777, 999):  # 10: computed on several threads
        row = offspring(parents, seed, gen - 1, 0.01, u, 1)
        arr = DrawnArrangements(seed, gen, u, 10) if per_genome else shared
        bodies.append(OffspringPayload(digest(blob), 10, seed, gen - 1, 0.01, u, 1, digest(genome_bytes(row[-1])),
                                       arr, RunSpec().model, None).encode())
    alone = [compute(OffspringPayload.kind, b, fetch)[0] for b in bodies]
    assert compute_many(OffspringPayload.kind, bodies, fetch) == alone
    assert len({bytes(a) for a in alone}) > 1  # the units differ: a mix-up would show
    assert compute_many(OffspringPayload.kind, bodies[:1], fetch) == alone[:1]
    assert compute_many(OffspringPayload.kind, [], fetch) == []


def test_a_bad_arrangement_mode_on_the_wire_is_a_protocol_error():
    from common.wire.codec import pack, unpack

    body = GAPayload(np.zeros((1, 360)), DrawnArrangements(1, 1, 0, 10), RunSpec().model, None).encode()
    obj = unpack(body, "x")
    obj["arr"] = "everyone"
    with pytest.raises(ProtocolError, match="shared.*per-genome"):
        GAPayload.decode(pack(obj))
    obj["arr"] = "per-genome"
    obj["trials"] = 10**6
    with pytest.raises(ProtocolError):
        GAPayload.decode(pack(obj))


def test_the_setting_in_the_spec_keeps_old_hashes():
    shared = RunSpec()
    pg = RunSpec().with_flat({"arrangements": "per-genome"})
    assert "arrangements" not in shared.to_json()["ga"]  # runs made before the setting hash as before
    assert pg.to_json()["ga"]["arrangements"] == "per-genome" and pg.hash() != shared.hash()
    assert RunSpec.from_json(pg.to_json()) == pg and RunSpec.from_json(shared.to_json()) == shared
    with pytest.raises(SettingsError, match="shared, per-genome"):
        RunSpec().with_flat({"arrangements": "each"})


RUN = ["--name", "pg", "--seed", "4", "--population", "60", "--generations", "6", "--arrangements", "per-genome"]


def test_a_per_genome_run_is_the_same_with_any_number_of_workers(procs, tmp_path):
    for d in ("one", "shared"):
        (tmp_path / d).mkdir()
    one, _ = undisturbed_run(tmp_path / "one", RUN)
    c = procs.coordinator(tmp_path / "two", *RUN, "--workers", "2")
    assert c.wait() == 0, c.stderr()
    assert_same_run(one, tmp_path / "two" / "pg-4")
    shared, _ = undisturbed_run(tmp_path / "shared", RUN[:-2])
    assert (one / "history.csv").read_text() != (shared / "history.csv").read_text()


def test_a_per_genome_run_survives_a_worker_killed_mid_run(procs, tmp_path):
    from helpers import free_port, generation_of

    (tmp_path / "ref").mkdir()
    ref, _ = undisturbed_run(tmp_path / "ref", RUN)
    port = free_port()
    c = procs.coordinator(tmp_path / "runs", *RUN, "--workers", "0", "--listen", f"tcp/127.0.0.1:{port}")
    w1 = procs.worker(port)
    c.wait_line(lambda l: (generation_of(l) or 0) >= 2)
    procs.worker(port)
    w1.kill()  # SIGKILL mid-run: its items are requeued and drawn again, with the same sets
    assert c.wait() == 0, c.stderr()
    assert_same_run(ref, tmp_path / "runs" / "pg-4")
