"""``jaxvvo paper``: the summary's metrics against their closed forms and against the other
commands' own metrics, the report against the summary, resuming, and bad options.

The end-to-end run is small: the built-in 13-node case on 60 days of the user's own profiles
(``--profiles``, as tests/test_user_data.py writes them), the controllers, the MICP and one
learner for 100 samples, every job in this process (``--jobs 1``)."""

import json
import re

import numpy as np
import pandas as pd
import pytest
from tolerances import FLOAT32_STORED_PU, KW_ROUNDING, VVR_PCT_ATOL

from jaxvvo.cli import main
from jaxvvo.cli.paper_report import METRIC_KEYS, method_metrics

DAYS = 60


def _profiles(folder):
    t = pd.date_range("2021-03-01", periods=DAYS * 24, freq="h")
    h = t.hour.to_numpy()
    rng = np.random.default_rng(0)
    daily = 1.0 + 0.5 * np.sin(2 * np.pi * (h - 6) / 24)
    loads = pd.DataFrame({"timestamp": t.strftime("%Y-%m-%d %H:%M")})
    for i, kw in enumerate((2.0, 5.0, 11.0)):
        loads[f"cust{i}"] = kw * daily * (1 + 0.3 * rng.random(len(t)))
    pv = pd.DataFrame({"time": t.strftime("%Y-%m-%dT%H:%M")})
    pv["pv_a"] = 800 * np.clip(np.sin(np.pi * (h - 6) / 12), 0, None) * rng.uniform(0.4, 1, len(t))
    loads.to_csv(folder / "loads.csv", index=False)
    pv.to_csv(folder / "pv.csv", index=False)


def _argv(folder, out, *extra):
    return ["paper", "ieee13", "--out", str(out), "--profiles", str(folder / "loads.csv"),
            "--pv-profiles", str(folder / "pv.csv"), "--loads", "single-mean",
            "--methods", "controllers", "micp", "ddpg", "--seeds", "2", "--steps", "100",
            "--chunk", "50", "--micp-every", "8", "--attack-every", "16", "--attack-steps", "3",
            "--attack-restarts", "1", "--jobs", "1", "--quiet", "--json", *extra]  # fmt: skip


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    """One small ``jaxvvo paper`` run: ``(out, summary, printed)``."""
    folder = tmp_path_factory.mktemp("paper")
    _profiles(folder)
    out = folder / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("JAXVVO_FEEDERS", raising=False)  # the built-in case
        import io
        from contextlib import redirect_stdout

        buf = io.StringIO()
        with redirect_stdout(buf):
            code = main(_argv(folder, out))
    assert code == 0, buf.getvalue()
    summary = json.loads(buf.getvalue().strip().splitlines()[-1])
    return folder, out, summary


def test_method_metrics_closed_form():
    # two seeds, three half-hours, 4 monitored phases
    steps = pd.DataFrame({
        "seed": [0, 0, 0, 1, 1, 1], "row": [10, 11, 12, 10, 11, 12],
        "loss_kw": [10.0, 20.0, 30.0, 40.0, 50.0, 60.0], "n_violations": [0, 1, 2, 0, 0, 0],
        "v_min": [0.95, 0.94, 0.96, 0.97, 0.98, 0.99], "v_max": [1.0, 1.06, 1.01, 1.02, 1.0, 1.0],
        "v_mean": [1.0, 1.0, 1.0, 1.0, 1.0, 1.03],
    })  # fmt: skip
    worst = pd.DataFrame({"seed": [0, 1], "row": [10, 10], "n_worst": [4, 2], "failed": [0, 0]})
    m = method_metrics(steps, worst, 4, ms_per_decision=1.5)
    assert set(METRIC_KEYS) <= set(m)
    assert m["vvr_pct"] == pytest.approx(100 * 3 / 24, abs=VVR_PCT_ATOL)
    # the seeds' VVRs are 25 % and 0 %: population std 12.5
    assert m["vvr_pct_seed_std"] == pytest.approx(12.5, abs=VVR_PCT_ATOL)
    assert m["vvr_pct_seed_range"] == [25.0, 0.0][::-1]
    loss = np.array([10.0, 20, 30, 40, 50, 60]) / 1000
    assert m["loss_mean_mw"] == pytest.approx(loss.mean(), abs=KW_ROUNDING)
    assert m["loss_std_mw"] == pytest.approx(loss.std(), abs=KW_ROUNDING)
    assert (m["v_min_pu"], m["v_max_pu"]) == (0.94, 1.06)
    assert m["v_mean_pu"] == pytest.approx(1.005, abs=KW_ROUNDING)
    assert m["vvr_worst_pct"] == pytest.approx(100 * 6 / 8, abs=VVR_PCT_ATOL)
    assert m["seeds"] == 2 and m["steps"] == 3 and m["ms_per_decision"] == 1.5
    # a subset, with its interval: row 10 alone has no violation, so the interval is [0, 0]
    sub = method_metrics(steps, worst, 4, rows=[10], ci=True)
    assert sub["vvr_pct"] == 0.0 and sub["vvr_ci95_pct"] == [0.0, 0.0]
    full = method_metrics(steps, None, 4, ci=True)
    lo, hi = full["vvr_ci95_pct"]
    assert lo <= full["vvr_pct"] <= hi and full["vvr_worst_pct"] is None
    with pytest.raises(ValueError, match="no steps"):
        method_metrics(steps, None, 4, rows=[99])


