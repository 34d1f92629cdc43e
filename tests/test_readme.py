"""The README's commands are the ones CI runs, its Python examples run, and the documentation's
examples and links hold.

Code blocks: ```` ```python ```` blocks run as written (README.md and docs/**/*.md);
```` ```python-noexec ```` blocks (examples that need data, a long run or the caller's variables)
must compile and name only project modules and attributes that exist.
"""

import ast
import importlib
import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").rglob("*.md"))
PAGES = [README, ROOT / "DESIGN.md", *DOCS]
PROJECT = ("powerflow", "conformal", "jaxvvo", "agents")

#: The two set-up commands, verbatim: the fresh-machine command and the test command.
MAIN_COMMAND = (
    "python3 -m venv .venv && . .venv/bin/activate && pip install -e '.[dev]' && "
    "jaxvvo train ieee13 --algo robust_ddpg --out runs/quick && jaxvvo evaluate runs/quick"
)
TEST_COMMAND = "pip install -q -e '.[dev]' && python -m pytest -q -m \"not slow\""


def _blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"```{re.escape(lang)}\n(.*?)```", text, flags=re.S)


def _name(path: Path) -> str:
    return str(path.relative_to(ROOT))


def test_ci_runs_the_readme_test_command():
    blocks = [b.strip() for b in _blocks(README.read_text(), "bash")]
    assert len(blocks) >= 2
    assert blocks[1] == TEST_COMMAND
    ci = (ROOT / ".ci" / "run").read_text()
    assert ci.rstrip().splitlines()[-1].strip() == TEST_COMMAND
    assert "JAXVVO_FEEDERS=../shared/feeders" in ci


def test_readme_main_command_is_the_fresh_machine_command():
    assert _blocks(README.read_text(), "bash")[0].strip() == MAIN_COMMAND


def _run_blocks(path: Path) -> None:
    for i, code in enumerate(_blocks(path.read_text(), "python")):
        where = f"{_name(path)} python block {i}"
        scope: dict = {}
        exec(compile(code, where, "exec"), scope)
        result = scope.get("r")
        if result is None:
            result = scope.get("info")
        if result is not None:
            converged = result.converged if hasattr(result, "converged") else result["converged"]
            assert bool(converged), f"{where}: the power flow did not converge"


def test_readme_python_examples_run():
    """Every Python example in the README runs as written (the power flows converge)."""
    assert len(_blocks(README.read_text(), "python")) >= 4
    _run_blocks(README)


def test_docs_python_examples_run():
    """The docs' ``python`` blocks run too (keep them quick; others are ``python-noexec``)."""
    for path in DOCS:
        _run_blocks(path)


def _project_names(tree: ast.AST):
    """``(module, attribute)`` pairs a block takes from the project's packages."""
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.split(".")[0] in PROJECT:
                for alias in node.names:
                    yield node.module, alias.name
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in PROJECT:
                    yield alias.name, None


@pytest.mark.parametrize("path", PAGES, ids=_name)
def test_unexecuted_examples_compile_and_name_what_exists(path):
    for i, code in enumerate(_blocks(path.read_text(), "python-noexec")):
        where = f"{_name(path)} python-noexec block {i}"
        tree = ast.parse(code, where)
        for module, attr in _project_names(tree):
            mod = importlib.import_module(module)
            if attr is not None:
                assert hasattr(mod, attr) or importlib.util.find_spec(f"{module}.{attr}"), (
                    f"{where}: {module} has no {attr}"
                )


@pytest.mark.parametrize("path", PAGES, ids=_name)
def test_relative_links_lead_to_files(path):
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", path.read_text()):
        if "://" in target:
            continue
        assert (path.parent / target).exists(), f"{_name(path)}: broken link {target}"
