"""Round trip of a bare zenoh query on loopback (router in a thread, client in this process),
for a small and a genome-sized payload: the floor under the pool's per-item cost.

    python benchmarks/zenoh_latency.py [--n 500]
"""
from __future__ import annotations

import argparse
import os
import sys
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=500, help="queries per payload size")
    args = ap.parse_args(argv)

    import zenoh

    from common.wire.zconfig import free_port, make_config

    port = free_port()
    ready, stop = threading.Event(), threading.Event()

    def server():
        with zenoh.open(make_config(mode="router", listen=[f"tcp/127.0.0.1:{port}"])) as s:
            q = s.declare_queryable("bench/echo")
            ready.set()
            while not stop.is_set():
                query = q.try_recv()
                if query is None:
                    time.sleep(0.0001)
                    continue
                with query:
                    query.reply("bench/echo", query.payload.to_bytes() if query.payload else b"")

    threading.Thread(target=server, daemon=True).start()
    ready.wait(10)
    with zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])) as c:
        time.sleep(0.5)
        for size in (100, 60_000):
            payload = b"x" * size
            for _ in c.get("bench/echo", payload=payload, timeout=5):  # warm up
                pass
            t = time.perf_counter()
            for _ in range(args.n):
                for _ in c.get("bench/echo", payload=payload, timeout=5):
                    pass
            print(f"payload {size:>6} bytes: {(time.perf_counter() - t) / args.n * 1e3:.3f} ms per query")
    stop.set()


if __name__ == "__main__":
    main()
