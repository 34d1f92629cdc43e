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