def test_summary_agrees_with_the_methods_own_metrics(paper_run):
    _, out, summary = paper_run
    methods = summary["methods"]
    assert list(methods) == ["controllers", "micp", "ddpg"] and summary["failed"] == {}
    for m in methods.values():
        assert set(METRIC_KEYS) <= set(m) and set(METRIC_KEYS) <= set(m["subset"])
    # the learner: evaluate's own metrics table (jaxvvo.metrics.summarize from every node
    # voltage), pooled over the seeds
    pooled = pd.read_csv(out / "ddpg" / "metrics_test.csv").iloc[-1]
    d = methods["ddpg"]
    assert d["seeds"] == 2 and d["steps"] == int(pooled["steps"]) // 2
    assert d["vvr_pct"] == pytest.approx(pooled["vvr_pct"], abs=VVR_PCT_ATOL)
    assert d["loss_mean_mw"] == pytest.approx(pooled["loss_mean_mw"], abs=KW_ROUNDING)
    assert d["v_min_pu"] == pytest.approx(pooled["v_min_pu"], abs=FLOAT32_STORED_PU)
    assert d["v_max_pu"] == pytest.approx(pooled["v_max_pu"], abs=FLOAT32_STORED_PU)
    # the controllers: `jaxvvo dataset`'s own metrics (baseline_metrics) of the same half-hours
    from jaxvvo.cli.paper_methods import PaperPlan, case_series
    from jaxvvo.env import split_rows
    from jaxvvo.env.history import baseline_metrics, historical_dataset

    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("JAXVVO_FEEDERS", raising=False)
        engine, data, sweep = case_series(PaperPlan(**json.loads((out / "plan.json").read_text())))
    frame = historical_dataset(engine, data, rows=split_rows(data, "test"), progress=False)
    ref = baseline_metrics(frame[frame["row"].isin(sweep)])
    c = methods["controllers"]
    assert c["steps"] == len(sweep) == d["steps"]
    assert c["vvr_pct"] == pytest.approx(ref["vvr"], abs=VVR_PCT_ATOL)
    assert c["loss_mean_mw"] == pytest.approx(ref["loss_mw_mean"], abs=KW_ROUNDING)
    assert (c["v_min_pu"], c["v_max_pu"]) == pytest.approx((ref["v_min"], ref["v_max"]))
    # the MICP: every 8th half-hour of the sweep, and the subset is its half-hours
    micp = pd.read_csv(out / "micp" / "steps.csv")
    assert micp["row"].tolist() == sweep.tolist()[::8]
    assert summary["subset_steps"] == len(micp) == methods["micp"]["steps"]
    # the attack counts the actual injections too: never below the step's own count
    for name in methods:
        worst = pd.read_csv(out / name / "worst.csv")
        own = pd.read_csv(out / name / "steps.csv").merge(worst, on=["seed", "row"])
        assert len(own) == len(worst) > 0
        assert (own["n_worst"] >= own["n_violations"]).all()


def test_report_tables_are_the_summary(paper_run):
    _, out, summary = paper_run
    report = (out / "report.md").read_text()
    assert summary == {k: v for k, v in json.loads((out / "summary.json").read_text()).items()
                       if k in summary}  # fmt: skip
    for name, label in (("controllers", "controllers (OpenDSS)"), ("micp", "MICP (forecasts)"),
                        ("ddpg", "ddpg")):  # fmt: skip
        m = summary["methods"][name]
        table3 = re.search(rf"^\| {re.escape(label)} \| (\d+) \| ([\d.]+) \| ([\d.]+) \| "
                           r"([\d.]+) \|", report, re.M)  # fmt: skip
        assert table3, (name, report)
        assert int(table3[1]) == m["steps"]
        assert [float(x) for x in table3.groups()[1:]] == [
            round(m[k], 4) for k in ("v_min_pu", "v_max_pu", "v_mean_pu")
        ]
        row = next(line for line in report.splitlines()
                   if line.startswith(f"| {label} | ") and "e-0" in line)  # fmt: skip
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert float(cells[2]) == pytest.approx(m["loss_mean_mw"], rel=1e-3)
        assert float(cells[5].split()[0]) == pytest.approx(m["vvr_pct"], abs=5e-4)
        assert float(cells[6]) == pytest.approx(m["vvr_worst_pct"], abs=5e-4)
    for f in ("fig7_pv_interval", "fig8_total_load_interval", "fig9_training", "fig10_voltages"):
        assert f"figures/{f}.png" in report and (out / "figures" / f"{f}.png").stat().st_size


