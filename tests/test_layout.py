"""The package's import graph: no loop, no private name used across modules, and the layers the
README's layout lists (``report/`` draws what ``experiments/`` returned, and imports none of it).

Every import counts, function-local ones too (they are there only to defer a heavy import, not
to hide a dependency), and importing ``a.b.c`` counts as importing the packages ``a.b`` too.
Pure ``ast``: nothing is imported or compiled.
"""
import ast
import sys
from collections import defaultdict
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "bhr6p_jax"


def _modules() -> dict[str, Path]:
    out = {}
    for f in PACKAGE.rglob("*.py"):
        parts = list(f.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


MODULES = _modules()


def _imports():
    """(importer, imported module, line, imported name or None) for every import of the package."""
    for mod, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("bhr6p_jax"):
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    yield (mod, sub, node.lineno, None) if sub in MODULES else (mod, node.module, node.lineno, alias.name)
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.startswith("bhr6p_jax"):
                        yield mod, alias.name, node.lineno, None


IMPORTS = list(_imports())


def test_the_import_graph_has_no_loop():
    graph = defaultdict(set)
    for src, dst, _, _ in IMPORTS:
        parts = dst.split(".")
        for i in range(2, len(parts) + 1):  # a module and the packages above it
            target = ".".join(parts[:i])
            if target in MODULES and target != src and not src.startswith(target + "."):
                graph[src].add(target)
    # Tarjan's strongly connected components: a loop is a component of more than one module.
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10 * len(MODULES)))
    index, low, stack, on_stack, loops = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                loops.append(sorted(comp))

    for m in MODULES:
        if m not in index:
            visit(m)
    assert loops == []


def test_no_private_name_is_imported_across_modules():
    crossing = [f"{src}:{line} imports {name} from {dst}" for src, dst, line, name in IMPORTS
                if name is not None and name.startswith("_") and dst != src]
    assert crossing == []


# The README's layout, top to bottom: each entry may import only itself and those above it.
LAYERS = ("__init__", "errors", "_io", "stats", "progress", "plotting", "_cache", "runtime", "linalg", "robot",
          "terrain", "planning", "control", "metrics", "sim.randomize", "sim.sharding", "sim.engine", "config",
          "sim.runner", "sim.batch", "tune", "experiments", "report", "cli")


def _layer(module: str) -> int:
    parts = module.split(".")[1:]
    for key in (".".join(parts[:2]), parts[0] if parts else "__init__"):
        if key in LAYERS:
            return LAYERS.index(key)
    raise AssertionError(f"{module} is in no layer of the README's layout")


def test_each_layer_imports_only_those_above_it():
    upward = [f"{src}:{line} -> {dst}" for src, dst, line, _ in IMPORTS if _layer(dst) > _layer(src)]
    assert upward == []


def test_report_imports_no_experiment():
    upward = [f"{src}:{line} -> {dst}" for src, dst, line, _ in IMPORTS
              if src.startswith("bhr6p_jax.report") and dst.startswith("bhr6p_jax.experiments")]
    assert upward == []


def test_the_graph_check_sees_imports():
    """The walk finds the imports it judges, function-local ones included (a check that found
    none would pass anything)."""
    pairs = {(src, dst) for src, dst, _, _ in IMPORTS}
    assert ("bhr6p_jax.experiments.reproduce", "bhr6p_jax.stats") in pairs  # at the top
    assert ("bhr6p_jax.tune.table", "bhr6p_jax.sim.runner") in pairs  # inside a function
    assert ("bhr6p_jax.sim.runner", "bhr6p_jax.config") in pairs
