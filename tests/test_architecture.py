"""The layering the docs promise: no import cycle among stzjax's modules, no private name imported from
another module, an explicit __all__ in every module, and docs/ARCHITECTURE.md naming every module.

Imports are read with ast (module-level and function-level alike: a lazy import is still an edge)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "stzjax"


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _resolve(mod: str, is_pkg: bool, level: int, name: str | None) -> str:
    base = mod.split(".")
    if not is_pkg:
        base = base[:-1]
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


def _imports(mod: str):
    """(target module, imported names) for every import in mod that lands inside stzjax."""
    path = MODULES[mod]
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("stzjax"):
                    yield a.name, []
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(mod, is_pkg, node.level, node.module) if node.level else (node.module or "")
            if not target.startswith("stzjax"):
                continue
            names = [a.name for a in node.names]
            # `from . import x` / `from .pkg import mod`: the edge goes to the submodule
            subs = [n for n in names if f"{target}.{n}" in MODULES]
            for n in subs:
                yield f"{target}.{n}", []
            rest = [n for n in names if n not in subs]
            if rest or not subs:
                yield target, rest


def _graph() -> dict[str, set[str]]:
    g = {}
    for mod in MODULES:
        edges = set()
        for target, _ in _imports(mod):
            if target in MODULES and target != mod:
                edges.add(target)
        g[mod] = edges
    return g


def test_no_import_cycle():
    """A package importing its own submodules (re-exports) is not a cycle; anything else is."""
    g = _graph()

    def is_reexport(a, b):
        return MODULES[a].name == "__init__.py" and b.startswith(a + ".")

    state: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(g[m]):
            if is_reexport(m, n) or (MODULES[n].name == "__init__.py" and m.startswith(n + ".")):
                continue
            if state.get(n) == 1:
                cycles.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_no_private_name_imported_across_modules():
    bad = []
    for mod in MODULES:
        for target, names in _imports(mod):
            if target == mod:
                continue
            bad += [f"{mod} imports {target}.{n}" for n in names if n.startswith("_") and n != "__version__"]
            if target.rsplit(".", 1)[-1].startswith("_") and target in MODULES and not target.endswith("__init__"):
                if not target.startswith(mod.rsplit(".", 1)[0] + "."):
                    bad.append(f"{mod} imports private module {target}")
    assert not bad, bad


@pytest.mark.parametrize("mod", sorted(m for m in MODULES if not m.rsplit(".", 1)[-1].startswith("_")
                                       and m not in ("stzjax.cli",)))
def test_module_declares_its_public_api(mod):
    tree = ast.parse(MODULES[mod].read_text())
    names = {t.id for node in tree.body if isinstance(node, (ast.Assign, ast.AnnAssign))
             for t in (node.targets if isinstance(node, ast.Assign) else [node.target]) if isinstance(t, ast.Name)}
    assert "__all__" in names, f"{mod} has no __all__"


def test_architecture_doc_lists_every_module():
    doc = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    missing = [m for m in MODULES if m != "stzjax" and f"`{m.split('.', 1)[1].replace('.', '/')}" not in doc]
    assert not missing, f"docs/ARCHITECTURE.md does not name {missing}"


def test_architecture_doc_import_graph_is_current():
    """Each `module -> imports` line of docs/ARCHITECTURE.md's import graph equals the graph read from the code
    (scenes.* stands for every scene module)."""
    import re

    g = _graph()
    doc = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    block = doc[doc.index("## Import graph"):]
    stale = []
    for mod, edges in g.items():
        short = mod.replace("stzjax.", "", 1)
        m = re.search(r"^" + re.escape(short) + r"\s+-> (.*)$", block, re.M)
        if not m:
            continue
        got = sorted(e.replace("stzjax.", "", 1) for e in edges)
        if "scenes.*" in m.group(1):
            got = sorted({"scenes.*" if e.startswith("scenes.") and e != "scenes._style" else e for e in got})
        doc_edges = sorted(x.strip() for x in m.group(1).split(","))
        if doc_edges != got:
            stale.append(f"{short}: doc {doc_edges} != code {got}")
    assert not stale, stale


def _xdist_groups(decorators) -> set:
    """Group names of pytest.mark.xdist_group(...) among decorator or pytestmark expressions."""
    out = set()
    for node in decorators:
        for call in ast.walk(node):
            if (isinstance(call, ast.Call) and isinstance(call.func, ast.Attribute) and call.func.attr == "xdist_group"
                    and call.args and isinstance(call.args[0], ast.Constant)):
                out.add(call.args[0].value)
    return out


def _shared_fixture_violations(source: str) -> list[str]:
    """Tests that use a module-scoped fixture of their file outside an xdist group shared with its other users:
    under `--dist loadgroup` they may land on another worker, which computes the fixture a second time."""
    tree = ast.parse(source)
    module_marks = [n.value for n in tree.body if isinstance(n, ast.Assign)
                    and any(isinstance(t, ast.Name) and t.id == "pytestmark" for t in n.targets)]
    file_groups = _xdist_groups(module_marks)
    fixtures = set()
    for fn in tree.body:
        if isinstance(fn, ast.FunctionDef):
            for dec in fn.decorator_list:
                if isinstance(dec, ast.Call) and any(isinstance(k.value, ast.Constant) and k.arg == "scope"
                                                     and k.value.value in ("module", "session") for k in dec.keywords):
                    fixtures.add(fn.name)
    users = {f: [] for f in fixtures}
    for fn in tree.body:
        if isinstance(fn, ast.FunctionDef) and fn.name.startswith("test"):
            groups = file_groups or _xdist_groups(fn.decorator_list)
            for a in fn.args.args:
                if a.arg in users:
                    users[a.arg].append((fn.name, frozenset(groups)))
    bad = []
    for fixture, tests in users.items():
        if len(tests) > 1 and (any(not g for _, g in tests) or len({g for _, g in tests}) > 1):
            bad.append(f"{fixture}: used by {[t for t, _ in tests]} without one shared xdist_group")
    return bad


def test_shared_module_fixtures_carry_their_xdist_group():
    """A module-scoped fixture used by several tests is computed once only if those tests run on one worker: the
    file's pytestmark, or every user's decorator, names one xdist_group (the check itself is checked on two
    snippets)."""
    grouped = ("import pytest\npytestmark = pytest.mark.xdist_group('g')\n@pytest.fixture(scope='module')\n"
               "def data(): pass\ndef test_a(data): pass\ndef test_b(data): pass\n")
    loose = grouped.replace("pytestmark = pytest.mark.xdist_group('g')\n", "")
    assert _shared_fixture_violations(grouped) == [] and len(_shared_fixture_violations(loose)) == 1
    bad = {p.name: v for p in sorted((ROOT / "tests").glob("test_*.py"))
           if (v := _shared_fixture_violations(p.read_text()))}
    assert not bad, bad


def _jit_strategy_violations(source: str) -> list[str]:
    """Compilation done another way than stzjax.jit's: eqx.filter_jit, jax.jit's static_argnames, or a memoised
    function that builds a jax.jit (functools.cache / lru_cache around it)."""
    tree = ast.parse(source)
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr == "filter_jit":
            bad.append(f"line {node.lineno}: filter_jit")
        if isinstance(node, ast.keyword) and node.arg in ("static_argnames", "static_argnums"):
            bad.append(f"line {node.lineno}: {node.arg}")
        if isinstance(node, ast.FunctionDef):
            memo = any("cache" in ast.unparse(d) for d in node.decorator_list)
            jits = any(isinstance(c, ast.Attribute) and c.attr == "jit" for c in ast.walk(node))
            if memo and jits:
                bad.append(f"line {node.lineno}: memoised jit builder {node.name}")
    return bad


def test_one_jit_strategy():
    """Every compiled entry point with static values goes through stzjax.jit.compiled (docs/ARCHITECTURE.md,
    "Compile once, one way"); the check is checked on three snippets. calibration.spec's bounded per-spec memo of
    its packing weights is the one named exception (a spec is data, and a process may build hundreds)."""
    snippets = ["import equinox as eqx\n@eqx.filter_jit\ndef f(x): return x\n",
                "import functools, jax\n@functools.partial(jax.jit, static_argnames='k')\ndef f(x, k): return x\n",
                "import functools, jax\n@functools.cache\ndef f(k):\n    return jax.jit(lambda x: x)\n"]
    assert all(len(_jit_strategy_violations(s)) == 1 for s in snippets)
    assert _jit_strategy_violations("import jax\n@jax.jit\ndef f(x): return x\n") == []
    allowed = {("stzjax.jit", "filter_jit"), ("stzjax.calibration.spec", "_packing_weights_fn")}
    bad = {mod: v for mod, path in MODULES.items()
           if (v := [x for x in _jit_strategy_violations(path.read_text())
                     if not any(mod == m and x.endswith(name) for m, name in allowed)])}
    assert not bad, bad


@pytest.mark.parametrize("mod", sorted(m for m in MODULES if m not in ("stzjax.cli",)))
def test_public_names_exist(mod):
    """Every name a module's __all__ lists is defined there (a cut or a rename leaves no stale entry). __all__ lists
    what a user calls; names the modules beside it import, and nobody else, are left out of it."""
    import importlib

    module = importlib.import_module(mod)
    missing = [n for n in getattr(module, "__all__", []) if not hasattr(module, n) and f"{mod}.{n}" not in MODULES]
    assert not missing, f"{mod}.__all__ names {missing}, which it does not define"


def test_dataset_modules_import_no_physics():
    """docs/ARCHITECTURE.md: the dataset I/O (stzjax.data.*) imports nothing of the physics or the solvers, directly
    or through another module, its package's __init__ included (Python runs it first); the calibration's dataset as
    arrays (calibration.points) neither, through the modules it imports (the calibration package's __init__ gathers
    the whole calibration)."""
    physics = ("stzjax.closed_form", "stzjax.element", "stzjax.harmonics", "stzjax.orbit", "stzjax.solve",
               "stzjax.element_table", "stzjax.resonator", "stzjax.evaluators", "stzjax.fidelity", "stzjax.forward",
               "stzjax.chi_dynamics", "stzjax.synthetic")
    g = _graph()

    def closure(mod, parents=True):
        seen, todo = set(), [mod]
        while todo:
            m = todo.pop()
            parts = m.split(".")
            for parent in (".".join(parts[:i]) for i in range(2, len(parts)) if parents):
                if parent in MODULES and parent not in seen:
                    seen.add(parent)
                    todo.append(parent)
            for n in g.get(m, ()):
                if n not in seen:
                    seen.add(n)
                    todo.append(n)
        return seen

    bad = {m: sorted(x for x in closure(m, parents=m != "stzjax.calibration.points") if x.startswith(physics))
           for m in MODULES if m.startswith("stzjax.data") or m == "stzjax.calibration.points"}
    assert not {m: v for m, v in bad.items() if v}, bad
