"""The layout of ``semiquad_jax/design/``: its modules import one another only downward (no
circle, function-level imports included), and the whole package has no import circle, read from
the source with ``ast``."""

import ast
from pathlib import Path

import semiquad_jax

PACKAGE = Path(semiquad_jax.__file__).parent
DESIGN = PACKAGE / "design"


def _module(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set) -> set:
    """The modules of `modules` that the file at `path` imports, anywhere in it."""
    here = _module(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package
            for _ in range(node.level - 1):
                base = base.rpartition(".")[0]
            base = (f"{base}.{node.module}" if node.module else base) if node.level else node.module
            # `from PACKAGE import module` imports the module; `from MODULE import name`, the module.
            subs = [f"{base}.{a.name}" for a in node.names]
            names = [n for n in subs if n in modules] or [base]
        else:
            continue
        out |= {n for n in names if n in modules and n != here}
    return out


def _graph(root: Path = DESIGN) -> dict:
    """Module → the modules under `root` that it imports (function-level imports included)."""
    files = sorted(root.rglob("*.py"))
    modules = {_module(f) for f in files}
    return {_module(f): _imports(f, modules) for f in files}


def _circle(graph: dict) -> list | None:
    """One import circle of `graph` as a list of modules, or None."""
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == "open":
                return stack[stack.index(n) :] + [n]
            if n not in state and (found := visit(n)):
                return found
        state[m] = "done"
        stack.pop()
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


# The floors of design/, bottom first: a module imports only modules of its own floor or below.
_FLOORS = (
    ("space", "fast", "batch", "checkpoint", "parallel", "executor", "progress"),
    ("problem",),
    ("verify", "results"),
    ("penalty", "constrained"),
    ("runs",),
    ("cli", ""),
)


def _floor(module: str) -> int:
    top = module.removeprefix("semiquad_jax.design").removeprefix(".").partition(".")[0]
    return next(i for i, names in enumerate(_FLOORS) if top in names)


def test_the_circle_finder_finds_a_circle():
    assert _circle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _circle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_the_import_reader_sees_function_level_and_relative_imports():
    graph = _graph()
    # runs.py imports the searches inside its functions only.
    assert "semiquad_jax.design.constrained.search" in graph["semiquad_jax.design.runs"]
    assert "semiquad_jax.design.penalty.multistart" in graph["semiquad_jax.design.runs"]
    # `from .interior import …` two folders down, and `from ...problem.constraints import …`.
    assert (
        "semiquad_jax.design.constrained.solvers.interior"
        in graph["semiquad_jax.design.constrained.solvers.elastic"]
    )
    assert "semiquad_jax.design.problem.constraints" in graph["semiquad_jax.design.constrained.solvers.slsqp"]


def test_design_imports_only_downward():
    graph = _graph()
    assert "semiquad_jax.design.constrained.search" in graph and graph["semiquad_jax.design.verify"]
    assert _circle(graph) is None, " -> ".join(_circle(graph))
    # The two searches share the pieces below them and do not import each other.
    for a, b in (("constrained", "penalty"), ("penalty", "constrained")):
        for m, deps in graph.items():
            if m.startswith(f"semiquad_jax.design.{a}"):
                assert not any(d.startswith(f"semiquad_jax.design.{b}") for d in deps), (m, deps)


def test_design_floors_import_only_floors_below():
    graph = _graph()
    assert {_floor(m) for m in graph} == set(range(len(_FLOORS)))
    upward = [(m, d) for m, deps in graph.items() for d in deps if _floor(d) > _floor(m)]
    assert not upward, upward


def test_the_package_has_no_import_circle():
    graph = _graph(PACKAGE)
    assert "semiquad_jax.design.cli" in graph and "semiquad_jax.control.cli" in graph
    assert _circle(graph) is None, " -> ".join(_circle(graph))
