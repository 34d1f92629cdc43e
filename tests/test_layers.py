"""The packages are layers: each module imports only its own layer and the layers below it.

Read from the source with ``ast`` (imports inside functions count too), so a cycle cannot hide
behind a function-level import. The order, bottom to top:

    powerflow, conformal            leaf libraries (know no jaxvvo name)
    jaxvvo.grid                     feeders, cases, OpenDSS, the surrogate's adapters
    jaxvvo.metrics                  the paper's metrics (numbers in, numbers out)
    jaxvvo.data                     profiles, forecasts, EnbPI intervals
    jaxvvo.env                      the environment, its OpenDSS twin, the historical dataset
    jaxvvo.micp                     the MICP baseline
    agents                          the learners
    jaxvvo.cli, benchmarks          the programs
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("powerflow", "conformal", "jaxvvo", "agents", "benchmarks")

#: What each layer may import (besides third-party packages).
_GRID = {"powerflow", "jaxvvo.grid"}
_DATA = _GRID | {"conformal", "jaxvvo.metrics", "jaxvvo.data"}
_ENV = _DATA | {"jaxvvo.env"}
_MICP = _ENV | {"jaxvvo.micp"}
_AGENTS = _ENV | {"agents"}
_ALL = _MICP | _AGENTS | {"jaxvvo", "jaxvvo.cli", "benchmarks"}
ALLOWED: dict[str, set[str]] = {
    "powerflow": {"powerflow"},
    "conformal": {"conformal"},
    "jaxvvo.grid": _GRID,
    "jaxvvo.metrics": {"jaxvvo.metrics"},
    "jaxvvo.data": _DATA,
    "jaxvvo.env": _ENV,
    "jaxvvo.micp": _MICP,
    "agents": _AGENTS,
    "jaxvvo.cli": _ALL,
    "benchmarks": _ALL,
    "jaxvvo": {"jaxvvo.grid"},  # the package's own __init__
}

#: Project imports inside functions, each with the reason it cannot be at the top.
FUNCTION_LEVEL = {
    ("jaxvvo.grid.cases", "jaxvvo.grid.opendss"): (
        "OpenDSS compiles only a feeder that is not a paper case; `import jaxvvo` stays light, "
        "and opendss imports cases"
    ),
    ("jaxvvo.grid.cases", "jaxvvo.grid.feeders"): "as above, the generic case's feeder",
    ("jaxvvo.grid.feeders", "jaxvvo.grid.ieee13"): (
        "the built-in table is generated only when no feeder folder is found"
    ),
}


def _group(module: str) -> str | None:
    best = None
    for name in ALLOWED:
        if (module == name or module.startswith(name + ".")) and (
            best is None or len(name) > len(best)
        ):
            best = name
    return best


def _modules():
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            yield ".".join(parts), path


def _imports(module: str, path: Path):
    """``(imported module, line, inside a function)`` of every project import of a file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            inside = in_function or isinstance(
                child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)
            )
            if isinstance(child, ast.Import):
                for alias in child.names:
                    yield alias.name, child.lineno, in_function
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")
                    base = base[: len(base) - child.level + 1]
                    target = ".".join([*base, child.module] if child.module else base)
                else:
                    target = child.module or ""
                yield target, child.lineno, in_function
            yield from visit(child, inside)

    for target, line, inside in visit(tree, False):
        if target.split(".")[0] in PACKAGES:
            yield target, line, inside


MODULES = list(_modules())


def test_every_module_belongs_to_a_layer():
    assert MODULES
    orphans = [m for m, _ in MODULES if _group(m) is None]
    assert not orphans, f"modules outside every layer: {orphans}"


@pytest.mark.parametrize("module,path", MODULES, ids=[m for m, _ in MODULES])
def test_imports_follow_the_layers(module, path):
    allowed = ALLOWED[_group(module)]
    bad = [
        f"{path.relative_to(ROOT)}:{line} imports {target}"
        for target, line, _ in _imports(module, path)
        if _group(target) not in allowed
    ]
    assert not bad, "a lower layer imports a higher one:\n" + "\n".join(bad)


def test_function_level_imports_have_a_reason():
    found = set()
    unexplained = []
    for module, path in MODULES:
        group = _group(module)
        if group in ("jaxvvo.cli", "benchmarks"):
            continue  # programs: their imports are theirs to order (benchmarks pin XLA first)
        for target, line, inside in _imports(module, path):
            if not inside:
                continue
            key = (module, target)
            found.add(key)
            if key not in FUNCTION_LEVEL:
                unexplained.append(f"{path.relative_to(ROOT)}:{line} imports {target}")
    assert not unexplained, "function-level project imports without a reason:\n" + "\n".join(
        unexplained
    )
    stale = set(FUNCTION_LEVEL) - found
    assert not stale, f"FUNCTION_LEVEL lists imports that are gone: {sorted(stale)}"


def test_the_checker_sees_a_violation(tmp_path):
    # the same reading on a made-up module: a leaf library importing the environment
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from jaxvvo.env import make_env\n")
    found = list(_imports("powerflow.bad", bad))
    assert found == [("jaxvvo.env", 2, True)]
    assert _group("jaxvvo.env") not in ALLOWED["powerflow"]
