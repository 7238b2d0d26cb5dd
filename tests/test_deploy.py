"""Many machines (issue 5): the Docker Compose files checked statically (no Docker engine
here), and the same topology as plain processes on loopback: a standalone router, a client
coordinator and client workers; over TLS; with user/password and access control; and through
a router killed and restarted mid-run."""
import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from helpers import ROOT, Procs, assert_same_run, free_port, generation_of, run_outcome

RUN = ["--name", "d", "--seed", "3", "--population", "60", "--generations", "40"]
RUN_DIR = "d-3"
GENERATIONS = 40


# ----------------------------------------------------------------------------- a tiny YAML
# PyYAML is not a dependency: the compose files are written in this subset (block mappings,
# block sequences of scalars, one-line flow sequences, quoted or plain scalars, comments),
# and anything else is refused so that the check cannot silently misread a file.

def _strip_comment(line: str) -> str:
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1] in " \t"):
            return line[:i].rstrip()
    return line.rstrip()


def _split_flow(text: str) -> list[str]:
    parts, cur, quote = [], "", None
    for ch in text:
        if quote:
            cur += ch
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
            cur += ch
        elif ch == ",":
            parts.append(cur.strip())
            cur = ""
        else:
            cur += ch
    if cur.strip():
        parts.append(cur.strip())
    return parts


def _scalar(text: str):
    text = text.strip()
    if text.startswith("["):
        assert text.endswith("]"), f"unsupported YAML: {text!r}"
        return [_scalar(p) for p in _split_flow(text[1:-1])]
    if text.startswith('"'):
        return json.loads(text)
    if text.startswith("'"):
        assert text.endswith("'"), f"unsupported YAML: {text!r}"
        return text[1:-1].replace("''", "'")
    assert not text or text[0] not in "{&*!|>%@`", f"unsupported YAML: {text!r}"
    return text


def parse_yaml(text: str):
    lines = []
    for raw in text.splitlines():
        assert "\t" not in raw[: len(raw) - len(raw.lstrip())], "tabs in indentation"
        line = _strip_comment(raw)
        if line.strip():
            lines.append((len(line) - len(line.lstrip()), line.strip()))

    def block(i: int, indent: int):
        if lines[i][1].startswith("- ") or lines[i][1] == "-":
            out = []
            while i < len(lines) and lines[i][0] == indent and lines[i][1].startswith("-"):
                item = lines[i][1][1:].strip()
                assert not re.match(r"^[\w.-]+:(\s|$)", item), f"mappings in sequences are unsupported: {item!r}"
                out.append(_scalar(item))
                i += 1
            return out, i
        out = {}
        while i < len(lines) and lines[i][0] == indent:
            m = re.match(r"^([\w.-]+|\"[^\"]*\"):(?:\s+(.*))?$", lines[i][1])
            assert m, f"unsupported YAML line: {lines[i][1]!r}"
            key = m.group(1).strip('"')
            assert key not in out, f"duplicate key {key}"
            rest = m.group(2)
            if rest is None or rest == "":
                if i + 1 < len(lines) and lines[i + 1][0] > indent:
                    out[key], i = block(i + 1, lines[i + 1][0])
                else:
                    out[key], i = None, i + 1
            else:
                out[key], i = _scalar(rest), i + 1
        return out, i

    doc, i = block(0, lines[0][0])
    assert i == len(lines), f"unparsed YAML from line {lines[i][1]!r}"
    return doc


def test_the_tiny_yaml_parser():
    doc = parse_yaml('a: 1  # c\nb:\n  - "x # y"\n  - z\nc: ["p", q]\nd:\n  e: \'it\'\'s\'\nf:\n')
    assert doc == {"a": "1", "b": ["x # y", "z"], "c": ["p", "q"], "d": {"e": "it's"}, "f": None}
    with pytest.raises(AssertionError):
        parse_yaml("a: &anchor 1\n")


