"""The compiled kernels give exactly the reference's episodes (positions, judgment, crashes,
tokens perceived) on random genomes, in every condition, with zero and noisy inputs: in the
built-in maze (the reference's own hand-built grid) and in a new run's maze (the reference
given its grid, ends and token cells)."""
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

import reference as ref
from common.model.evaluate import evaluate_episodes, trace_episode
from common.model.genome import random_genomes
from common.model.maze import DEFAULT_MAZE, shipped_maze
from helpers import reference_maze

# (maze: None is the built-in one, genomes): the built-in maze is the reference's own
MAZES = {"built-in": (None, 200), DEFAULT_MAZE: (DEFAULT_MAZE, 120)}
CONDITIONS = ("none", "task1", "task2", "task3")


def _workload(n, seed=20261214):
    """n genomes: half at the spec's initial scale, half with large weights and learning
    rates (saturation, strong plasticity, many arm ends reached); per genome every condition
    with random Positions, once with x0 = 0.5 and once with noise 0.5 +- U(0, 0.5)."""
    rng = np.random.default_rng(seed)
    g = random_genomes(rng, n)
    wide = rng.uniform(-4.0, 4.0, size=(n // 2, 360))
    wide[:, 351:] = rng.uniform(-1.0, 1.0, size=(n // 2, 9))
    g[n // 2:] = wide
    eps = []
    for gi in range(n):
        for cond in CONDITIONS:
            for noisy in (False, True):
                left = int(rng.integers(1, 31)) if cond in ("task1", "task3") else 0
                right = int(rng.integers(1, 31)) if cond in ("task2", "task3") else 0
                x0 = 0.5 + rng.uniform(-0.5, 0.5, 12) if noisy else np.full(12, 0.5)
                eps.append((gi, left, right, x0))
    return g, eps


def _reference_chunk(args):
    genomes, chunk, name = args
    maze = None if name is None else shipped_maze(name)
    out = []
    for gi, left, right, x0 in chunk:
        r = ref.run_episode(genomes[gi], left or None, right or None, x0=x0, **reference_maze(maze, left, right))
        out.append((r["judgment"], r["steps"], r["crashes"], r["perceived"]["L"], r["perceived"]["R"],
                    [tuple(p) for p in r["positions"]]))
    return out


@pytest.fixture(scope="module", params=sorted(MAZES))
def workload(request):
    """(genomes, episodes, the reference's outcomes, the kernel's maze) of one maze of MAZES."""
    name, n = MAZES[request.param]
    g, eps = _workload(n)
    chunks = [eps[i::8] for i in range(8)]
    # spawned, not forked: a fork of this process, whose other tests left Zenoh's and numba's
    # threads running, can copy a lock one of them holds and wait on it for ever
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        parts = list(pool.map(_reference_chunk, [(g, c, name) for c in chunks]))
    expected = [None] * len(eps)
    for i, part in enumerate(parts):
        for k, row in enumerate(part):
            expected[i + 8 * k] = row
    return g, eps, expected, None if name is None else shipped_maze(name)


def test_workload_exercises_every_outcome(workload):
    """Guard against a weak test: the reference episodes include all judgments and perceptions."""
    g, eps, expected, _ = workload
    judgments = {e[0] for e in expected}
    assert judgments == {"left", "right", "none"}
    assert sum(e[3] for e in expected) > len(g) // 2 and sum(e[4] for e in expected) > len(g) // 2
    assert sum(e[2] > 0 for e in expected) > len(g) // 2  # crashes
    assert len(eps) >= 8 * len(g)


def test_batch_kernel_matches_reference_on_every_episode(workload):
    g, eps, expected, maze = workload
    gi = np.array([e[0] for e in eps])
    left = np.array([e[1] for e in eps])
    right = np.array([e[2] for e in eps])
    x0 = np.array([e[3] for e in eps])
    res = evaluate_episodes(g, gi, left, right, x0, maze)
    names = ("none", "left", "right")
    mismatches = []
    for k, exp in enumerate(expected):
        got = (names[res.judgment[k]], int(res.steps[k]), int(res.crashes[k]),
               bool(res.perceived[k] & 1), bool(res.perceived[k] & 2))
        if got != exp[:5]:
            mismatches.append((k, eps[k][:3], got, exp[:5]))
    assert not mismatches, f"{len(mismatches)} episodes differ, first: {mismatches[:3]}"
    assert res.agent_steps == sum(e[1] for e in expected)


def test_traced_kernel_matches_reference_positions(workload):
    g, eps, expected, maze = workload
    bad = []
    for k, (gi, left, right, x0) in enumerate(eps):
        t = trace_episode(g[gi], left, right, x0, maze)
        got = (t["judgment"], t["steps"], t["crashes"], t["perceived"]["L"], t["perceived"]["R"],
               [tuple(p) for p in t["positions"]])
        if got != expected[k]:
            bad.append(k)
    assert not bad, f"{len(bad)} traced episodes differ from the reference, first {bad[:5]}"


def test_batch_results_do_not_depend_on_batch_composition(workload):
    """An episode's outcome is the same alone or among others (lanes never leak state)."""
    g, eps, _, maze = workload
    sel = list(range(0, len(eps), 37))[:120]
    gi = np.array([eps[k][0] for k in sel])
    left = np.array([eps[k][1] for k in sel])
    right = np.array([eps[k][2] for k in sel])
    x0 = np.array([eps[k][3] for k in sel])
    together = evaluate_episodes(g, gi, left, right, x0, maze)
    rev = evaluate_episodes(g, gi[::-1], left[::-1], right[::-1], x0[::-1], maze)
    assert (together.steps == rev.steps[::-1]).all()
    assert (together.judgment == rev.judgment[::-1]).all()
    for k in range(0, len(sel), 15):
        alone = evaluate_episodes(g, gi[k:k + 1], left[k:k + 1], right[k:k + 1], x0[k:k + 1], maze)
        assert alone.steps[0] == together.steps[k] and alone.crashes[0] == together.crashes[k]


# Run in a process of its own: records the object code numba loads (from its cache) or compiles
# for the kernel, runs the kernel once, and prints where it wrote that code, one file a line.
_RECORD_MACHINE_CODE = """
import sys
from numba.core.codegen import CPUCodeLibrary
code = []
loaded, compiled = CPUCodeLibrary._object_getbuffer_hook.__func__, CPUCodeLibrary._object_compiled_hook.__func__
def from_cache(cls, module):
    buf = loaded(cls, module)
    if buf:
        code.append(buf)
    return buf
def compiled_here(cls, module, buf):
    code.append(buf)
    return compiled(cls, module, buf)
CPUCodeLibrary._object_getbuffer_hook = classmethod(from_cache)
CPUCodeLibrary._object_compiled_hook = classmethod(compiled_here)
import numpy as np
from common.model.evaluate import evaluate_episodes
from common.model.genome import random_genomes
from common.model.jit import simd_bits
evaluate_episodes(random_genomes(np.random.default_rng(0), 2), [0, 1], [3, 0], [0, 4])
print(simd_bits())
for i, buf in enumerate(code):
    with open(f"{sys.argv[1]}/{i}.o", "wb") as f:
        f.write(buf)
    print(f"{sys.argv[1]}/{i}.o")
"""


def test_the_vector_width_chosen_is_the_one_that_runs(tmp_path):
    """Where the CPU has AVX-512 the kernel is compiled for 512-bit vectors (zmm registers in
    the machine code that ran); elsewhere for the narrower width of the machine.  The machine
    code is the one a fresh process ran, from numba's cache (as a worker runs it) or compiled
    there, disassembled with objdump (binutils; tests/run installs it)."""
    import shutil
    import subprocess
    import sys

    import llvmlite.binding as ll

    from common.model.jit import simd_bits
    from helpers import ROOT

    objdump = shutil.which("objdump")
    assert objdump, "objdump is needed for this test (tests/run installs Debian's binutils)"
    out = subprocess.run([sys.executable, "-c", _RECORD_MACHINE_CODE, str(tmp_path)], capture_output=True,
                         text=True, check=True, cwd=ROOT, timeout=600).stdout.split()
    bits, objects = int(out[0]), out[1:]
    asm = "".join(subprocess.run([objdump, "-d", "--no-show-raw-insn", o], capture_output=True, text=True,
                                 check=True).stdout for o in objects)
    assert "common5model6kernel4_run" in asm  # the kernel's own code is among what was disassembled
    has_512 = bool(ll.get_host_cpu_features().get("avx512f"))
    assert bits == simd_bits() == (512 if has_512 else 256)
    assert ("zmm" in asm) == (simd_bits() == 512)


def test_compiled_code_is_cached_per_version_of_the_model_sources(tmp_path):
    """numba keys its cache on the defining file's timestamp only; the cache directory is named
    after a digest of every model source, so a change to an inlined file (the generated step,
    the exp) cannot load stale machine code. A child process keeps its parent's directory."""
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    from common.model import jit

    here = Path(jit.__file__).parent
    assert os.environ["NUMBA_CACHE_DIR"].endswith("model-" + jit.source_digest(here))
    copy = tmp_path / "model"
    shutil.copytree(here, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert jit.source_digest(copy) == jit.source_digest(here)
    with open(copy / "fastexp.py", "a") as f:
        f.write("\n# changed\n")
    assert jit.source_digest(copy) != jit.source_digest(here)

    def child_dir(env):
        code = "import os, common.model.kernel; print(os.environ['NUMBA_CACHE_DIR'])"
        return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                              check=True, cwd=Path(__file__).parent.parent).stdout.strip()

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "mine"))
    mine = child_dir(env)
    assert mine == str(tmp_path / "mine" / ("model-" + jit.source_digest(here)))
    assert child_dir(dict(env, NUMBA_CACHE_DIR=mine)) == mine


def test_lane_state_starts_on_a_cache_line():
    """512-bit loads of the lane state must not straddle cache lines: numba aligns arrays to
    32 bytes only, so the kernel allocates its state on a 64-byte boundary itself."""
    from common.model import kernel

    for n in (1, 7, 376 * 16, 10_001):
        a = kernel._zeros_aligned(n)
        assert a.ctypes.data % 64 == 0 and a.shape == (n,) and not a.any()


def test_every_use_of_the_kernel_runs_one_compiled_specialisation():
    """numba compiles the core once per combination of its arguments' array types (layout,
    read-only or not), and each combination costs a first start as long as the first (about
    20 s): whatever arrays a caller hands in (read-only, Fortran order, broadcast, each genome's
    own arrangements, given episodes, a traced one), the kernel runs one specialisation."""
    from common.evolve import genome_arrangements
    from common.model import kernel
    from common.model.evaluate import evaluate_episodes, score_population, trace_episode
    from common.model.genome import random_genomes

    rng = np.random.default_rng(3)
    g = random_genomes(rng, 6)
    ro = g.copy()
    ro.flags.writeable = False
    shared = {"task1": [3, 9], "task2": [4], "task3": [[1, 30], [12, 5]]}
    for genomes in (g, np.asfortranarray(g), ro, g[::2]):
        score_population(genomes, shared)
        score_population(genomes, genome_arrangements(1, 2, 3, 30, 0, len(genomes)))
        score_population(genomes, shared, share=False)
    evaluate_episodes(ro, [0, 1, 1], np.array([3, 0, 5]), 7, x0=np.full(12, 0.5))
    evaluate_episodes(g, np.zeros(4, np.int64), 0, np.arange(1, 5)[::-1], x0=np.asfortranarray(np.full((4, 12), 0.4)))
    trace_episode(ro[0], left=3, x0=np.full(12, 0.5))
    assert len(kernel._run.signatures) == 1, kernel._run.signatures
