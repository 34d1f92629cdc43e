"""The notebooks run: each is executed (nbclient) on the short configuration of its parameters."""

import json
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "notebooks" / "ieee13_robust_ddpg.ipynb"


def _with_parameters(nb, **values):
    """Replace the assignments of the cell tagged ``parameters`` (papermill's convention)."""
    cell = next(c for c in nb.cells if "parameters" in c.metadata.get("tags", []))
    lines = cell.source.splitlines()
    for name, value in values.items():
        hits = [i for i, line in enumerate(lines) if line.startswith(f"{name} =")]
        assert hits, f"{NOTEBOOK.name}: the parameter cell has no {name}"
        lines[hits[0]] = f"{name} = {value!r}"
    cell.source = "\n".join(lines)
    return nb


def test_ieee13_robust_ddpg_notebook_runs(tmp_path, monkeypatch):
    import nbclient
    import nbformat
    import pandas as pd

    # the built-in case: the notebook must not need the downloaded feeders
    monkeypatch.delenv("JAXVVO_FEEDERS", raising=False)
    monkeypatch.setenv(
        "PYTHONPATH", os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    )
    out = tmp_path / "run"
    nb = _with_parameters(
        nbformat.read(NOTEBOOK, as_version=4),
        SEEDS=2, STEPS=200, CHUNK=200, EVAL_STEPS=96, OUT=str(out),
    )  # fmt: skip
    client = nbclient.NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}
    )
    client.execute()
    for name in ("training.png", "voltages.png", "actions.png", "metrics_test.csv"):
        assert (out / name).stat().st_size > 0, name
    run = json.loads((out / "run.json").read_text())
    assert run["n_seeds"] == 2 and run["train_config"]["total_steps"] == 200
    # the metrics table the notebook shows: one row per seed and the pooled row, 96 steps each
    metrics = pd.read_csv(out / "metrics_test.csv")
    assert list(metrics["steps"]) == [96, 96, 192]
