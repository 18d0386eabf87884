"""The layout's rules, read off the source: layers import downwards only, no import cycles, no
imports of project modules hidden inside functions, and files and functions of readable size.

Layers, lowest first: envs (simulation) <- arvla_jax (the learning library) <-
arvla_jax.experiments (drivers) <- arvla_jax.cli (commands). robots/ holds data only.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("envs", "arvla_jax", "robots")
MAX_FILE_LINES = 500
MAX_FUNCTION_LINES = 80
# The object catalogue: one builder per LIBERO object, data more than logic.
LONG_FILES_ALLOWED = {"envs/libero/objects.py"}


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _project_files() -> dict[str, pathlib.Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


MODULES = _project_files()


def _imports(path: pathlib.Path) -> list[tuple[str, bool, int]]:
    """(imported project module, inside a function?, line) for every import in the file."""
    tree = ast.parse(path.read_text())
    package = _module_name(path) if path.name == "__init__.py" else _module_name(path).rpartition(".")[0]
    found = []

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            nested = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                found.extend((alias.name, in_function, child.lineno) for alias in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    base = ".".join(package.split(".")[: len(package.split(".")) - child.level + 1] + [base]).strip(".")
                for alias in child.names:
                    sub = f"{base}.{alias.name}"
                    found.append((sub if sub in MODULES else base, in_function, child.lineno))
            visit(child, nested)

    visit(tree, False)
    return [(name, inside, line) for name, inside, line in found if name.split(".")[0] in PACKAGES]


GRAPH = {name: _imports(path) for name, path in MODULES.items()}


def test_envs_never_import_the_learning_library():
    bad = [f"{MODULES[m].relative_to(ROOT)}:{line} imports {dep}"
           for m, deps in GRAPH.items() if m.split(".")[0] == "envs"
           for dep, _, line in deps if dep.split(".")[0] == "arvla_jax"]
    assert not bad, "envs/ must not import arvla_jax:\n" + "\n".join(bad)


def _layer(module: str) -> int:
    if module.startswith("arvla_jax.cli"):
        return 3
    if module.startswith("arvla_jax.experiments"):
        return 2
    return {"robots": 0, "envs": 0, "arvla_jax": 1}[module.split(".")[0]]


def test_layers_import_downwards_only():
    bad = [f"{MODULES[m].relative_to(ROOT)}:{line} ({_layer(m)}) imports {dep} ({_layer(dep)})"
           for m, deps in GRAPH.items() for dep, _, line in deps
           if dep != "arvla_jax" and _layer(dep) > _layer(m)]
    assert not bad, "an import points up a layer:\n" + "\n".join(bad)


def test_no_import_cycles():
    edges = {m: sorted({d for d, _, _ in deps if d in MODULES and d != m}) for m, deps in GRAPH.items()}
    state: dict[str, int] = {}  # 1: on the current path, 2: finished
    cycles = []

    def walk(node, path):
        state[node] = 1
        for nxt in edges[node]:
            if state.get(nxt) == 1:
                cycles.append(path[path.index(nxt):] + [nxt])
            elif nxt not in state:
                walk(nxt, path + [nxt])
        state[node] = 2

    for module in sorted(edges):
        if module not in state:
            walk(module, [module])
    # A package's __init__ importing its own submodules (a facade) is not a cycle of meaning, but
    # a submodule importing its package back while the package imports it is: both are reported.
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_project_imports_sit_at_the_top_of_modules():
    bad = [f"{MODULES[m].relative_to(ROOT)}:{line} imports {dep} inside a function"
           for m, deps in GRAPH.items() for dep, inside, line in deps if inside]
    assert not bad, "\n".join(bad)


def _source_files():
    for folder in (*PACKAGES, "benchmarks", "tests"):
        yield from sorted((ROOT / folder).rglob("*.py"))
    yield ROOT / "dev.py"


@pytest.mark.parametrize("path", list(_source_files()), ids=lambda p: str(p.relative_to(ROOT)))
def test_files_and_functions_are_of_readable_size(path):
    rel = str(path.relative_to(ROOT))
    source = path.read_text()
    n_lines = source.count("\n")
    assert rel in LONG_FILES_ALLOWED or n_lines <= MAX_FILE_LINES, f"{rel} has {n_lines} lines"
    long = [f"{node.name} ({node.end_lineno - node.lineno + 1} lines, line {node.lineno})"
            for node in ast.walk(ast.parse(source)) if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES]
    assert not long, f"{rel}: " + ", ".join(long)
