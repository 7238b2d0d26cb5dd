"""Hosts of their own for end-to-end tests (issue 20, item 6): Linux network namespaces on a
bridge, the Docker Compose topology started in them, and a delay-and-forward TCP proxy.

    net = Network(tmp)                       # a bridge in a namespace of its own
    router = net.host("zenohd")              # a namespace, a veth on the bridge, 10.213.N.2
    ...
    net.close()                              # every process in our namespaces, the namespaces,
                                             # veths, bridge and /etc/netns files: gone

Everything is made by this module and named after one run (`tmz<pid><random>-<host>`), so a
leftover of a crashed run cannot collide with the next one.  The addresses are a /24 of
10.213.0.0/16 chosen at random; they exist only inside our namespaces (no veth end, route or
address is added to the root namespace), so no traffic can leave them.  Each host's
`/etc/netns/<ns>/hosts` (which `ip netns exec` mounts over /etc/hosts) names the other hosts,
so the compose files' own endpoints (`tcp/zenohd:7447`) are used as they are.

`Deployment` starts the services of docker-compose.yml (and docker-compose.tls.yml) with their
own commands: the router (compose runs the `eclipse/zenoh` image with deploy/zenohd.json5; here
`python -m coordinator.router --zenoh-config` the same file, docs/DEPLOY.md), the coordinator
through deploy/with-env.sh with its settings as environment variables, the workers with
`worker --connect tcp/zenohd:7447 --jobs ${WORKER_JOBS:-1}`.  A compose mount is a directory
laid out like the container's (`app/deploy/tls/certs` for /app/deploy/tls/certs).

`python tests/netns.py proxy --listen 127.0.0.1:7447 --to 10.213.N.2:7447 --delay-ms 50`: every
byte is forwarded 50 ms after it arrived, in each direction (latency without a bandwidth
limit; `tc ... netem` is not available on these kernels).  Run in a worker's namespace whose
hosts file points `zenohd` at 127.0.0.1, it puts the worker 100 ms (round trip) from the router
without changing the worker's command.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import re
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

TESTS = Path(__file__).resolve().parent
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))

from helpers import ROOT, Proc  # noqa: E402

IP = shutil.which("ip") or ("/usr/sbin/ip" if os.path.exists("/usr/sbin/ip") else None)
ETC_NETNS = Path("/etc/netns")
PORT = 7447  # the compose router's port: each host has its own port space


def _ip(*args, check=True) -> subprocess.CompletedProcess:
    out = subprocess.run([IP, *args], capture_output=True, text=True, timeout=30)
    if check and out.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {out.stderr.strip()}")
    return out


def unavailable() -> str | None:
    """Why namespaces cannot be made here (None: they can): tried, not guessed."""
    if IP is None:
        return "needs iproute2's `ip` (not found on PATH or in /usr/sbin)"
    if os.geteuid() != 0:
        return "needs root to create network namespaces (ip netns add)"
    probe = f"tmzprobe{os.getpid()}{secrets.token_hex(2)}"
    try:
        _ip("netns", "add", probe)
    except Exception as exc:
        return f"cannot create a network namespace: {exc}"
    try:
        _ip("-n", probe, "link", "add", "p0", "type", "veth", "peer", "name", "p1")
        _ip("-n", probe, "link", "add", "b0", "type", "bridge")
    except Exception as exc:
        return f"cannot create a veth pair or a bridge in a namespace: {exc}"
    finally:
        _ip("netns", "del", probe, check=False)
    return None


class Host:
    """One namespace with one link (`eth0`) on the test's bridge."""

    def __init__(self, net: "Network", name: str, ns: str, addr: str):
        self.net, self.name, self.ns, self.addr = net, name, ns, addr
        self.extra_hosts: dict[str, str] = {}  # name -> address, over the network's names

    def argv(self, *cmd) -> list[str]:
        return [IP, "netns", "exec", self.ns, *map(str, cmd)]

    def run(self, *cmd, **kw) -> subprocess.CompletedProcess:
        return subprocess.run(self.argv(*cmd), capture_output=True, text=True, timeout=60, **kw)

    def link(self, up: bool) -> None:
        """Cut (`ip link set eth0 down`) or restore this host's link."""
        _ip("-n", self.ns, "link", "set", "eth0", "up" if up else "down")