def test_rerun_resumes_and_other_options_are_refused(paper_run, capsys):
    folder, out, summary = paper_run
    ckpt = (out / "ddpg" / "checkpoint.npz").stat().st_mtime_ns
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("JAXVVO_FEEDERS", raising=False)
        assert main(_argv(folder, out)) == 0
        again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert again["methods"] == summary["methods"]
        assert (out / "ddpg" / "checkpoint.npz").stat().st_mtime_ns == ckpt
        assert len(json.loads((out / "invocations.json").read_text())) == 2
        assert main(_argv(folder, out, "--attack-shrink", "0.5")) == 2
        assert "attack_shrink" in capsys.readouterr().err
        assert main(["paper", "ieee13", "--out", str(out / "x"), "--methods", "nope"]) == 2
        assert "unknown method" in capsys.readouterr().err


def test_results_notebook_shows_the_summary(paper_run, monkeypatch):
    import os
    from pathlib import Path

    import nbclient
    import nbformat

    _, out, summary = paper_run
    root = Path(__file__).resolve().parents[1]
    monkeypatch.setenv(
        "PYTHONPATH", os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")]))
    )
    nb = nbformat.read(root / "notebooks" / "paper_results.ipynb", as_version=4)
    cell = next(c for c in nb.cells if "parameters" in c.source)
    cell.source = f"RESULTS = {str(out)!r}"
    nbclient.NotebookClient(
        nb, timeout=120, kernel_name="python3", resources={"metadata": {"path": str(root)}}
    ).execute()
    shown = "\n".join(
        o.get("data", {}).get("text/plain", "") for c in nb.cells for o in c.get("outputs", [])
    )
    # the loss and VVR table: every method, its VVR as the summary has it
    for name, m in summary["methods"].items():
        assert name in shown
        assert f"{m['vvr_pct']:.6f}"[:6] in shown
    assert sum(o.get("output_type") == "display_data" and "image/png" in o.get("data", {})
               for c in nb.cells for o in c.get("outputs", [])) >= 4  # fmt: skip


def test_findings_name_the_methods_the_numbers_pick():
    from jaxvvo.cli.paper_report import findings

    def entry(vvr, worst, loss, steps=100):
        return {"vvr_pct": vvr, "vvr_worst_pct": worst, "loss_mean_mw": loss, "steps": steps,
                "vvr_pct_seed_range": [vvr, vvr]}  # fmt: skip

    methods = {
        "micp": entry(0.5, 3.0, 0.030, steps=10),  # its subset only
        "micp_oracle": entry(0.0, 2.0, 0.029, steps=10),
        "sac": entry(0.0, 1.0, 0.035),
        "robust_ddpg": entry(0.2, 0.5, 0.036),
        "controllers": entry(5.0, 9.0, 0.034),
    }
    lines = findings(methods)
    assert lines[0] == "Safest online: sac (VVR 0.0000 %)."
    assert lines[1] == "Safest under the attack: robust_ddpg (worst-case VVR 0.5000 %)."
    assert lines[2].startswith("Least loss: controllers (0.034 MW")
    assert lines[3] == "VVR 0 on every half-hour and seed: sac (0.035 MW)."
    assert "robust DDPG" in lines[-1] and "0.2000 %" in lines[-1]
    assert not any("perfect foresight" in x for x in lines)  # the oracle covers 10 steps only


def test_plan_check_reads_older_plans_with_todays_defaults(tmp_path):
    from dataclasses import replace

    from jaxvvo.cli.paper import check_plan
    from jaxvvo.cli.paper_methods import PaperPlan

    plan = PaperPlan(case="ieee13", out=str(tmp_path), seeds=2, steps=10, seed=0, chunk=5,
                     loads={}, train_forecasts="rolling", data=None, micp_every=1,
                     micp_time_limit=1.0, attack_every=4, attack_steps=1, attack_restarts=1,
                     attack_shrink=1.0)  # fmt: skip
    older = {k: v for k, v in plan.as_dict().items() if k != "micp_corrections"}
    (tmp_path / "plan.json").write_text(json.dumps(older))
    check_plan(tmp_path, plan)  # the field it lacks had today's default
    with pytest.raises(ValueError, match=r"micp_corrections: 1 there, 0 now"):
        check_plan(tmp_path, replace(plan, micp_corrections=0))