# ----------------------------------------------------------------------------- static checks

def _compose(name="docker-compose.yml") -> dict:
    return parse_yaml((ROOT / name).read_text())


def _interpolate(arg: str, env: dict | None = None) -> str:
    """Compose's ${VAR:-default} / ${VAR-default} with an empty environment (the defaults)."""
    env = env or {}
    return re.sub(r"\$\{(\w+)(:?-)([^}]*)\}",
                  lambda m: env.get(m.group(1)) or m.group(3), arg)


def _zenoh_file(path: Path) -> dict:
    import zenoh

    cfg = zenoh.Config.from_file(str(path))
    return {k: json.loads(cfg.get_json(k)) for k in
            ("mode", "listen/endpoints", "connect/endpoints", "scouting/multicast/enabled")}


def _port(endpoint: str) -> int:
    return int(endpoint.rsplit(":", 1)[1])


def _mounts(service: dict) -> dict:
    """{container path: host path} of a service's bind mounts and volumes."""
    out = {}
    for v in service.get("volumes") or []:
        parts = v.split(":")
        out[parts[1]] = parts[0]
    return out


def _coordinator_argv(service: dict) -> list[str]:
    """The `coordinator ...` argv inside the with-env.sh wrapper."""
    cmd = [_interpolate(a) for a in service["command"]]
    assert cmd[:2] == ["sh", "/app/deploy/with-env.sh"], cmd
    assert (ROOT / "deploy" / "with-env.sh").is_file()
    return cmd[2:]


def test_compose_services_connect_to_the_router_it_runs():
    doc = _compose()
    services = doc["services"]
    assert set(services) >= {"zenohd", "coordinator", "worker"}
    z = services["zenohd"]
    # the router image is pinned to a 1.x release
    repo, _, tag = z["image"].partition(":")
    assert repo == "eclipse/zenoh" and re.fullmatch(r"1\.\d+\.\d+", tag), z["image"]
    # its config is the mounted deploy/zenohd.json5
    assert z["command"][0] in ("-c", "--config") and len(z["command"]) == 2
    conf_in_container = z["command"][1]
    host_conf = _mounts(z)[conf_in_container]
    assert host_conf == "./deploy/zenohd.json5"
    router = _zenoh_file(ROOT / host_conf)
    assert router["mode"] == "router"
    assert router["scouting/multicast/enabled"] is False
    (listen,) = router["listen/endpoints"]
    assert listen.startswith("tcp/") and _port(listen) == 7447
    published = [_interpolate(p) for p in z.get("ports", [])]
    assert any(p.split(":")[-1] == "7447" for p in published), published

    # the coordinator: a client of tcp/zenohd:7447, no local workers, runs into the named volume
    from coordinator.cli import parser as coordinator_parser

    c = services["coordinator"]
    argv = _coordinator_argv(c)
    assert argv[0] == "coordinator"
    args = coordinator_parser().parse_args(argv[1:])
    assert args.command == "run" and args.workers == 0
    assert args.connect == ["tcp/zenohd:7447"] and not args.listen
    assert args.out == "/runs" and _mounts(c)["/runs"] == "runs"
    assert "runs" in doc["volumes"]
    assert c.get("build") == "."
    # the optional run.toml is mounted where RUN_CONFIG points by default
    assert _interpolate(c["environment"]["RUN_CONFIG"]) == "/config/run.toml"
    assert _mounts(c)["/config/run.toml"] == "./deploy/run.toml"
    tomllib.loads((ROOT / "deploy" / "run.toml").read_text())

    # workers: clients of the same router, --jobs from WORKER_JOBS (default 1), scalable
    from worker.cli import parser as worker_parser

    w = services["worker"]
    assert w["command"][0] == "worker"
    assert "${WORKER_JOBS:-1}" in w["command"]
    wargs = worker_parser().parse_args([_interpolate(a) for a in w["command"][1:]])
    assert wargs.connect == ["tcp/zenohd:7447"] and wargs.jobs == 1 and wargs.mode == "client"
    assert wargs.jobs == int(_interpolate("${WORKER_JOBS:-1}"))
    assert "container_name" not in w, "a fixed container name prevents --scale worker=N"
    assert not w.get("ports"), "published ports prevent --scale worker=N"
    assert w.get("image") == c.get("image") and w.get("build") == "."
    # every endpoint names the router service and its port
    for ep in args.connect + wargs.connect:
        host, port = ep.split("/", 1)[1].rsplit(":", 1)
        assert host in services and services[host] is z and int(port) == _port(listen)


