"""Hosts, partitions and latency (issue 20, item 6): the router, the coordinator and two workers
each in a Linux network namespace of its own on a bridge the test makes (tests/netns.py),
started with docker-compose.yml's commands and configs (docker-compose.tls.yml's for TLS).
During a real run a worker host's link is cut for 20 s (twice zenoh's 10 s lease), the coordinator host's for 10 s, one
worker reaches the router through a proxy that delays every byte 50 ms each way, and a run goes
through the TLS router; each run must end with the history of an undisturbed run.

Skipped, with the reason, only where namespaces cannot be made (not root, no `ip`)."""
import json
import re
import signal
import socket
import sys
import threading
import time

import pytest

import netns
from helpers import assert_same_run, generation_of, undisturbed_run

# a run that outlasts a 20 s cut of one of its two workers with time to spare, and a short one
# open-ended: the run is stopped (Ctrl-C) once the cut worker is back and computing, and compared with an
# undisturbed run of as many generations, so that no machine is too fast for the cut (issue 39)
LONG = {"RUN_NAME": "cut", "RUN_SEED": "5", "POPULATION": "120", "GENERATIONS": "1000000"}
SHORT = {"RUN_NAME": "ns", "RUN_SEED": "7", "POPULATION": "120", "GENERATIONS": "80"}
# the paper's population: a generation is several round trips of 100 ms long, so that a worker that
# far away gets its share (with 120 genomes a generation is over before its first result arrives)
WAN = {"RUN_NAME": "wan", "RUN_SEED": "2", "POPULATION": "1000", "GENERATIONS": "15"}
WORKER_CUT_S = 20.0  # longer than zenoh's lease (10 s): the worker is dropped, then comes back
COORDINATOR_CUT_S = 10.0
DELAY_MS = 50.0

_WHY_NOT = netns.unavailable()
needs_namespaces = pytest.mark.skipif(_WHY_NOT is not None, reason=f"network namespaces: {_WHY_NOT}")


def _flags(env: dict) -> list[str]:
    """The compose environment as the flags with-env.sh turns it into."""
    names = {"RUN_NAME": "--name", "RUN_SEED": "--seed", "POPULATION": "--population", "GENERATIONS": "--generations"}
    return [a for k, v in env.items() for a in (names[k], v)]


class _Background:
    """A value computed on a thread (an undisturbed run, while a test disturbs another)."""

    def __init__(self, fn):
        self.box = {}
        self.thread = threading.Thread(target=self._run, args=(fn,), daemon=True)
        self.thread.start()

    def _run(self, fn):
        try:
            self.box["value"] = fn()
        except BaseException as exc:  # re-raised in the test that needs it
            self.box["error"] = exc

    def get(self, timeout=600):
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "the undisturbed run did not finish"
        if "error" in self.box:
            raise self.box["error"]
        return self.box["value"]


@pytest.fixture(scope="module")
def references(tmp_path_factory):
    """`references(name)`: the undisturbed run of SHORT or WAN (one local worker, loopback),
    started in the background by the first test that asks, so that it computes while that test
    disturbs its own run (a cut-off worker leaves a core idle)."""
    runs = {"short": SHORT, "wan": WAN}
    started: dict[str, _Background] = {}

    def get(name: str) -> _Background:
        if name not in started:
            tmp = tmp_path_factory.mktemp(f"ref-{name}")
            started[name] = _Background(lambda: undisturbed_run(tmp, _flags(runs[name])))
        return started[name]

    yield get
    for r in started.values():
        r.thread.join(600)


@pytest.fixture
def net():
    """A Network (tests/netns.py), removed at the end whatever happened; the teardown fails if
    anything of it is left."""
    n = netns.Network()
    try:
        yield n
    finally:
        left = n.close()
    assert not left, f"left behind: {left}"


def _events(run_dir) -> list[dict]:
    return [json.loads(l) for l in (run_dir / "events.jsonl").read_text().splitlines()]


def _worker_id(w) -> str:
    w.wait_for("serving namespace", 60)
    m = re.search(r"worker (\S+) serving namespace", w.stderr_all())
    assert m, w.stderr()
    return m.group(1)


def _generation(c) -> int:
    gens = [generation_of(l) for l in c.all_lines]
    return max([g for g in gens if g is not None], default=0)


def _summary(c) -> dict:
    return json.loads(c.all_lines[-1])["summary"]


def _topology(net, tmp, tls=False):
    dep = netns.Deployment(net, tmp, tls=tls)
    hosts = {name: net.host(name) for name in ("coord", "w1", "w2")}
    return dep, hosts


# ----------------------------------------------------------------------------- the harness itself

