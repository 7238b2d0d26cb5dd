"""How much work one coordinator can hand out: a PoolServer on loopback serving workers that
answer at once (no compute).  Prints items/s, the round trip per item, and how many workers
of a given item time one coordinator keeps busy.

    python benchmarks/pool_overhead.py [--workers 4] [--items 4000] [--genomes 20]
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


def fake_worker(port: int, ns: str, idx: int, done):
    import zenoh

    from common.wire import keys
    from common.wire.envelope import Request, Result
    from common.wire.tmaze import GAChunk, GAScores
    from common.wire.zconfig import make_config
    from worker.loop import ask

    wid = f"fake-{idx}"
    with zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])) as s:
        token = s.liveliness().declare_token(keys.worker_token(ns, wid))
        pending = None
        job = None
        while not done.is_set():
            key = keys.job_work(ns, job) if job else keys.any_work(ns)
            items, idle, n = ask(s, key, Request(wid, pending).encode(), 5.0)
            pending = None
            if items:
                it = items[0]
                job = it.job
                chunk = GAChunk.decode(it.body)  # a real worker decodes its item too
                pending = Result(it.job, it.item, it.batch, it.lease, "ok", elapsed_s=1e-6,
                                 body=GAScores(np.zeros((len(chunk.genomes), 4), dtype=np.int64)).encode())
            elif not n:
                time.sleep(0.01)
        token.undeclare()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=4)
    ap.add_argument("--items", type=int, default=4000)
    ap.add_argument("--genomes", type=int, default=20, help="genomes per item (payload size)")
    args = ap.parse_args(argv)

    import zenoh

    from common.model.params import ModelParams
    from common.wire.tmaze import GAChunk, GAScores
    from common.wire.zconfig import free_port, make_config
    from coordinator.pool.queue import Batch, ChunkPolicy, WorkQueue
    from coordinator.pool.server import PoolServer

    port = free_port()
    ns = "bench"
    ctx = mp.get_context("spawn")
    done = ctx.Event()
    genomes = np.random.default_rng(0).uniform(-1, 1, (args.items * args.genomes, 360))
    arr = {"task1": np.arange(1, 11), "task2": np.arange(1, 11), "task3": np.ones((10, 2), int)}
    with zenoh.open(make_config(mode="router", listen=[f"tcp/127.0.0.1:{port}"])) as session:
        q = WorkQueue("bench", ChunkPolicy(min_units=args.genomes))
        server = PoolServer(session, ns, q)
        procs = [ctx.Process(target=fake_worker, args=(port, ns, i, done)) for i in range(args.workers)]
        for p in procs:
            p.start()
        t_wait = time.monotonic()
        while len(server.alive) < args.workers and time.monotonic() - t_wait < 60:
            server.poll(0.01)
        n = len(genomes)
        body = lambda start, count: GAChunk(genomes[start:start + count], arr, ModelParams()).encode()
        batch = q.start(Batch(n, GAChunk.kind, body, lambda s, c, data: GAScores.decode(data), max_units=args.genomes))
        t0 = time.monotonic()
        server.wait_batch(batch)
        dt = time.monotonic() - t0
        done.set()
        server.close()
        for p in procs:
            p.join(10)
            if p.is_alive():
                p.terminate()
    items = q.stats.items
    rate = items / dt
    print(f"{args.workers} instant workers, {items} items of {args.genomes} genomes "
          f"({args.genomes * 2880 / 1024:.0f} KiB each): {rate:,.0f} items/s, "
          f"{args.workers / rate * 1e3:.2f} ms round trip per item per worker")
    for item_s in (0.05, 0.25, 1.0):
        print(f"  items of {item_s:.2f} s: one coordinator keeps ~{rate * item_s:,.0f} workers busy")
    from coordinator.pool.queue import ChunkPolicy

    p = ChunkPolicy()
    for workers in (100, 1000, 4000):
        t = max(p.target_s, workers / p.items_per_s)
        print(f"  {workers} workers at the default item size: items of {t:.2f} s, {workers / t:,.0f} items/s "
              f"wanted ({'within' if workers / t <= rate else 'beyond'} this measurement)")


if __name__ == "__main__":
    main()