def test_compose_passes_every_setting_variable_to_the_wrapper(tmp_path):
    """with-env.sh turns set variables into flags; compose forwards each of them."""
    script = (ROOT / "deploy" / "with-env.sh").read_text()
    read = set(re.findall(r"\$\{(\w+):-\}", script))
    env_block = _compose()["services"]["coordinator"]["environment"]
    assert read and read <= set(env_block), read - set(env_block)
    printer = [sys.executable, "-c", "import json, sys; print(json.dumps(sys.argv[1:]))"]
    env = {"PATH": os.environ["PATH"], "RUN_SEED": "7", "GENERATIONS": "20", "RUN_CONFIG": "/config/run.toml",
           "RUN_NAME": "", "RESUME": ""}
    out = subprocess.run(["sh", str(ROOT / "deploy" / "with-env.sh"), *printer, "run", "--workers", "0"],
                         capture_output=True, text=True, env=env, check=True).stdout
    assert json.loads(out) == ["run", "--workers", "0", "--config", "/config/run.toml", "--seed", "7",
                               "--generations", "20"]


def test_tls_compose_override_matches_its_router():
    base, tls = _compose(), _compose("docker-compose.tls.yml")
    z = tls["services"]["zenohd"]
    mounts = _mounts(z)
    conf = base["services"]["zenohd"]["command"][1]
    assert mounts[conf] == "./deploy/tls/router.json5"
    router = _zenoh_file(ROOT / "deploy" / "tls" / "router.json5")
    (listen,) = router["listen/endpoints"]
    assert listen.startswith("tls/") and _port(listen) == 7447 and router["scouting/multicast/enabled"] is False
    # relative certificate paths resolve from the working directory the certificates are mounted under
    assert z["working_dir"] == "/" and mounts["/deploy/tls/certs"] == "./deploy/tls/certs"
    from coordinator.cli import parser as coordinator_parser
    from worker.cli import parser as worker_parser

    cargs = coordinator_parser().parse_args(_coordinator_argv(tls["services"]["coordinator"])[1:])
    wcmd = [_interpolate(a) for a in tls["services"]["worker"]["command"]]
    wargs = worker_parser().parse_args(wcmd[1:])
    for role, a in (("coordinator", cargs), ("worker", wargs)):
        assert a.connect == ["tls/zenohd:7447"]
        assert a.zenoh_config == f"deploy/tls/{role}.json5" and (ROOT / a.zenoh_config).is_file()
        assert _mounts(tls["services"][role])["/app/deploy/tls/certs"] == "./deploy/tls/certs"


def test_every_deploy_config_is_valid_zenoh_json5():
    files = sorted((ROOT / "deploy").rglob("*.json5"))
    assert len(files) >= 7
    for f in files:
        conf = _zenoh_file(f)
        assert conf["scouting/multicast/enabled"] is False, f
        assert conf["mode"] in ("router", "client"), f


