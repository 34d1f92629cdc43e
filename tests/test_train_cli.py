"""``jaxvvo train`` / ``evaluate`` run metadata: the load construction is stored in
``run.json`` and given back to the setup on evaluation (training itself is stubbed here; the
real training and evaluation path is tested in test_agents_vvo.py)."""

import json

import numpy as np
import pytest
from train_stub import Stop, stub_training

import jaxvvo.cli.train as tc
from agents.config import parse_overrides
from jaxvvo.cli import build_parser
from jaxvvo.cli.data_options import load_options
from jaxvvo.data import DEFAULT_LOADS, load_construction


@pytest.fixture
def stubbed(monkeypatch):
    """train_run with fit() reduced to its run.json bookkeeping (tests/train_stub.py)."""
    return stub_training(monkeypatch)


def _train(tmp_path, setup, **kw):
    kw = {"algo": "ddpg", "seeds": 2, "steps": 10, "out": tmp_path, "progress": False, **kw}
    return tc.train_run("ieee13", setup_fn=setup, **kw)


def test_load_construction_round_trips_through_run_json(stubbed, tmp_path):
    setup, calls = stubbed
    _train(tmp_path, setup, loads="single-peak")
    peak = load_construction("single-peak")
    assert calls == [{"loads": peak}]
    assert json.loads((tmp_path / "run.json").read_text())["loads"] == peak.as_dict()
    with pytest.raises(Stop):
        tc.evaluate_run(tmp_path, progress=False, setup_fn=setup)
    assert calls[1] == {"loads": peak}
    # resuming with another construction is refused, naming the field
    with pytest.raises(ValueError, match="loads"):
        _train(tmp_path, lambda *a, **k: setup(*a, **k, stop=False))


def test_default_construction_and_runs_from_before_the_constructions(stubbed, tmp_path):
    setup, calls = stubbed
    _train(tmp_path, setup)
    assert calls == [{}]  # setup functions without the option keep working
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["loads"] == load_construction(DEFAULT_LOADS).as_dict()
    assert run["train_forecasts"] == "rolling"
    del run["train_forecasts"]
    # a run.json that names only the normalisation (and so had leave-one-out training
    # forecasts) resumes and evaluates as single-mean/peak with "loo"
    for legacy, name in (({}, "single-mean"), ({"load_normalization": "peak"}, "single-peak")):
        old = {k: v for k, v in run.items() if k != "loads"} | legacy
        (tmp_path / "run.json").write_text(json.dumps(old))
        resume = lambda *a, **k: setup(*a, **k, stop=False)  # noqa: E731
        _train(tmp_path, resume, loads=name, train_forecasts="loo")
        assert json.loads((tmp_path / "run.json").read_text()) == old
        with pytest.raises(Stop):
            tc.evaluate_run(tmp_path, progress=False, setup_fn=setup)
        assert calls[-1] == {"loads": load_construction(name), "train_forecasts": "loo"}
    with pytest.raises(ValueError, match="unknown load construction 'max'"):
        _train(tmp_path, setup, loads="max")


def test_cli_flags():
    parser = build_parser()
    args = parser.parse_args(
        ["train", "ieee13", "--out", "x", "--loads", "single-peak", "--kw-per-customer", "3"]
    )
    assert load_options(args) == load_construction("single-peak", kw_per_customer=3.0)
    assert args.train_forecasts == "rolling"
    args = parser.parse_args(["dataset", "ieee13", "--train-forecasts", "loo"])
    assert args.train_forecasts == "loo"
    assert parser.parse_args(["train", "ieee13", "--out", "x"]).loads == DEFAULT_LOADS
    assert parser.parse_args(["dataset", "ieee13"]).loads == DEFAULT_LOADS
    with pytest.raises(SystemExit):
        parser.parse_args(["train", "ieee13", "--out", "x", "--loads", "max"])


def test_config_overrides_round_trip_through_run_json(stubbed, tmp_path):
    setup, calls = stubbed
    overrides = {"pretrain_actor": "bc", "twin_critics": True}
    _train(tmp_path, setup, config_overrides=overrides)
    assert calls == [{"config_overrides": overrides}]
    assert json.loads((tmp_path / "run.json").read_text())["config_overrides"] == overrides
    with pytest.raises(Stop):
        tc.evaluate_run(tmp_path, progress=False, setup_fn=setup)
    assert calls[1] == {"config_overrides": overrides}
    args = build_parser().parse_args(
        ["train", "ieee123", "--out", "x", "--algo", "ddpg_paper", "--set", "twin_critics=true"]
    )
    assert (args.algo, args.set) == ("ddpg_paper", ["twin_critics=true"])


def test_evaluate_rebuilds_the_run_as_it_was_trained(stubbed, tmp_path):
    setup, calls = stubbed
    _train(tmp_path, setup, config_overrides={"tap_step": 1})
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["agent_config"]["tap_step"] == 1
    # a default changed since the run: the recorded value reaches the setup
    run["config_overrides"] = {}
    (tmp_path / "run.json").write_text(json.dumps(run))
    with pytest.raises(Stop):
        tc.evaluate_run(tmp_path, progress=False, setup_fn=setup)
    assert calls[-1] == {"config_overrides": {"tap_step": 1}}
    # a run.json from before a field existed: the value its run used, not today's default
    del run["agent_config"]["tap_step"]
    (tmp_path / "run.json").write_text(json.dumps(run))
    with pytest.raises(Stop):
        tc.evaluate_run(tmp_path, progress=False, setup_fn=setup)
    assert calls[-1] == {"config_overrides": {"tap_step": tc.ABSENT_FIELDS["tap_step"]}}
    assert tc.run_config(run, "ieee13", 6).tap_step == 0


def test_robust_options_round_trip_through_run_json(stubbed, tmp_path):
    setup, calls = stubbed
    options = {"train_observe": "forecast", "sa_weight": 1.0, "adversary": "corners"}
    _train(tmp_path, setup, algo="robust_ddpg", config_overrides=options)
    run = json.loads((tmp_path / "run.json").read_text())
    assert {k: run["agent_config"][k] for k in options} == options
    with pytest.raises(Stop):
        tc.evaluate_run(tmp_path, progress=False, setup_fn=setup)
    assert calls[-1] == {"config_overrides": options}
    assert tc.run_config(run, "ieee13", 6).sa_weight == 1.0
    with pytest.raises(ValueError, match="train_observe 'future'"):
        parse_overrides("robust_ddpg", ["train_observe=future"])


def test_the_validation_rows_end_the_training_split():
    class Data:
        time = np.arange(10_000)
        split = type("S", (), {"_fields": ("train",), "train": (1000, 5000)})()
        step_minutes = 30

    a, b = tc.eval_rows(Data, "validation")
    assert (a, b) == (5000 - tc.VALIDATION_DAYS * 48 - 2, 5000)
    assert tc.eval_rows(Data, "train") == (1000, 5000)


def test_evaluation_environment_has_no_training_adversary():
    """A run trained against the physics adversary is tested online on the actual injections:
    the sweep's environment drops the adversary (its reward and cost are the plain step's)."""
    setup = tc.build_setup("builtin:ieee13", algo="robust_ddpg_minmax", progress=False)
    assert setup.env.adversary == "pgd"
    env, _ = setup.eval_env("test")
    assert env.adversary == "none" and env.info_voltages
    assert env.obs_dim == setup.env.obs_dim and env.action_spec == setup.env.action_spec
