"""The project's modules import each other without a cycle, and the host stays clear of the
co-design package and torch. Read from the source with `ast`: every import statement counts,
the ones inside functions (lazy imports) and under `TYPE_CHECKING` too. And `truss-host`
starts light."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("sim", "codesign", "export", "host", "bench")
Graph = dict[str, set[str]]


def project_modules() -> dict[str, Path]:
    """Dotted module name -> source file, for every module of the project's packages."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def imported_names(module: str, path: Path) -> set[str]:
    """Every dotted name an import statement of the file names: `import a.b` gives a.b,
    `from a.b import c` gives a.b and a.b.c (c may be a module or a name in a.b)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the package, one level up per extra dot
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names)
    return names


def dependencies(modules: dict[str, Path]) -> Graph:
    """Module -> the project modules it imports (a name resolves to the longest module
    prefix of it: `from sim.truss import Truss` is sim.truss)."""
    graph: Graph = {}
    for module, path in modules.items():
        deps = set()
        for name in imported_names(module, path):
            while name and name not in modules:
                name = name.rpartition(".")[0]
            if name and name != module:
                deps.add(name)
        graph[module] = deps
    return graph


def find_cycle(graph: Graph) -> list[str] | None:
    """A cycle as [a, b, ..., a] (each imports the next), or None."""
    state: dict[str, str] = {}  # "open" while on the path, "done" once fully explored
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = "open"
        path.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == "open":
                return [*path[path.index(d) :], d]
            if d not in state and (cycle := visit(d)):
                return cycle
        path.pop()
        state[m] = "done"
        return None

    for m in sorted(graph):
        if m not in state and (cycle := visit(m)):
            return cycle
    return None


def reachable(graph: Graph, start: str) -> dict[str, list[str]]:
    """Every module `start` imports directly or through others, with one import chain to it."""
    chains = {start: [start]}
    todo = [start]
    while todo:
        m = todo.pop()
        for d in sorted(graph[m]):
            if d not in chains:
                chains[d] = [*chains[m], d]
                todo.append(d)
    return chains


MODULES = project_modules()
GRAPH = dependencies(MODULES)


def test_the_graph_sees_imports_inside_functions() -> None:
    assert "sim.truss" in GRAPH["codesign.commands.check"]  # at the top of the module
    assert "codesign.checks" in GRAPH["codesign.commands.check"]  # inside the command
    assert "codesign.nsga2" in GRAPH["codesign.ga"]  # `from codesign import nsga2`


def test_find_cycle_names_the_cycle() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"x": {"y"}, "y": {"y"}}) == ["y", "y"]


def test_no_import_cycles() -> None:
    cycle = find_cycle(GRAPH)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_host_imports_neither_codesign_nor_torch() -> None:
    """Not directly, nor through the sim and export modules it imports (the host runs
    without the train extra)."""
    bad = []
    for module in sorted(m for m in MODULES if m == "host" or m.startswith("host.")):
        for dep, chain in reachable(GRAPH, module).items():
            if dep.split(".")[0] == "codesign":
                bad.append(" -> ".join(chain))
            torch = sorted(
                n for n in imported_names(dep, MODULES[dep]) if n.split(".")[0] == "torch"
            )
            if torch:
                bad.append(f"{' -> '.join(chain)} imports {', '.join(torch)}")
    assert not bad, "the host must import neither codesign nor torch:\n" + "\n".join(bad)


def test_truss_host_starts_without_numpy() -> None:
    """`truss-host` loads numpy (and with it the simulator and the emulator) only in the
    commands that need them: a command started right after another one must say HELLO within
    the device's deadman (500 ms), or it finds a latched deadman fault."""
    heavy = ("numpy", "rerun", "onnxruntime", "torch", "codesign")
    code = (
        "import sys, host.cli\n"
        f"print(sorted({{m.split('.')[0] for m in sys.modules}} & {set(heavy)!r}))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", f"importing host.cli loads {r.stdout.strip()}"