def test_endpoints_in_messages_are_the_ones_the_mode_uses():
    """The one reader of a configuration's endpoints (the router's banner, the worker's "still
    waiting" warning): the first key set, and zenoh's per-mode defaults read for the mode."""
    import zenoh

    from common.wire.zconfig import endpoints, make_config

    cfg = make_config("client", connect=["tcp/10.0.0.1:7447"], listen=["tcp/0.0.0.0:7448"])
    assert endpoints(cfg, "client") == ["tcp/10.0.0.1:7447"]
    assert endpoints(cfg, "router", ("listen/endpoints",)) == ["tcp/0.0.0.0:7448"]
    assert endpoints(make_config("client", listen=["tcp/0.0.0.0:7449"]), "client") == ["tcp/0.0.0.0:7449"]
    default = zenoh.Config()  # listen: {"router": [...], "peer": [...]}, connect: []
    assert endpoints(default, "router", ("listen/endpoints",)) == ["tcp/[::]:7447"]
    assert endpoints(default, "client") == []


def test_dockerfile_installs_the_project_like_the_readme():
    text = (ROOT / "Dockerfile").read_text()
    lines = [l.strip() for l in re.sub(r"\\\n", " ", text).splitlines() if l.strip() and not l.startswith("#")]
    assert lines[0] == "FROM python:3.11-slim"
    runs = [l for l in lines if l.startswith("RUN ")]
    assert any(re.search(r"\bpip install (\S+ )*\.(\[[\w,]+\])?(\s|$)", r) for r in runs), runs
    env = " ".join(l for l in lines if l.startswith("ENV "))
    m = re.search(r"NUMBA_CACHE_DIR=(\S+)", env)
    assert m and any(m.group(1) in r or "$NUMBA_CACHE_DIR" in r for r in runs if "chown" in r)
    # everything pyproject installs is copied into the build before `pip install .`
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    copied = {l.split()[1] for l in lines if l.startswith("COPY ")}
    assert "pyproject.toml" in copied
    for pattern in pyproject["tool"]["setuptools"]["packages"]["find"]["include"]:
        pkg = pattern.rstrip("*")
        assert pkg in copied, f"package {pkg} is not copied into the image"
    readme = ROOT / "README.md"
    if readme.is_file():  # the image installs the project the way the README says
        assert re.search(r"pip install (-e )?'?\.(\[[\w,]+\])?'?", readme.read_text())
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert "deploy/tls/certs" in ignored and "deploy/usrpwd/credentials.txt" in ignored


# ----------------------------------------------------------------------------- on loopback

def _wait_for(proc, text: str, timeout: float = 60.0) -> None:
    end = time.time() + timeout
    while text not in proc.stderr():
        if proc.p.poll() is not None:
            raise AssertionError(f"process ended ({proc.p.returncode}); log:\n{proc.stderr()}")
        if time.time() > end:
            raise AssertionError(f"no {text!r} in {timeout} s; log:\n{proc.stderr()}")
        time.sleep(0.1)


def _router(procs: Procs, port: int | None, *args) -> "object":
    extra = ["--listen", f"tcp/127.0.0.1:{port}"] if port else []
    r = procs.start(["-m", "coordinator.router", *extra, *args], "router")
    _wait_for(r, "router listening on")
    return r


def _coordinator(procs: Procs, out: Path, endpoint: str, *args):
    return procs.coordinator(out, *RUN, "--workers", "0", "--connect", endpoint, *args)


def _worker(procs: Procs, endpoint: str, *args):
    return procs.start(["-m", "worker", "--connect", endpoint, "--jobs", "1", *args], "worker")


def _complete(c, run_dir: Path):
    assert c.wait(240) == 0, c.stderr()
    rows = (run_dir / "history.csv").read_text().strip().splitlines()
    assert len(rows) == GENERATIONS + 1, rows
    assert json.loads(c.all_lines[-1])["summary"]["generations"] == GENERATIONS


def _refused(config, seconds: float = 2.0) -> bool:
    """Whether a session with `config` fails to open within `seconds`: zenoh's own answer,
    once told not to retry for ever."""
    import zenoh

    config.insert_json5("connect/timeout_ms", str(int(seconds * 1000)))
    config.insert_json5("connect/exit_on_failure", "true")
    try:
        with zenoh.open(config):
            return False
    except Exception:
        return True


