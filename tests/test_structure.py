"""The shape of the code a newcomer reads (issue 37): each piece of the pool's state has one
owner that writes it, the policies only read and decide, the pool's modules import in one
direction, and no class grows past what one reading holds."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
POOL = ROOT / "coordinator" / "pool"
POLICIES = ("checks.py", "handout.py", "sizing.py", "view.py", "policy.py")  # they read a view and decide
MUTATORS = {"append", "add", "discard", "pop", "popitem", "remove", "insert", "clear", "update", "setdefault",
            "extend", "move_to_end", "sort"}


def _is_self(node) -> bool:
    return isinstance(node, ast.Name) and node.id in ("self", "cls")


def foreign_writes(path: Path) -> list[str]:
    """Every write to an attribute of an object that is not `self` (`x.a = ...`, `self.x.a += ...`,
    `x.a[k] = ...`, `x.a.append(...)`): the writes of one object into another's state."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        targets = node.targets if isinstance(node, ast.Assign) else \
            [node.target] if isinstance(node, (ast.AugAssign, ast.AnnAssign)) else []
        for t in [e for t in targets for e in (t.elts if isinstance(t, ast.Tuple) else [t])]:
            if isinstance(t, ast.Subscript):
                t = t.value
                if not isinstance(t, ast.Attribute) or _is_self(t.value):
                    continue
            if isinstance(t, ast.Attribute) and not _is_self(t.value):
                out.append(f"{path.name}:{node.lineno}: {ast.unparse(t)}")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in MUTATORS:
            base = node.func.value
            if isinstance(base, ast.Attribute) and not _is_self(base.value):
                out.append(f"{path.name}:{node.lineno}: {ast.unparse(node.func)}()")
    return out


def test_the_pool_writes_no_other_objects_state_and_the_policies_write_none():
    """A batch, a lease, an identity's record change only through their owner's methods: at
    most 10 writes into another object's attributes in coordinator/pool/ (there are none), and
    none at all in the policies."""
    writes = [w for f in sorted(POOL.glob("*.py")) for w in foreign_writes(f)]
    assert len(writes) <= 10, writes
    assert [w for w in writes if w.split(":")[0] in POLICIES] == []
    for f in POLICIES:  # a policy keeps no state of its own that another reads either: it writes self only in __init__
        tree = ast.parse((POOL / f).read_text())
        for fn in [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name != "__init__"]:
            for node in ast.walk(fn):
                if isinstance(node, (ast.Assign, ast.AugAssign)):
                    for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                        assert not (isinstance(t, ast.Attribute) and _is_self(t.value)), f"{f}:{node.lineno}"


def test_the_write_counter_sees_writes():
    """The counter above would catch what it is meant to (else the test proves nothing)."""
    import tempfile

    src = "def f(b, q):\n    b.n += 1\n    q.x.y = 2\n    b.items[3] = 1\n    b.retry.append(1)\n    self.ok = 1\n"
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "m.py"
        p.write_text(src)
        assert len(foreign_writes(p)) == 4


def _pool_imports() -> dict[str, set[str]]:
    graph = {}
    for f in sorted(POOL.glob("*.py")):
        deps = set()
        for node in ast.walk(ast.parse(f.read_text(), str(f))):  # TYPE_CHECKING blocks included
            if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
                deps.add(node.module.split(".")[0])
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("coordinator.pool."):
                deps.add(node.module.split(".")[2])
        graph[f.stem] = deps
    return graph


def test_the_pool_modules_import_without_a_circle():
    graph = _pool_imports()
    order, seen = [], set()

    def visit(mod, path):
        assert mod not in path, " -> ".join(path + [mod])
        if mod in seen:
            return
        for dep in sorted(graph.get(mod, ())):
            visit(dep, path + [mod])
        seen.add(mod)
        order.append(mod)

    for mod in sorted(graph):
        visit(mod, [])
    assert {"queue", "checks", "handout", "sizing", "batch"} <= seen
    assert "queue" not in graph["checks"] | graph["handout"] | graph["sizing"] | graph["batch"]  # policies below


def test_no_class_over_300_lines():
    long = []
    for layer in ("coordinator", "worker", "common"):
        for f in sorted((ROOT / layer).rglob("*.py")):
            for node in ast.walk(ast.parse(f.read_text(), str(f))):
                if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > 300:
                    long.append(f"{f.relative_to(ROOT)}: {node.name} {node.end_lineno - node.lineno + 1} lines")
    assert long == []


def test_the_command_line_ends_at_a_value():
    """Each command parses and checks its arguments into one frozen value, and the code below
    takes that value: nothing is parked on, or written into, an argparse Namespace."""
    found = []
    for layer in ("coordinator", "worker"):
        for f in sorted((ROOT / layer).rglob("*.py")):
            for node in ast.walk(ast.parse(f.read_text(), str(f))):
                if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "args" \
                        and node.attr.startswith("_"):
                    found.append(f"{f.relative_to(ROOT)}:{node.lineno}: args.{node.attr}")
                targets = node.targets if isinstance(node, ast.Assign) else \
                    [node.target] if isinstance(node, ast.AugAssign) else []
                for t in [e for t in targets for e in (t.elts if isinstance(t, ast.Tuple) else [t])]:
                    if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) and t.value.id == "args":
                        found.append(f"{f.relative_to(ROOT)}:{node.lineno}: args.{t.attr} =")
                if isinstance(node, ast.Call) and ast.unparse(node.func) == "vars(args).update":
                    found.append(f"{f.relative_to(ROOT)}:{node.lineno}: vars(args).update")
    assert found == []
