"""How much work one coordinator can hand out: a PoolServer on loopback serving workers that
answer at once (no compute).  Prints items/s, the round trip per item, and how many workers
of a given item time one coordinator keeps busy.

    python benchmarks/pool_overhead.py [--workers 4] [--items 4000] [--genomes 20] [--kind offspring|ga]

--kind offspring (the default, what a GA run sends from its second generation on): items name
their genomes (parents as a blob, fetched once per worker; the coordinator digests each item's
last row as a run does); --kind ga: items carry their genomes (56 KiB per 20).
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
    from common.wire.tmaze import PAYLOADS, GAScores, OffspringPayload
    from common.wire.zconfig import make_config
    from worker.loop import BlobCache, Credentials, ask

    wid = f"fake-{idx}"
    with zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])) as s:
        token = s.liveliness().declare_token(keys.worker_token(ns, wid))
        pending = None
        job = sid = None
        blobs = BlobCache()
        creds = Credentials()  # the identity the job gives, proved in every request as a real worker does
        while not done.is_set():
            key = keys.job_work(ns, job) if job else keys.any_work(ns)
            auth = creds.proofs(job, sid) if job else creds.proofs()
            items, idle, n = ask(s, key, Request(wid, pending, auth=auth, to=sid).encode(), 5.0, sid, creds=creds)
            pending = None
            if items:
                it, sid = items[0]
                job = it.job
                p = PAYLOADS[it.kind].decode(it.body)  # a real worker decodes its item too
                if isinstance(p, OffspringPayload):
                    p.parents_of(blobs.get(s, ns, it.job, p.parents))
                n_rows = p.n if isinstance(p, OffspringPayload) else len(p.genomes)
                pending = Result(it.job, it.item, it.batch, it.lease, "ok", elapsed_s=1e-6,
                                 body=GAScores(np.zeros((n_rows, 4), dtype=np.int64)).encode())
            elif not n:
                job = sid = None
                time.sleep(0.01)
        token.undeclare()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=4)
    ap.add_argument("--items", type=int, default=4000)
    ap.add_argument("--genomes", type=int, default=20, help="genomes per item (payload size)")
    ap.add_argument("--kind", choices=("offspring", "ga"), default="offspring", help="payload of the items")
    args = ap.parse_args(argv)

    import zenoh

    from common.model.params import ModelParams
    from common.wire.tmaze import GAPayload, OffspringPayload, GAScores, digest, genome_bytes
    from common.wire.zconfig import free_port, make_config
    from coordinator.pool.batch import Batch
    from coordinator.pool.policy import ItemPolicy
    from coordinator.pool.queue import WorkQueue
    from coordinator.pool.server import PoolServer

    port = free_port()
    ns = "bench"
    ctx = mp.get_context("spawn")
    done = ctx.Event()
    genomes = np.random.default_rng(0).uniform(-1, 1, (args.items * args.genomes, 360))
    arr = {"task1": np.arange(1, 11), "task2": np.arange(1, 11), "task3": np.ones((10, 2), int)}
    with zenoh.open(make_config(mode="router", listen=[f"tcp/127.0.0.1:{port}"])) as session:
        q = WorkQueue("bench", ItemPolicy(min_units=args.genomes))
        server = PoolServer(session, ns, q)
        procs = [ctx.Process(target=fake_worker, args=(port, ns, i, done)) for i in range(args.workers)]
        for p in procs:
            p.start()
        t_wait = time.monotonic()
        while len(server.alive) < args.workers and time.monotonic() - t_wait < 60:
            server.poll(0.01)
        n = len(genomes)
        parents = genomes[:10]
        blob = genome_bytes(parents)
        named = digest(blob)
        if args.kind == "ga":
            def body(start, count):
                return GAPayload(genomes[start:start + count], arr, ModelParams()).encode()
        else:
            def body(start, count):
                return OffspringPayload(named, 10, 1, 1, 0.01, start, count, digest(genome_bytes(genomes[start + count - 1])),
                                   arr, ModelParams()).encode()
        kind = GAPayload.kind if args.kind == "ga" else OffspringPayload.kind
        batch = q.start(Batch(n, kind, body, lambda s, c, data: GAScores.decode(data), max_units=args.genomes,
                              blobs={named: blob}))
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
    size = f"{args.genomes * 2880 / 1024:.0f} KiB" if args.kind == "ga" else f"{len(body(0, args.genomes))} bytes"
    print(f"{args.workers} instant workers, {items} {args.kind} items of {args.genomes} genomes "
          f"({size} each): {rate:,.0f} items/s, "
          f"{args.workers / rate * 1e3:.2f} ms round trip per item per worker")
    for item_s in (0.05, 0.25, 1.0):
        print(f"  items of {item_s:.2f} s: one coordinator keeps ~{rate * item_s:,.0f} workers busy")
    from coordinator.pool.policy import ItemPolicy

    p = ItemPolicy()
    for workers in (100, 1000, 4000):
        t = max(p.target_s, workers / p.items_per_s)
        print(f"  {workers} workers at the default item size: items of {t:.2f} s, {workers / t:,.0f} items/s "
              f"wanted ({'within' if workers / t <= rate else 'beyond'} this measurement)")


if __name__ == "__main__":
    main()