def _assert_refused_worker(w, timeout: float = 30.0):
    """A worker left out reports it (and never served anything)."""
    _wait_for(w, "no job answered for", timeout)
    log = w.stderr()
    assert "not connected to a router" in log and "check endpoints, TLS, credentials" in log, log
    assert "serving namespace" not in log, log
    assert w.p.poll() is None  # it keeps retrying


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The compose topology as processes: `python -m coordinator.router` with the compose router's
    own config (deploy/zenohd.json5, its endpoint replaced by --listen), a client coordinator
    and two client workers, every one a separate process."""
    tmp = tmp_path_factory.mktemp("topology")
    ps = Procs(tmp)
    try:
        port = free_port()
        _router(ps, port, "--zenoh-config", str(ROOT / "deploy" / "zenohd.json5"))
        ep = f"tcp/127.0.0.1:{port}"
        c = _coordinator(ps, tmp / "runs", ep)
        workers = [_worker(ps, ep), _worker(ps, ep)]
        _complete(c, tmp / "runs" / RUN_DIR)
        summary = json.loads(c.all_lines[-1])["summary"]
        assert all(w.p.poll() is None for w in workers)
    finally:
        ps.close()
    return tmp / "runs" / RUN_DIR, summary


def test_compose_topology_as_processes(reference):
    run_dir, summary = reference
    hist, best = run_outcome(run_dir)
    assert len(hist.strip().splitlines()) == GENERATIONS + 1 and len(best) == GENERATIONS
    assert summary["workers"] == 2 and summary["agent_steps"] > 0


def test_router_killed_and_restarted_mid_run(reference, procs, tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = _router(procs, port)
    c = _coordinator(procs, tmp_path / "runs", ep)
    workers = [_worker(procs, ep), _worker(procs, ep)]
    c.wait_line(lambda l: (generation_of(l) or 0) >= 2, timeout=120)
    router.kill()  # SIGKILL, in the middle of the run
    router.wait(10)
    assert c.p.poll() is None, "the run ended before the router was killed"
    time.sleep(1.0)
    _router(procs, port)  # same port; every client reconnects on its own
    _complete(c, tmp_path / "runs" / RUN_DIR)
    assert_same_run(reference[0], tmp_path / "runs" / RUN_DIR)
    assert all(w.p.poll() is None for w in workers)
    events = [json.loads(l) for l in (tmp_path / "runs" / RUN_DIR / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "worker_left" for e in events), "the outage went unnoticed"


def _from_template(src: Path, dst: Path, replace: dict) -> Path:
    text = src.read_text()
    for old, new in replace.items():
        assert old in text, f"{old!r} not in {src}"
        text = text.replace(old, new)
    dst.write_text(text)
    return dst


def _tls_router(procs, tmp_path) -> tuple[str, dict, Path, int]:
    """deploy/tls/router.json5 with certificates made by deploy/tls/make-certs.sh, on a free
    loopback port: (endpoint, {role: client config}, certificate directory, port)."""
    certs = tmp_path / "certs"
    # the CA and certificates, made by the script docs/DEPLOY.md describes (openssl CLI)
    subprocess.run(["sh", str(ROOT / "deploy" / "tls" / "make-certs.sh"), str(certs), "localhost", "127.0.0.1"],
                   check=True, capture_output=True, cwd=tmp_path)
    for name in ("ca", "router", "coordinator", "worker", "monitor"):
        assert (certs / f"{name}.crt").is_file() and (certs / f"{name}.key").is_file()
    port = free_port()
    paths = {"deploy/tls/certs/": f"{certs}/"}
    router_conf = _from_template(ROOT / "deploy/tls/router.json5", tmp_path / "router.json5",
                                 {**paths, "tls/0.0.0.0:7447": f"tls/127.0.0.1:{port}"})
    conf = {r: _from_template(ROOT / f"deploy/tls/{r}.json5", tmp_path / f"{r}.json5", paths)
            for r in ("coordinator", "worker", "monitor")}
    _router(procs, None, "--zenoh-config", str(router_conf))
    return f"tls/127.0.0.1:{port}", conf, certs, port


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")
def test_tls_on_loopback_and_plain_tcp_refused(reference, procs, tmp_path):
    from common.wire.zconfig import make_config

    ep, conf, certs, port = _tls_router(procs, tmp_path)
    # the templates' endpoint (tls/zenohd:7447) is replaced by --connect
    c = _coordinator(procs, tmp_path / "runs", ep, "--zenoh-config", str(conf["coordinator"]))
    w = _worker(procs, ep, "--zenoh-config", str(conf["worker"]))
    plain = _worker(procs, f"tcp/127.0.0.1:{port}", "--warn-after", "2")  # no TLS: left out
    _complete(c, tmp_path / "runs" / RUN_DIR)
    assert_same_run(reference[0], tmp_path / "runs" / RUN_DIR)
    assert json.loads(c.all_lines[-1])["summary"]["workers"] == 1  # the TLS worker only
    _assert_refused_worker(plain)
    # zenoh's own verdicts, with retries off: plain TCP, and TLS without a client certificate,
    # are refused; TLS with the worker's certificate is accepted
    assert _refused(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
    no_cert = make_config(mode="client", connect=[ep])
    no_cert.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(certs / "ca.crt")))
    assert _refused(no_cert)
    assert not _refused(make_config(connect=[ep], config_file=conf["worker"]))
    assert "serving namespace" in w.stderr()


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")
def test_status_through_a_tls_router(procs, tmp_path):
    """Through the TLS router, `coordinator status` with the coordinator's certificate or the
    monitor's sees the job and its worker (docs/DEPLOY.md); with a worker's certificate the
    access rules hide every job's status; the monitor's certificate can take no work."""
    import zenoh

    from common.wire.envelope import Request
    from common.wire.zconfig import make_config

    ep, conf, _, _ = _tls_router(procs, tmp_path)
    c = procs.coordinator(tmp_path / "runs", "--name", "tls", "--seed", "1", "--population", "100",
                          "--generations", "100000", "--workers", "0", "--connect", ep,
                          "--zenoh-config", str(conf["coordinator"]))
    _worker(procs, ep, "--zenoh-config", str(conf["worker"]))
    c.wait_line(lambda l: (generation_of(l) or 0) >= 2)

    def status(role):
        out = subprocess.run([sys.executable, "-m", "coordinator", "status", "--json", "--connect", ep,
                              "--zenoh-config", str(conf[role])], capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout)

    for role in ("coordinator", "monitor"):
        got = status(role)
        assert [j["name"] for j in got["jobs"]] == ["tls"] and len(got["workers"]) == 1, (role, got)
        assert got["workers"][0]["items"] > 0 and got["dropped"] == 0
    assert status("worker") == {"jobs": [], "workers": [], "dropped": 0}
    with zenoh.open(make_config(connect=[ep], config_file=conf["monitor"])) as s:
        replies = [r for _ in range(3) for r in s.get("tmaze/job/*/work", payload=Request("m").encode(), timeout=2)
                   if r.ok is not None]
    assert replies == []
    c.stop()


def _usrpwd_router(procs, tmp_path) -> tuple[str, dict]:
    """deploy/usrpwd/router.json5 with the example credentials, on a free loopback port:
    (endpoint, {role: client config})."""
    creds = tmp_path / "credentials.txt"
    shutil.copy(ROOT / "deploy/usrpwd/credentials.example.txt", creds)
    port = free_port()
    router_conf = _from_template(ROOT / "deploy/usrpwd/router.json5", tmp_path / "router.json5",
                                 {"deploy/usrpwd/credentials.txt": str(creds),
                                  "tcp/0.0.0.0:7447": f"tcp/127.0.0.1:{port}"})
    _router(procs, None, "--zenoh-config", str(router_conf))
    return f"tcp/127.0.0.1:{port}", {r: ROOT / f"deploy/usrpwd/{r}.json5" for r in ("coordinator", "worker", "monitor")}


def test_user_password_and_access_control(reference, procs, tmp_path):
    import zenoh

    from common.wire.zconfig import make_config

    ep, conf = _usrpwd_router(procs, tmp_path)
    wrong = _from_template(conf["worker"], tmp_path / "wrong.json5",
                           {"change-me-worker-password": "not-the-password"})
    c = _coordinator(procs, tmp_path / "runs", ep, "--zenoh-config", str(conf["coordinator"]))
    w = _worker(procs, ep, "--zenoh-config", str(conf["worker"]))
    intruder = _worker(procs, ep, "--zenoh-config", str(wrong), "--warn-after", "2")
    anonymous = _worker(procs, ep, "--warn-after", "2")  # no credentials at all
    _complete(c, tmp_path / "runs" / RUN_DIR)
    assert_same_run(reference[0], tmp_path / "runs" / RUN_DIR)
    assert json.loads(c.all_lines[-1])["summary"]["workers"] == 1
    _assert_refused_worker(intruder)
    _assert_refused_worker(anonymous)
    assert _refused(make_config(connect=[ep], config_file=wrong))

    # access control: a worker's credentials cannot pose as a job, a coordinator's can
    w.stop()  # (so that it does not ask our test queryables for work)
    def session(role):
        return zenoh.open(make_config(connect=[ep], config_file=conf[role]))

    with session("worker") as fake, session("coordinator") as coord, session("worker") as asker:
        fake.declare_queryable("tmaze/job/fake/work", lambda q: q.reply("tmaze/job/fake/work", b"fake"))
        coord.declare_queryable("tmaze/job/real/work", lambda q: q.reply("tmaze/job/real/work", b"real"))
        time.sleep(0.5)
        answers = set()
        for _ in range(5):
            answers |= {r.ok.payload.to_bytes() for r in asker.get("tmaze/job/*/work", timeout=2) if r.ok}
            if b"real" in answers:
                break
            time.sleep(0.3)
        assert answers == {b"real"}


def test_status_through_a_user_password_router(procs, tmp_path):
    """`coordinator status` with the monitor's credentials sees the job and its worker; with a
    worker's credentials the access rules hide every job's status."""
    ep, conf = _usrpwd_router(procs, tmp_path)
    c = procs.coordinator(tmp_path / "runs", "--name", "secure", "--seed", "1", "--population", "100",
                          "--generations", "100000", "--workers", "0", "--connect", ep,
                          "--zenoh-config", str(conf["coordinator"]))
    _worker(procs, ep, "--zenoh-config", str(conf["worker"]))
    c.wait_line(lambda l: (generation_of(l) or 0) >= 2)

    def status(role):
        out = subprocess.run([sys.executable, "-m", "coordinator", "status", "--json", "--connect", ep,
                              "--zenoh-config", str(conf[role])], capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout)

    got = status("monitor")
    assert [j["name"] for j in got["jobs"]] == ["secure"] and len(got["workers"]) == 1
    assert got["workers"][0]["items"] > 0
    assert status("worker") == {"jobs": [], "workers": [], "dropped": 0}
    # a monitor can read the status but never take work (so it can hold no lease to forge results for)
    import zenoh

    from common.wire.envelope import Request
    from common.wire.zconfig import make_config

    with zenoh.open(make_config(connect=[ep], config_file=conf["monitor"])) as s:
        replies = [r for _ in range(3) for r in s.get("tmaze/job/*/work", payload=Request("m").encode(), timeout=2)
                   if r.ok is not None]
    assert replies == []