class Network:
    """Namespaces on one bridge, for one test; `close()` removes everything it made (call it
    in a finalizer: it runs after a failure too, and is safe to call twice)."""

    def __init__(self):
        self.tag = f"tmz{os.getpid() % 100000}{secrets.token_hex(2)}"
        self.prefix = f"10.213.{random.randint(1, 254)}"
        self.lan = f"{self.tag}-lan"
        self.hosts: dict[str, Host] = {}
        self.aliases: dict[str, str] = {}  # name -> address
        self.namespaces: list[str] = []
        self.procs: list[Proc] = []
        self.made_etc_netns = False
        self._closed = False
        self._add_ns(self.lan)
        _ip("-n", self.lan, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.lan, "link", "set", "br0", "up")

    def _add_ns(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self.namespaces.append(ns)
        _ip("-n", ns, "link", "set", "lo", "up")

    def host(self, name: str, *aliases: str) -> Host:
        assert re.fullmatch(r"[a-z0-9]{1,10}", name), name
        ns = f"{self.tag}-{name}"
        addr = f"{self.prefix}.{len(self.hosts) + 2}"
        self._add_ns(ns)
        # both ends made inside our namespaces: no veth ever appears in the root namespace
        _ip("link", "add", "eth0", "netns", ns, "type", "veth", "peer", "name", f"v-{name}", "netns", self.lan)
        _ip("-n", self.lan, "link", "set", f"v-{name}", "master", "br0")
        _ip("-n", self.lan, "link", "set", f"v-{name}", "up")
        _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", "eth0")
        _ip("-n", ns, "link", "set", "eth0", "up")
        h = self.hosts[name] = Host(self, name, ns, addr)
        for n in (name, *aliases):
            self.aliases[n] = addr
        self.write_hosts()
        return h

    def write_hosts(self) -> None:
        """/etc/netns/<ns>/hosts of every host: the network's names, then the host's own."""
        if not ETC_NETNS.exists():
            ETC_NETNS.mkdir()
            self.made_etc_netns = True
        for h in self.hosts.values():
            d = ETC_NETNS / h.ns
            d.mkdir(exist_ok=True)
            names = {**self.aliases, **h.extra_hosts}
            lines = ["127.0.0.1 localhost", "::1 localhost"] + [f"{a} {n}" for n, a in names.items()]
            (d / "hosts").write_text("\n".join(lines) + "\n")

    def start(self, host: Host, cmd: list[str], log: Path, cwd: Path | None = None, env=None) -> "NsProc":
        p = NsProc(host, cmd, log, cwd=cwd, env=env)
        self.procs.append(p)
        return p

    def close(self) -> list[str]:
        """Stop every process in our namespaces, delete the namespaces (their veths and the
        bridge go with them) and our /etc/netns files.  Returns what could not be removed."""
        if self._closed:
            return []
        self._closed = True
        for p in self.procs:
            p.stop()
        left = []
        for ns in self.namespaces:  # anything else still running in a namespace we made
            pids = _ip("netns", "pids", ns, check=False).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
        for ns in reversed(self.namespaces):
            for _ in range(20):
                if _ip("netns", "del", ns, check=False).returncode == 0:
                    break
                time.sleep(0.2)
            else:
                left.append(f"namespace {ns}")
            shutil.rmtree(ETC_NETNS / ns, ignore_errors=True)
        if self.made_etc_netns:
            try:
                ETC_NETNS.rmdir()
            except OSError:
                pass
        listed = _ip("netns", "list", check=False).stdout
        left += [f"namespace {ns} still listed" for ns in self.namespaces if re.search(rf"^{re.escape(ns)}\b", listed, re.M)]
        return left


class NsProc(Proc):
    """helpers.Proc, but any command, run in a host's namespace (`ip netns exec NS ...`)."""

    def __init__(self, host: Host, cmd: list[str], log: Path, cwd=None, env=None):
        import queue

        self.host = host
        self.args = list(cmd)
        self.log_path = log
        self.err = open(log, "ab")
        bin_dir = str(Path(sys.executable).parent)  # `coordinator` and `worker`, as in the image
        full_env = {**os.environ, **(env or {})}
        full_env["PATH"] = bin_dir + os.pathsep + full_env.get("PATH", "")
        self.p = subprocess.Popen(host.argv(*cmd), stdout=subprocess.PIPE, stderr=self.err, stdin=subprocess.DEVNULL,
                                  cwd=cwd or ROOT, start_new_session=True, env=full_env)
        self.lines = queue.Queue()
        self.all_lines: list[str] = []
        self.pump = threading.Thread(target=self._pump, daemon=True)
        self.pump.start()

    def wait_for(self, text: str, timeout: float = 60.0, count: int = 1) -> None:
        """Until `text` appears `count` times in the log."""
        end = time.time() + timeout
        while self.stderr_all().count(text) < count:
            if self.p.poll() is not None:
                raise AssertionError(f"{self.args[:3]} ended ({self.p.returncode}); log:\n{self.stderr()}")
            if time.time() > end:
                raise AssertionError(f"no {text!r} (x{count}) in {timeout} s; log:\n{self.stderr()}")
            time.sleep(0.1)

    def stderr_all(self) -> str:
        try:
            return Path(self.log_path).read_text()
        except OSError:
            return ""


# ----------------------------------------------------------------------------- the compose topology

def _compose_services(tls: bool) -> dict:
    from test_deploy import parse_yaml

    services = parse_yaml((ROOT / "docker-compose.yml").read_text())["services"]
    if tls:
        over = parse_yaml((ROOT / "docker-compose.tls.yml").read_text())["services"]
        for name, extra in over.items():  # compose's merge: volumes by target, the rest replaced
            merged = {**services[name], **extra}
            if "volumes" in extra:
                vols = {v.split(":")[1]: v for v in services[name].get("volumes") or []}
                vols.update({v.split(":")[1]: v for v in extra["volumes"]})
                merged["volumes"] = list(vols.values())
            services[name] = merged
    return services


def _interpolate(arg: str, env: dict) -> str:
    return re.sub(r"\$\{(\w+)(:?-)([^}]*)\}", lambda m: env.get(m.group(1)) or m.group(3), arg)


class Deployment:
    """docker-compose.yml's services, each on a host of `net`: the router on `zenohd`, the
    coordinator on `coord`, workers on `w1`, `w2`, ...  Their commands are read from the compose
    files; the run's settings go in as the compose environment variables (RUN_NAME, RUN_SEED,
    GENERATIONS, POPULATION, ...)."""

    def __init__(self, net: Network, tmp: Path, tls: bool = False):
        self.net, self.tmp, self.tls = net, Path(tmp), tls
        self.services = _compose_services(tls)
        self.runs = self.tmp / "runs"
        self.fs = self.tmp / "fs"  # the containers' file systems: fs/ for zenohd (working_dir /), fs/app
        (self.fs / "app").mkdir(parents=True, exist_ok=True)
        self.router_host = net.hosts.get("zenohd") or net.host("zenohd")
        self.certs = None
        if tls:
            self.certs = self.tmp / "certs"
            # the certificates docker-compose.tls.yml asks for, by the script it names
            subprocess.run(["sh", str(ROOT / "deploy/tls/make-certs.sh"), str(self.certs), "zenohd", "localhost",
                            "127.0.0.1"], check=True, capture_output=True, cwd=self.tmp)
        self._mount_all()

    def _mount(self, container_path: str, host_path: str) -> None:
        """A compose bind mount: `host_path` (relative to the repository) appears at `container_path`."""
        src = Path(host_path)
        if host_path.startswith("./deploy/tls/certs"):
            src = self.certs
        elif not src.is_absolute():
            src = ROOT / host_path
        dst = self.fs / container_path.lstrip("/")
        dst.parent.mkdir(parents=True, exist_ok=True)
        if not dst.exists():
            dst.symlink_to(src)

    def _mount_all(self) -> None:
        for svc in self.services.values():
            for v in svc.get("volumes") or []:
                parts = v.split(":")
                if parts[0].startswith("./"):
                    self._mount(parts[1], parts[0])
        self._mount("/app/deploy/with-env.sh", "deploy/with-env.sh")  # the image holds the repository at /app
        for role in ("coordinator", "worker", "monitor"):
            self._mount(f"/app/deploy/tls/{role}.json5", f"deploy/tls/{role}.json5")

    def _path(self, arg: str) -> str:
        """A container path in a command, as the path of our stand-in file system."""
        if arg == "/runs":
            return str(self.runs)
        if arg.startswith("/app/") or arg.startswith("/etc/") or arg.startswith("/config/"):
            return str(self.fs / arg.lstrip("/"))
        return arg

    def _cwd(self, svc: dict) -> Path:
        wd = svc.get("working_dir") or "/app"
        return self.fs / wd.lstrip("/")

    def router(self, log_name: str = "router") -> NsProc:
        svc = self.services["zenohd"]
        cmd = [_interpolate(a, {}) for a in svc["command"]]
        assert cmd[0] in ("-c", "--config") and len(cmd) == 2, cmd  # zenohd -c FILE
        conf = self._path(cmd[1])
        p = self.net.start(self.router_host, [sys.executable, "-m", "coordinator.router", "--zenoh-config", conf],
                           self.tmp / f"{log_name}.log", cwd=self._cwd(svc))
        p.wait_for("router listening on", 60)
        return p

    def coordinator(self, host: Host, env: dict, *extra: str, log_name: str = "coordinator") -> NsProc:
        svc = self.services["coordinator"]
        environment = {k: _interpolate(v, env) for k, v in (svc.get("environment") or {}).items()}
        environment = {k: self._path(v) for k, v in {**environment, **env}.items()}
        cmd = [self._path(_interpolate(a, env)) for a in svc["command"]]
        return self.net.start(host, [*cmd, "--quiet", "--jsonl", *extra], self.tmp / f"{log_name}.log",
                              cwd=self._cwd(svc), env=environment)

    def worker(self, host: Host, env: dict | None = None, *extra: str) -> NsProc:
        svc = self.services["worker"]
        cmd = [self._path(_interpolate(a, env or {})) for a in svc["command"]]
        return self.net.start(host, [*cmd, *extra], self.tmp / f"worker-{host.name}.log", cwd=self._cwd(svc))

    def proxy(self, host: Host, delay_ms: float, listen_port: int = PORT) -> NsProc:
        """A delay proxy on `host`'s loopback in front of the router, and `zenohd` pointed at it
        in the host's hosts file: the host's services reach the router `delay_ms` later each way."""
        p = self.net.start(host, [sys.executable, str(TESTS / "netns.py"), "proxy", "--listen",
                                  f"127.0.0.1:{listen_port}", "--to", f"{self.router_host.addr}:{PORT}",
                                  "--delay-ms", str(delay_ms)], self.tmp / f"proxy-{host.name}.log")
        p.wait_for("proxy listening", 30)
        host.extra_hosts["zenohd"] = "127.0.0.1"
        self.net.write_hosts()
        return p


# ----------------------------------------------------------------------------- the delay proxy

class DelayProxy:
    """Forwards every connection to `target`, each chunk `delay_s` after it arrived, in each
    direction, in order.  Counts connections and bytes (printed on stdout once a second)."""

    def __init__(self, listen: tuple[str, int], target: tuple[str, int], delay_s: float, report: bool = True):
        self.listen, self.target, self.delay_s, self.report = listen, target, delay_s, report
        self.connections = 0
        self.bytes_up = 0  # client -> target
        self.bytes_down = 0

    async def _pump(self, reader, writer, up: bool) -> None:
        queue: asyncio.Queue = asyncio.Queue()
        loop = asyncio.get_running_loop()

        async def send():
            while True:
                due, data = await queue.get()
                wait = due - loop.time()
                if wait > 0:
                    await asyncio.sleep(wait)
                if data is None:
                    break
                writer.write(data)
                await writer.drain()
            try:
                writer.write_eof()
            except (OSError, RuntimeError):
                pass

        sender = asyncio.create_task(send())
        try:
            while True:
                data = await reader.read(65536)
                if not data:
                    break
                if up:
                    self.bytes_up += len(data)
                else:
                    self.bytes_down += len(data)
                queue.put_nowait((loop.time() + self.delay_s, data))
        except (OSError, asyncio.IncompleteReadError):
            pass
        finally:
            queue.put_nowait((loop.time() + self.delay_s, None))
        try:
            await sender
        except (OSError, ConnectionError):
            pass

    async def _handle(self, creader, cwriter) -> None:
        self.connections += 1
        try:
            treader, twriter = await asyncio.open_connection(*self.target)
        except OSError:
            cwriter.close()
            return
        try:
            await asyncio.gather(self._pump(creader, twriter, True), self._pump(treader, cwriter, False),
                                 return_exceptions=True)
        finally:
            for w in (cwriter, twriter):
                w.close()

    async def serve(self, ready=None) -> None:
        server = await asyncio.start_server(self._handle, *self.listen, reuse_address=True)
        self.port = server.sockets[0].getsockname()[1]
        print(f"proxy listening on {self.listen[0]}:{self.port} -> {self.target[0]}:{self.target[1]} "
              f"delay {self.delay_s * 1000:.0f} ms each way", file=sys.stderr, flush=True)
        if ready is not None:
            ready.set()
        async with server:
            while True:
                await asyncio.sleep(1.0)
                if self.report:
                    print(json.dumps({"connections": self.connections, "up": self.bytes_up, "down": self.bytes_down}),
                          flush=True)


def start_proxy_thread(listen: tuple[str, int], target: tuple[str, int], delay_s: float) -> DelayProxy:
    """A DelayProxy in a daemon thread of this process (for tests on loopback)."""
    proxy = DelayProxy(listen, target, delay_s, report=False)
    ready = threading.Event()
    threading.Thread(target=lambda: asyncio.run(proxy.serve(ready)), daemon=True, name="delay-proxy").start()
    assert ready.wait(10), "the proxy did not start"
    return proxy


def _hostport(text: str) -> tuple[str, int]:
    host, port = text.rsplit(":", 1)
    return host, int(port)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python tests/netns.py")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("proxy", help="a delay-and-forward TCP proxy")
    p.add_argument("--listen", required=True, type=_hostport, metavar="HOST:PORT")
    p.add_argument("--to", required=True, type=_hostport, metavar="HOST:PORT")
    p.add_argument("--delay-ms", required=True, type=float)
    args = ap.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        asyncio.run(DelayProxy(args.listen, args.to, args.delay_ms / 1000.0).serve())
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
