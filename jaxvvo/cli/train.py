"""``jaxvvo train CASE`` and ``jaxvvo evaluate DIR``: Algorithm 1 on a case, then online testing.

``jaxvvo train CASE --algo {robust_ddpg,ddpg,sac,dqn} --seeds N --steps S --out DIR`` builds the
case's environment on the training split (actual values observed, the paper's AMI/SCADA
assumption; the EnbPI bounds appended for robust DDPG), the historical dataset's pre-training
transitions (``--history`` parquet from ``jaxvvo dataset CASE``, or computed from the history
split), and trains ``N`` seeds vmapped, with Table II's hyperparameters for the case, checkpoints
and per-step logs in ``DIR`` (see :mod:`agents.run`). Run again on the same ``DIR`` it resumes.
``--loads NAME`` (and ``--kw-per-customer KW``) chooses the load construction
(:mod:`jaxvvo.data.construction`); its fields are stored in ``DIR/run.json``, so that
``evaluate`` rebuilds the same data. ``--profiles FILE`` (and ``--pv-profiles FILE``,
``--time-column NAME``) build the case series from the user's load (and PV) series instead of
SimBench's (:func:`jaxvvo.data.user_profiles`); the options, paths made absolute, are stored in
``run.json`` under ``data`` and read back by ``evaluate`` unless it is given ``--profiles``.
It ends with ``DIR/training.png``: reward and maximum voltage deviation per step (Fig. 9).
``--devices D`` splits the seeds over ``D`` devices (on a CPU, ``D`` host devices, made before
JAX starts); ``--coordinator HOST:PORT --num-processes P --process-id I`` (or ``--distributed``,
where JAX finds them itself: SLURM, Open MPI, ``JAX_COORDINATOR_ADDRESS``) runs one run's seeds
over ``P`` processes under :func:`jax.distributed.initialize`, process 0 writing ``DIR``
(:mod:`agents.sharding`, docs/scaling.md).

``jaxvvo evaluate DIR`` rebuilds the run's environment on the test split with forecasts in the
state and sweeps it in order with each seed's deterministic policy: ``DIR/eval_<split>.npz`` and
``.csv`` hold every step's actions, reward, ``info`` terms (and node voltages) per seed,
``DIR/metrics_<split>.csv`` the paper's metrics per seed and pooled (:mod:`jaxvvo.metrics`: loss
mean and std, VVR Eq. 22, voltage extremes, seconds per decision), ``DIR/actions.png`` one day of
control actions (Fig. 11) and ``DIR/voltages.png`` the voltage profile (Fig. 10).

Everything case-specific is built by a *setup* function (:func:`jaxvvo.cli.setup.build_setup`
by default: the profiles of :mod:`jaxvvo.data`, the JAX power flow), so tests and other feeders
plug in their own.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import jax
import numpy as np

from agents import (
    ALL_ALGORITHMS,
    TrainConfig,
    decision_time_ms,
    fit,
    get_config,
    make_agent,
    make_trainer,
    restore_state,
    rollout,
)
from agents.checkpoint import load_json
from agents.config import parse_overrides
from agents.sharding import is_writer
from jaxvvo.cli import add_command
from jaxvvo.cli.data_options import (
    add_data_arguments,
    add_load_arguments,
    data_options,
    load_options,
    run_loads,
)
from jaxvvo.cli.evaluate import adversary_rows, metrics_rows, record_frame, sweep_record
from jaxvvo.cli.plots import plot_actions, plot_training, plot_voltage_profile
from jaxvvo.cli.scaling_options import add_scaling_arguments, configure_scaling
from jaxvvo.cli.setup import (
    ABSENT_FIELDS,
    SETUP_FIELDS,
    VALIDATION_DAYS,
    Setup,
    as_transition,
    build_setup,
    eval_rows,
    obs_box,
    rebuild_setup,
    run_config,
    setup_kwargs,
)
from jaxvvo.data import LoadConstruction, load_construction
from jaxvvo.env.adversary import attack_sweep
from jaxvvo.env.core import observation, reset_state
from jaxvvo.metrics import write_table

# the setup's names stay importable from here, where the commands that use them live
__all__ = [
    "ABSENT_FIELDS",
    "SETUP_FIELDS",
    "VALIDATION_DAYS",
    "Setup",
    "as_transition",
    "build_setup",
    "eval_rows",
    "evaluate_run",
    "obs_box",
    "rebuild_setup",
    "register",
    "run_config",
    "setup_kwargs",
    "train_run",
]


def _trainer(
    setup: Setup, algo: str, steps: int, chunk: int, pretrain: bool, overrides=None, cfg=None
):
    spec = setup.env.action_spec
    if cfg is None:
        cfg = get_config(algo, setup.case_name, n_devices=spec.n_devices, **(overrides or {}))
    agent = make_agent(algo, spec, setup.env.obs_dim, cfg, obs_box=obs_box(setup.env))
    config = TrainConfig(
        total_steps=steps, chunk_steps=min(chunk, steps), pretrain_steps=None if pretrain else 0
    )
    return make_trainer(setup.env, agent, cfg, config), agent, cfg


def _keys(seed: int, n: int):
    return jax.random.split(jax.random.PRNGKey(seed), n)


def train_run(
    case: str,
    *,
    algo: str,
    seeds: int,
    steps: int,
    out,
    chunk: int = 1000,
    seed: int = 0,
    history=None,
    pretrain: bool = True,
    progress: bool = True,
    setup_fn: Callable[..., Setup] = build_setup,
    max_chunks: int | None = None,
    loads: str | LoadConstruction | dict | None = None,
    train_forecasts: str = "rolling",
    data: dict | None = None,
    config_overrides: dict | None = None,
    devices: int | None = None,
) -> dict:
    """Train (or resume) ``seeds`` seeds of ``algo`` on ``case``; returns a summary dict.

    ``devices``: split the seeds over that many devices of each process (:func:`agents.fit`;
    ``None``: unsharded); the devices must exist (:func:`agents.sharding.configure_devices`
    before JAX starts, as ``jaxvvo train --devices`` does). The run's result does not depend on
    it (to rounding), so it is not part of ``run.json``: a run resumes on another count.

    ``config_overrides``: fields of the algorithm's Table II config to replace
    (:func:`agents.config.parse_overrides` reads them from ``field=value`` text), stored in
    ``run.json`` (``config_overrides``, and in ``agent_config``).

    ``loads``: the load construction (:func:`jaxvvo.data.load_construction`; default
    :data:`~jaxvvo.data.DEFAULT_LOADS`), its fields stored in ``run.json``, as is
    ``train_forecasts`` (the training rows' forecasts). ``data``: user-data
    options (:func:`jaxvvo.cli.data_options.data_options`), stored in ``run.json``; ``None``
    for SimBench's profiles.
    """
    if seeds < 1 or steps < 1:
        raise ValueError(f"--seeds and --steps must be >= 1, got {seeds} and {steps}")
    loads = load_construction(loads)
    old = Path(out) / "run.json"
    old_run = load_json(old) if old.exists() else None
    # a run from before an option resumes with its run.json as it was
    if old_run is not None and "loads" not in old_run and run_loads(old_run) == loads:
        data_info = {"load_normalization": old_run.get("load_normalization")}
    else:
        data_info = {"loads": loads.as_dict()}
    if old_run is None or "train_forecasts" in old_run or train_forecasts != "loo":
        data_info["train_forecasts"] = train_forecasts
    extra = setup_kwargs(loads, train_forecasts, data, config_overrides)
    setup = setup_fn(case, algo=algo, history_path=history, progress=progress, **extra)
    trainer, _, cfg = _trainer(setup, algo, steps, chunk, pretrain, config_overrides)
    history_batch = setup.history if pretrain else None
    run_info = {
        "case": case,
        "case_name": setup.case_name,
        "algo": algo,
        "seed": seed,
        "history": None if history is None else str(history),
        "pretrain": pretrain,
        "agent_config": asdict(cfg),
        "obs_dim": setup.env.obs_dim,
        **{k: v for k, v in data_info.items() if v is not None},
    }
    if data is not None:
        run_info["data"] = data
    if config_overrides:
        run_info["config_overrides"] = dict(config_overrides)
    result = fit(
        trainer,
        _keys(seed, seeds),
        setup.params,
        out,
        history=history_batch,
        run_info=run_info,
        progress=progress,
        max_chunks=max_chunks,
        devices=devices,
    )
    if result.finished and is_writer():
        plot_training(Path(out) / "training.png", result.logs, title=f"{setup.case_name}, {algo}")
    reward = result.logs.get("reward")
    return {
        "finished": result.finished,
        "steps_done": 0 if reward is None else int(reward.shape[1]),
        "mean_reward_last_day": None if reward is None else float(reward[:, -48:].mean()),
    }


def evaluate_run(
    out, *, split: str = "test", steps: int | None = None, progress: bool = True,
    setup_fn: Callable[..., Setup] = build_setup, data: dict | None = None,
    observe: str = "forecast", adversary: str = "none", adversary_steps: int = 20,
    adversary_restarts: int = 4, adversary_shrink: float = 1.0, adversary_seed: int = 0,
    adversary_every: int = 1,
) -> dict:  # fmt: skip
    """Sweep ``split`` with every seed's deterministic policy; write the record and the metrics.

    The case series is built from the run's data options (``run.json``'s ``data``; SimBench's
    profiles where it has none), or from ``data`` where given.

    ``observe="actual"`` sweeps with the actual values in the state in place of the forecasts
    (the policy's own error; the online VVR minus it is the forecast's) and writes its files
    with the suffix ``_actual`` (``metrics_<split>_actual.csv``, ...; no figures).
    ``adversary="pgd"`` then attacks every step of every seed's sweep with its decisions held
    (:func:`jaxvvo.env.adversary.worst_case`: the actual injections, the forecast, the corners,
    ``adversary_steps`` pgd steps from the better corner and from ``adversary_restarts``
    random starts inside the set of budget ``adversary_shrink``) and writes
    ``metrics_<split>[_actual]_adversary.csv`` (:func:`jaxvvo.cli.evaluate.adversary_rows`);
    ``adversary_every=N`` attacks every N-th step only (an evenly spread subset, whose online
    VVR the file gives beside the worst case).

    Writes ``eval_<split>.npz`` (per seed: actions, reward, ``info``, ``row`` (the case-series
    row, where the setup knows it) and, on feeders of at most 1000 nodes, node voltages),
    ``eval_<split>.csv`` (tidy, without voltages),
    ``metrics_<split>.csv`` (:mod:`jaxvvo.metrics` rows: one per seed, one pooled),
    ``actions.png`` (Fig. 11) and ``voltages.png`` (Fig. 10, seed 0; ``actions_<split>.png``
    and ``voltages_<split>.png`` for a split other than the test's); returns a summary.
    """
    out = Path(out)
    if not (out / "run.json").exists():
        raise ValueError(f"{out}: no run.json (not a `jaxvvo train` folder)")
    run = load_json(out / "run.json")
    setup, cfg = rebuild_setup(run, setup_fn=setup_fn, progress=progress, data=data)
    tc = run["train_config"]
    trainer, agent, _ = _trainer(
        setup, run["algo"], tc["total_steps"], tc["chunk_steps"], run["pretrain"], cfg=cfg
    )
    keys = _keys(run["seed"], run["n_seeds"])
    history = setup.history if run["pretrain"] else None
    state = restore_state(trainer, keys, setup.params, out, history)
    if observe not in ("forecast", "actual"):
        raise ValueError(f"observe must be 'forecast' or 'actual', not {observe!r}")
    if adversary not in ("none", "pgd"):
        raise ValueError(f"the evaluation's adversary is 'none' or 'pgd', not {adversary!r}")
    if adversary != "none" and setup.uncertainty is None:
        raise ValueError("the setup gives no uncertainty set (Setup.uncertainty) to attack in")
    env, params = setup.eval_env(split)
    suffix = "" if observe == "forecast" else "_actual"
    if observe == "actual":  # what build_series observes offline: the actual injections
        series = params.series._replace(p_obs=params.series.p_bus, q_obs=params.series.q_bus)
        params = params._replace(series=series)
    if not env.info_voltages:
        raise ValueError("the setup's eval_env must make its environment with info_voltages=True")
    n = steps or int(env.episode_length)
    if n > env.episode_length:
        raise ValueError(f"--steps {n}: the {split} split holds {env.episode_length} steps")

    # the split in order from its first midnight: one episode, no reset within the n steps
    start = reset_state(env, None, params, start=params.series.starts[0])

    @jax.jit
    def sweep(agent_state, key):
        init = (observation(env, params, start), start)
        return rollout(
            env, params, agent, agent_state, key, n, info_keys=("vpu",), explore=False, init=init
        )

    seeds = [jax.tree_util.tree_map(lambda x, i=i: x[i], state.agent) for i in range(len(keys))]
    records = [sweep_record(jax.device_get(sweep(s, k))) for s, k in zip(seeds, keys, strict=True)]
    if setup.series_row0 is not None:
        row0 = setup.series_row0(split)
        for r in records:
            r["row"] = row0 + r["info/t"].astype(np.int64)
    ms = decision_time_ms(agent, seeds[0], observation(env, params, start))
    costs = params.costs
    rows = metrics_rows(
        records,
        env.monitored,
        name=run["algo"],
        seconds_per_step=ms / 1000.0,
        v_min=costs.v_min,
        v_max=costs.v_max,
    )
    table = write_table(rows, out / f"metrics_{split}{suffix}.csv")
    keep_v = records[0]["vpu"].shape[-1] <= 1000
    np.savez(
        out / f"eval_{split}{suffix}.npz",
        **{f"{k}": np.stack([r[k] for r in records]) for k in records[0] if keep_v or k != "vpu"},
    )
    record_frame(records).to_csv(out / f"eval_{split}{suffix}.csv", index=False)
    title = f"{setup.case_name}, {run['algo']}"
    if not suffix:  # figures of another split than the test's carry its name
        tag = "" if split == "test" else f"_{split}"
        plot_actions(out / f"actions{tag}.png", records[0], title=title)
        plot_voltage_profile(
            out / f"voltages{tag}.png",
            records[0],
            env.monitored,
            title=title,
            v_min=costs.v_min,
            v_max=costs.v_max,
        )
    if progress:
        print(table)
    pooled = rows[-1].as_dict()
    summary = {"split": split, "steps": n, "seeds": len(keys), "ms_per_decision": ms, **pooled}
    if adversary != "none":
        uset = setup.uncertainty(split, adversary_shrink)
        found = [
            attack_sweep(env, params, uset, r, jax.random.PRNGKey(adversary_seed + i),
                         steps=adversary_steps, restarts=adversary_restarts,
                         every=adversary_every)
            for i, r in enumerate(records)
        ]  # fmt: skip
        opts = {"steps": adversary_steps, "restarts": adversary_restarts,
                "shrink": adversary_shrink}  # fmt: skip
        subset = [{k: v[::adversary_every] for k, v in r.items()} for r in records]
        frame = adversary_rows(found, subset, env.monitored, name=run["algo"], **opts)
        frame.to_csv(out / f"metrics_{split}{suffix}_adversary.csv", index=False)
        if progress:
            print(frame.to_string(index=False))
        summary["vvr_worst_pct"] = float(frame["vvr_worst_pct"].iloc[-1])
    return summary


def _run_train(args: argparse.Namespace) -> int:
    configure_scaling(args)  # before anything starts JAX's backend
    summary = train_run(
        args.case,
        algo=args.algo,
        seeds=args.seeds,
        steps=args.steps,
        out=args.out,
        chunk=args.chunk,
        seed=args.seed,
        history=args.history,
        pretrain=not args.no_pretrain,
        progress=not args.quiet,
        loads=load_options(args),
        train_forecasts=args.train_forecasts,
        data=data_options(args),
        config_overrides=parse_overrides(args.algo, args.set),
        devices=args.devices,
    )
    if is_writer():
        print(json.dumps(summary))
    return 0


def _run_evaluate(args: argparse.Namespace) -> int:
    summary = evaluate_run(
        args.dir,
        split=args.split,
        steps=args.steps,
        progress=not args.quiet,
        data=data_options(args),
        observe=args.observe,
        adversary=args.adversary,
        adversary_steps=args.adversary_steps,
        adversary_restarts=args.adversary_restarts,
        adversary_shrink=args.adversary_shrink,
        adversary_every=args.adversary_every,
    )
    print(json.dumps(summary))
    return 0


def register(sub) -> None:
    p = add_command(sub, "train")
    p.add_argument("case", help="case or feeder name (ieee13, ieee123, ieee8500) or a .dss path")
    p.add_argument(
        "--algo",
        choices=ALL_ALGORITHMS,
        default="robust_ddpg",
        help="learner (default robust_ddpg); a _paper name is the learner as the paper's text "
        "reads, without this project's readings of what it leaves open (docs/agents.md)",
    )
    p.add_argument("--seeds", type=int, default=4, help="independent seeds, vmapped (default 4)")
    p.add_argument(
        "--steps", type=int, default=19354, help="training samples (default 19354, the paper's)"
    )
    p.add_argument("--out", required=True, help="run folder (resumed when it holds a run)")
    p.add_argument("--chunk", type=int, default=1000, help="steps per jitted chunk/checkpoint")
    p.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    p.add_argument("--history", help="historical dataset parquet (jaxvvo dataset CASE)")
    p.add_argument("--no-pretrain", action="store_true", help="skip pre-training on the history")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="replace a field of the algorithm's config (repeatable), e.g. --set "
        "pretrain_actor=bc --set twin_critics=true; fields: agents/config.py",
    )
    add_load_arguments(p)
    add_data_arguments(p)
    add_scaling_arguments(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_train)

    e = add_command(sub, "evaluate")
    e.add_argument("dir", help="a folder written by `jaxvvo train`")
    e.add_argument(
        "--split",
        default="test",
        help="split to sweep: test (default), train, history, or validation (the last "
        f"{VALIDATION_DAYS} days of the training split, where configurations are compared)",
    )
    e.add_argument("--steps", type=int, help="steps to run (default: the whole split)")
    add_data_arguments(e, default="the run's (run.json), else SimBench's")
    e.add_argument(
        "--observe", choices=("forecast", "actual"), default="forecast",
        help="what the state holds of the coming half-hour (default forecast, the online test; "
        "actual: the policy error alone, files suffixed _actual)",
    )  # fmt: skip
    e.add_argument(
        "--adversary", choices=("none", "pgd"), default="none",
        help="also attack every step inside the uncertainty set, decisions held: "
        "metrics_<split>_adversary.csv with the worst-case VVR (docs/cli.md)",
    )  # fmt: skip
    e.add_argument("--adversary-steps", type=int, default=20, help="pgd steps (default 20)")
    e.add_argument(
        "--adversary-restarts", type=int, default=4, help="random pgd starts (default 4)"
    )
    e.add_argument(
        "--adversary-shrink", type=float, default=1.0,
        help="the set's budget rho in (0, 1]: the EnbPI box shrunk toward the forecast "
        "(default 1.0)",
    )  # fmt: skip
    e.add_argument(
        "--adversary-every", type=int, default=1, metavar="N",
        help="attack every N-th step only, an evenly spread subset (default 1: every step)",
    )  # fmt: skip
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=_run_evaluate)