def test_the_delay_proxy_delays_each_direction():
    """On loopback: an echo server behind the proxy answers a round trip no sooner than twice
    the delay, every byte intact and in order."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()

    def echo():
        conn, _ = srv.accept()
        with conn:
            while data := conn.recv(65536):
                conn.sendall(data)

    threading.Thread(target=echo, daemon=True).start()
    proxy = netns.start_proxy_thread(("127.0.0.1", 0), srv.getsockname(), 0.05)
    with socket.create_connection(("127.0.0.1", proxy.port), timeout=10) as s:
        rtts = []
        for k in range(5):
            msg = bytes([k]) * 100_000
            t0 = time.perf_counter()
            s.sendall(msg)
            got = b""
            while len(got) < len(msg):
                got += s.recv(65536)
            rtts.append(time.perf_counter() - t0)
            assert got == msg
    srv.close()
    assert min(rtts) >= 0.099, rtts  # 50 ms out, 50 ms back
    assert max(rtts) < 1.0, rtts  # a delay, not a stall
    assert proxy.connections == 1 and proxy.bytes_up == proxy.bytes_down == 500_000


@needs_namespaces
def test_namespaces_are_separate_hosts_and_removed_afterwards(tmp_path):
    """Two hosts reach each other on the bridge, not through the root namespace; the names of
    the hosts file resolve; a cut link stops the traffic; nothing is left after close()."""
    root_links = netns._ip("-o", "link").stdout.count("\n")
    n = netns.Network()
    try:
        a, b = n.host("a", "zenohd"), n.host("b")
        assert netns._ip("-o", "link").stdout.count("\n") == root_links  # no veth end in the root namespace
        server = b.run("python3", "-c", "import socket; s = socket.socket(); print(s.connect_ex(('zenohd', 9)))")
        assert server.returncode == 0 and server.stdout.strip() == "111", server  # refused by a: reachable
        assert "eth0" in a.run("ip", "-o", "addr").stdout and a.addr in a.run("ip", "-o", "addr").stdout
        b.link(False)
        cut = b.run("python3", "-c", f"import socket; s = socket.socket(); s.settimeout(2); "
                                     f"print(s.connect_ex(('{a.addr}', 9)))")
        assert cut.stdout.strip() != "111", cut  # unreachable while down
        b.link(True)
        namespaces = list(n.namespaces)
    finally:
        assert n.close() == []
    listed = netns._ip("netns", "list").stdout
    assert not any(ns in listed for ns in namespaces)
    assert not any((netns.ETC_NETNS / ns).exists() for ns in namespaces)


# ----------------------------------------------------------------------------- the cases

@needs_namespaces
@pytest.mark.slow
def test_a_worker_host_cut_off_for_20_s_comes_back_and_the_run_is_unchanged(net, tmp_path):
    dep, h = _topology(net, tmp_path)
    dep.router()
    c = dep.coordinator(h["coord"], LONG)
    w1, w2 = dep.worker(h["w1"]), dep.worker(h["w2"])
    w1_id = _worker_id(w1)
    w1.wait_for("joined job", 120)
    w2.wait_for("joined job", 120)
    c.wait_line(lambda l: (generation_of(l) or 0) >= 2, timeout=120)

    h["w1"].link(False)
    cut_at = _generation(c)
    time.sleep(WORKER_CUT_S)
    during = _generation(c)
    assert c.p.poll() is None, c.stderr()
    assert during > cut_at + 20, f"the run stalled while one worker was cut off ({cut_at} -> {during})"
    h["w1"].link(True)
    restored_at = time.time()

    # the cut-off worker comes back and computes for the run again
    while w1.stderr_all().count("joined job") < 2:
        assert c.p.poll() is None, f"the run ended before the cut-off worker came back; its log:\n{w1.stderr()}"
        assert time.time() - restored_at < 90, f"the cut-off worker did not come back in 90 s:\n{w1.stderr()}"
        time.sleep(0.2)
    rejoined_s = time.time() - restored_at
    back_at = _generation(c)
    c.wait_line(lambda l: (generation_of(l) or 0) >= back_at + 10, timeout=120)
    c.p.send_signal(signal.SIGINT)
    assert c.wait(60) == 130, c.stderr()  # stopped, with its checkpoint
    run_dir = dep.runs / "cut-5"
    last = len((run_dir / "history.csv").read_text().splitlines()) - 1
    assert last >= back_at + 10
    (tmp_path / "ref").mkdir()
    ref, _ = undisturbed_run(tmp_path / "ref", _flags({**LONG, "GENERATIONS": str(last)}))
    assert_same_run(ref, run_dir)
    ev = _events(run_dir)
    assert any(e["event"] == "worker_left" and e.get("worker") == w1_id for e in ev), "the cut went unnoticed"
    left = max(i for i, e in enumerate(ev) if e["event"] == "worker_left" and e.get("worker") == w1_id)
    assert any(e["event"] == "worker_joined" and e.get("worker") == w1_id for e in ev[left:]), ev[left:]
    assert w1.p.poll() is None and w2.p.poll() is None
    print(f"worker cut at generation {cut_at}, {during} at the restore, back after {rejoined_s:.1f} s, "
          f"stopped at {last}")


@needs_namespaces
@pytest.mark.slow
def test_the_coordinator_host_cut_off_for_10_s_and_the_run_is_unchanged(references, net, tmp_path):
    ref = references("short")
    dep, h = _topology(net, tmp_path)
    dep.router()
    c = dep.coordinator(h["coord"], SHORT)
    w1, w2 = dep.worker(h["w1"]), dep.worker(h["w2"])
    c.wait_line(lambda l: (generation_of(l) or 0) >= 3, timeout=120)

    h["coord"].link(False)
    time.sleep(2.0)  # the generation in flight when the link went is as far as it gets
    stuck = _generation(c)
    time.sleep(COORDINATOR_CUT_S - 2.0)
    assert _generation(c) == stuck, "the coordinator made progress without a link: the cut did not cut"
    assert c.p.poll() is None
    h["coord"].link(True)
    restored_at = time.time()
    c.wait_line(lambda l: (generation_of(l) or 0) > stuck, timeout=60)
    resumed_s = time.time() - restored_at
    code = c.wait(300)
    assert code == 0, c.stderr()
    assert stuck < int(SHORT["GENERATIONS"]), "the run ended before the cut"
    assert_same_run(ref.get()[0], dep.runs / "ns-7")
    assert w1.p.poll() is None and w2.p.poll() is None
    assert _summary(c)["workers"] == 2
    print(f"coordinator cut at generation {stuck}; progress again {resumed_s:.1f} s after the restore")


@needs_namespaces
def test_a_worker_50_ms_away_each_way_computes_and_the_run_is_unchanged(references, net, tmp_path):
    ref = references("wan")
    dep, h = _topology(net, tmp_path)
    dep.router()
    proxy = dep.proxy(h["w1"], DELAY_MS)  # w1's `zenohd` is now the proxy on its own loopback
    c = dep.coordinator(h["coord"], WAN)
    w1 = dep.worker(h["w1"])
    dep.worker(h["w2"])
    code = c.wait(300)
    assert code == 0, c.stderr()
    assert_same_run(ref.get()[0], dep.runs / "wan-2")
    assert "joined job" in w1.stderr_all(), w1.stderr()
    assert _summary(c)["workers"] == 2  # both computed for the run
    time.sleep(1.2)  # the proxy prints its counts once a second
    counts = json.loads([l for l in proxy.all_lines if l.startswith("{")][-1])
    assert counts["connections"] >= 1 and counts["up"] > 10_000 and counts["down"] > 10_000, counts
    # on w1's host the router's name is the proxy on its loopback
    resolved = h["w1"].run("getent", "hosts", "zenohd").stdout.split()
    assert resolved and resolved[0] == "127.0.0.1", resolved


@needs_namespaces
def test_a_tls_run_through_the_router_with_the_tls_compose_configs(references, net, tmp_path):
    ref = references("short")
    dep, h = _topology(net, tmp_path, tls=True)
    router = dep.router()
    assert "tls/0.0.0.0:7447" in router.stderr_all()
    mon = net.host("mon")
    c = dep.coordinator(h["coord"], SHORT)
    assert "--zenoh-config" in c.args and any(a.endswith("deploy/tls/coordinator.json5") for a in c.args)
    dep.worker(h["w1"])
    dep.worker(h["w2"])
    plain = net.start(mon, [sys.executable, "-m", "worker", "--connect", "tcp/zenohd:7447", "--jobs", "1",
                            "--warn-after", "2"], tmp_path / "plain.log")  # no TLS: refused
    c.wait_line(lambda l: (generation_of(l) or 0) >= 2, timeout=120)
    # the monitor's certificate, from a host of its own, sees the job
    status = net.start(mon, ["coordinator", "status", "--json", "--connect", "tls/zenohd:7447", "--zenoh-config",
                             "deploy/tls/monitor.json5"], tmp_path / "status.log", cwd=dep.fs / "app")
    assert status.wait(60) == 0, status.stderr()
    got = json.loads("\n".join(status.all_lines))
    assert [j["name"] for j in got["jobs"]] == ["ns"], got
    code = c.wait(300)
    assert code == 0, c.stderr()
    assert_same_run(ref.get()[0], dep.runs / "ns-7")
    assert _summary(c)["workers"] == 2
    plain.wait_for("not connected to a router", 30)
    assert "serving namespace" not in plain.stderr_all()
