"""The README's set-up commands are the ones CI runs."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _bash_blocks(text: str) -> list[str]:
    return [b.strip() for b in re.findall(r"```bash\n(.*?)```", text, flags=re.S)]


def test_ci_runs_the_readme_test_command():
    blocks = _bash_blocks((ROOT / "README.md").read_text())
    assert len(blocks) >= 2
    test_command = blocks[1]
    ci = (ROOT / ".ci" / "run").read_text()
    assert ci.rstrip().splitlines()[-1].strip() == test_command
    assert "JAXVVO_FEEDERS=../shared/feeders" in ci


def test_readme_main_command_installs_and_runs_jaxvvo():
    main = _bash_blocks((ROOT / "README.md").read_text())[0]
    assert "pip install -e '.[dev]'" in main and "jaxvvo " in main


def _python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_python_examples_run(feeders):
    """Every Python example in the README runs as written and gives a converged solve."""
    blocks = _python_blocks((ROOT / "README.md").read_text())
    assert len(blocks) >= 2
    for i, code in enumerate(blocks):
        scope: dict = {}
        exec(compile(code, f"README.md python block {i}", "exec"), scope)
        result = scope.get("r") or scope.get("info")
        converged = result.converged if hasattr(result, "converged") else result["converged"]
        assert bool(converged), f"README python block {i}: the power flow did not converge"
