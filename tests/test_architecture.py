"""The import graph: layers import only downwards, no module circle, methods behind the API.

Every ``import`` of the package (module level and inside functions alike) is read from the source
with ``ast``; a module's layer is the first entry of LAYERS its dotted name falls under.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Low to high. A module may import modules of its own layer or of lower ones only.
LAYERS = (
    ("base", ("bopdist_eval._version", "bopdist_eval.io", "bopdist_eval.arrays")),
    ("geometry", ("bopdist_eval.geometry",)),
    ("data", ("bopdist_eval.data",)),
    ("api", ("bopdist_eval.api",)),
    ("metrics", ("bopdist_eval.metrics",)),
    ("render", ("bopdist_eval.render",)),
    ("gt", ("bopdist_eval.gt",)),
    ("synth", ("bopdist_eval.synth",)),
    ("distrib", ("bopdist_eval.distrib",)),
    ("methods", ("methods",)),
    ("evaluate", ("bopdist_eval.evaluate",)),
    ("report", ("bopdist_eval.report",)),
    ("cli", ("bopdist_eval.cli",)),
    ("top", ("bopdist_eval",)),
)
#: Peers: layers of the same rank that must not import each other.
PEERS = {"synth": "distrib", "distrib": "synth"}
RANK = {"base": 0, "geometry": 1, "data": 2, "api": 3, "metrics": 4, "render": 5, "gt": 6, "synth": 7,
        "distrib": 7, "methods": 8, "evaluate": 9, "report": 10, "cli": 11, "top": 12}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer(module: str) -> str:
    for name, prefixes in LAYERS:
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return name
    raise AssertionError(f"{module}: in no layer of tests/test_architecture.py LAYERS")


def package_modules() -> dict[str, Path]:
    files = [*(ROOT / "bopdist_eval").rglob("*.py"), *(ROOT / "methods").rglob("*.py")]
    return {module_name(path): path for path in files}


def imports(path: Path, module: str, modules) -> list[tuple[str, int]]:
    """(imported module, line) of every import of the package's own modules in one file."""
    found = []
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    tree = ast.parse(path.read_text(), str(path))
    typing_only = set()  # ``if TYPE_CHECKING:`` blocks: annotations, never run
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            typing_only |= {id(child) for statement in node.body for child in ast.walk(statement)}
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolved against the importing package
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            # ``from package import module`` imports that module (the package's __init__ runs for any
            # submodule import, so it counts only when a name of the __init__ itself is imported).
            for alias in node.names:
                submodule = f"{target}.{alias.name}"
                found.append((submodule if submodule in modules else target, node.lineno))
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module":
            if node.args and isinstance(node.args[0], ast.Constant):
                found.append((str(node.args[0].value), node.lineno))
            else:
                found.append(("<dynamic import_module>", node.lineno))
    return [(name, line) for name, line in found if name.split(".")[0] in ("bopdist_eval", "methods")
            or name == "<dynamic import_module>"]


@pytest.fixture(scope="module")
def graph() -> dict[str, list[tuple[str, int]]]:
    modules = package_modules()
    edges = {}
    for module, path in modules.items():
        edges[module] = [(target, line) for target, line in imports(path, module, modules)
                         if target == "<dynamic import_module>" or target in modules]
    return edges


def test_every_module_has_a_layer(graph):
    for module in graph:
        layer(module)


def test_imports_go_down_only(graph):
    wrong = []
    for module, targets in graph.items():
        here = layer(module)
        for target, line in targets:
            if target == "<dynamic import_module>":
                if here == "top":  # the package top's lazy names: the highest layer may import anything
                    continue
                wrong.append(f"{module}:{line}: import_module of a computed name (use the API's registry)")
                continue
            there = layer(target)
            if RANK[there] > RANK[here] or PEERS.get(here) == there:
                wrong.append(f"{module}:{line} ({here}) imports {target} ({there})")
    assert not wrong, "\n".join(wrong)


def test_methods_use_the_api_and_lower_layers_only(graph):
    for module, targets in graph.items():
        if layer(module) == "methods":
            assert not [t for t, _ in targets if t != "<dynamic import_module>" and layer(t) in ("evaluate", "report", "cli", "top")], module


def test_no_import_circle(graph):
    # Module-level circles (``a`` imports ``b`` imports ``a``), lazy imports included.
    # A package imports its own submodules through its __init__ (re-exports): those edges are not a
    # circle of the design, so the edges from a package to its children are left out.
    def children_edge(module: str, target: str) -> bool:
        return target.startswith(module + ".")

    edges = {m: sorted({t for t, _ in ts if t in graph and t != m and not children_edge(m, t)})
             for m, ts in graph.items()}
    state: dict[str, int] = {}
    stack: list[str] = []
    circles = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for target in edges[node]:
            if state.get(target) == 1:
                circles.append(" -> ".join(stack[stack.index(target):] + [target]))
            elif target not in state:
                visit(target)
        stack.pop()
        state[node] = 2

    for node in sorted(edges):
        if node not in state:
            visit(node)
    assert not circles, "\n".join(circles)


def test_the_api_is_cheap_to_import():
    probe = ("import sys, bopdist_eval.api; "
             "print(sorted(m for m in ('pandas', 'torch', 'bopdist_eval.data.datasets', 'bopdist_eval.evaluate', "
             "'methods') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.split() == ["[]"]
