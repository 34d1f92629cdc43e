"""``jaxvvo train`` / ``evaluate`` run metadata: the load normalisation is stored in
``run.json`` and given back to the setup on evaluation (training itself is stubbed here; the
real training and evaluation path is tested in test_agents_vvo.py)."""

import json

import pytest
from train_stub import Stop, stub_training

import jaxvvo.cli.train as tc
from jaxvvo.cli import build_parser


@pytest.fixture
def stubbed(monkeypatch):
    """train_run with fit() reduced to its run.json bookkeeping (tests/train_stub.py)."""
    return stub_training(monkeypatch)


def _train(tmp_path, setup, **kw):
    kw = {"algo": "ddpg", "seeds": 2, "steps": 10, "out": tmp_path, "progress": False, **kw}
    return tc.train_run("ieee13", setup_fn=setup, **kw)


def test_peak_normalization_round_trips_through_run_json(stubbed, tmp_path):
    setup, calls = stubbed
    _train(tmp_path, setup, load_normalization="peak")
    assert calls == [{"load_normalization": "peak"}]
    assert json.loads((tmp_path / "run.json").read_text())["load_normalization"] == "peak"
    with pytest.raises(Stop):
        tc.evaluate_run(tmp_path, progress=False, setup_fn=setup)
    assert calls[1] == {"load_normalization": "peak"}
    # resuming with the other normalisation is refused, naming the field
    with pytest.raises(ValueError, match="load_normalization"):
        _train(tmp_path, lambda *a, **k: setup(*a, **k, stop=False))


def test_default_normalization_and_runs_from_before_the_option(stubbed, tmp_path):
    setup, calls = stubbed
    _train(tmp_path, setup)
    assert calls == [{}]  # setup functions without the option keep working
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["load_normalization"] == "mean"
    # a run.json written before the option resumes (as "mean") and evaluates as "mean"
    del run["load_normalization"]
    (tmp_path / "run.json").write_text(json.dumps(run))
    _train(tmp_path, lambda *a, **k: setup(*a, **k, stop=False))
    with pytest.raises(Stop):
        tc.evaluate_run(tmp_path, progress=False, setup_fn=setup)
    assert calls[-1] == {}
    with pytest.raises(ValueError, match=r"must be one of \['mean', 'peak'\], got 'max'"):
        _train(tmp_path, setup, load_normalization="max")


def test_cli_flag():
    parser = build_parser()
    args = parser.parse_args(["train", "ieee13", "--out", "x", "--load-normalization", "peak"])
    assert args.load_normalization == "peak"
    assert parser.parse_args(["train", "ieee13", "--out", "x"]).load_normalization == "mean"
    assert parser.parse_args(["dataset", "ieee13"]).load_normalization == "mean"
    with pytest.raises(SystemExit):
        parser.parse_args(["train", "ieee13", "--out", "x", "--load-normalization", "max"])
