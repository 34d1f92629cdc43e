"""Why a trained learner plays what it plays: its critic against the power flow, its units, its
behaviour on the test split (:mod:`agents.diagnostics`).

For each seed of a ``jaxvvo train`` folder, the deterministic policy sweeps the split in order
from its first midnight (as ``jaxvvo evaluate`` does) and ``--states`` states spread evenly over
it are kept. At each, every tap of every regulator (the other devices at the policy's action) is
scored by the critic (``agent.q``) and by the true one-step reward (the environment's step, the
JAX power flow vmapped over the 33 taps). Printed per seed:

- **critic vs true over the taps**, per regulator: mean Spearman rank correlation, the share of
  states where argmax Q is the true best tap (and within one tap), the mean regret of argmax Q
  and of the policy's own tap (reward units, per step), the mean spread of Q and of the reward
  over the taps; and, at the policy's action, Q against the discounted return that followed;
- **actor units**: dead hidden units per layer, mean |pre-activation| per layer, saturated
  output heads (share of state-head pairs, heads saturated at every state);
- **behaviour** over the whole sweep: tap changes and capacitor switchings per day, share of
  steps with |q| > 0.99, inverters pinned at one value, each device's standard deviation, and
  whether the policy acts on the state.

Writes ``RUN_DIR/diagnostics.json`` (every number) and ``RUN_DIR/diagnostics.png`` (Q and true
reward over the taps of the first regulator swept at a few states, a row per seed);
``--stage pretrained`` diagnoses the learner right after pre-training instead (recomputed from
the run's keys), into ``diagnostics_pretrained.*``.

    JAXVVO_FEEDERS=... python benchmarks/learner_diagnostics.py RUN_DIR [--states N]
        [--split test] [--regulators 0 1 ...] [--chunk STATES] [--stage final|pretrained]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

# the checkout under test, ahead of benchmarks/ (whose conformal.py would shadow the package)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.diagnostics import (
    actor_network,
    actor_params,
    critic_tap_sweep,
    head_saturation,
    policy_behaviour,
    sweep_states,
    sweep_summary,
    unit_activity,
)
from jaxvvo.cli.runs import load_run, pretrained_states
from jaxvvo.env.core import observation, reset_state


def discounted_returns(reward: np.ndarray, gamma: float) -> np.ndarray:
    """``[T]`` the discounted return from each step to the end of the record (truncated there)."""
    out = np.zeros_like(reward, dtype=np.float64)
    acc = 0.0
    for t in range(len(reward) - 1, -1, -1):
        acc = reward[t] + gamma * acc
        out[t] = acc
    return out


def _fmt(x, digits=2) -> str:
    """A short text of a vector: every entry up to 6, else mean [min, max]."""
    x = np.atleast_1d(np.asarray(x, dtype=float))
    if x.size == 0:
        return "-"
    if x.size <= 6:
        return " ".join(f"{v:.{digits}f}" for v in x)
    return f"{x.mean():.{digits}f} [{x.min():.{digits}f}, {x.max():.{digits}f}]"


def diagnose_seed(loaded, env, params, state, key, *, n_states, regulators, chunk):
    """Every measurement of one seed: ``(numbers, sweeps)`` with ``sweeps[r]`` the regulator's
    :class:`~agents.diagnostics.TapSweep` as host arrays."""
    agent, config, spec = loaded.agent, loaded.config, env.action_spec
    n_full = int(env.episode_length)
    every = max(n_full // n_states, 1)
    n_states = n_full // every
    start = reset_state(env, None, params, start=params.series.starts[0])
    init = (observation(env, params, start), start)
    run = jax.jit(
        lambda s, k, i: sweep_states(env, params, agent, s, k, i, n_states=n_states, every=every)
    )
    obs, env_states, record = jax.device_get(run(state, key, init))
    record = {k: np.asarray(v) for k, v in record.items()}

    sweep = jax.jit(
        lambda s, o, es, r, k: critic_tap_sweep(env, params, agent, s, o, es, regulator=r, key=k)
    )
    sweeps, critic = {}, []
    for r in regulators:
        parts = []
        for a in range(0, n_states, chunk):
            sl = jax.tree_util.tree_map(lambda x, a=a: x[a : a + chunk], (obs, env_states))
            parts.append(jax.device_get(sweep(state, *sl, jnp.int32(r), key)))
        sw = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *parts)
        sweeps[r] = sw
        s = {k: np.asarray(v, float) for k, v in jax.device_get(sweep_summary(sw)).items()}
        critic.append(
            {
                "regulator": int(r),
                "spearman": float(s["spearman"].mean()),
                "argmax_hit": float(s["hit"].mean()),
                "argmax_hit1": float(s["hit1"].mean()),
                "regret": float(s["regret"].mean()),
                "policy_regret": float(s["policy_regret"].mean()),
                "q_spread": float(s["q_spread"].mean()),
                "reward_spread": float(s["reward_spread"].mean()),
                "not_converged": float(1.0 - np.asarray(sw.converged).mean()),
            }
        )

    # Q of the policy's own action against the discounted return that followed it
    returns = discounted_returns(record["reward"], config.gamma)[::every][:n_states]
    q_policy = jax.device_get(
        jax.vmap(
            lambda o: agent.q(state, o, agent.act(jax.random.PRNGKey(0), state, o, explore=False))
        )(obs)
    )
    q_policy = np.asarray(q_policy, float)
    corr = np.corrcoef(q_policy, returns)[0, 1] if q_policy.std() > 0 and returns.std() > 0 else 0

    net = actor_network(config, actor_params(state))
    units = jax.device_get(unit_activity(net, actor_params(state), obs))
    sat = np.asarray(head_saturation(loaded.run["algo"], spec, units["outputs"]))
    behaviour = {
        k: np.asarray(v).tolist()
        for k, v in jax.device_get(
            policy_behaviour(record["taps"], record["caps"], record["q"])
        ).items()
    }
    numbers = {
        "states": n_states,
        "every": every,
        "steps": len(record["reward"]),
        "mean_reward": float(record["reward"].mean()),
        "critic": critic,
        "q_policy_mean": float(q_policy.mean()),
        "return_mean": float(returns.mean()),
        "q_return_corr": float(corr),
        "dead": np.asarray(units["dead"]).tolist(),
        "preact_abs": np.asarray(units["preact_abs"]).tolist(),
        "heads_saturated": float(sat.mean()) if sat.size else None,
        "heads_always_saturated": float(sat.all(axis=0).mean()) if sat.size else None,
        "behaviour": behaviour,
    }
    return numbers, sweeps


def print_tables(name: str, per_seed: list[dict], activations) -> None:
    print(f"\n== {name}: critic vs true one-step reward over the taps (other devices at the "
          "policy's action) ==")  # fmt: skip
    head = (
        f"{'seed':>4} {'reg':>3} {'spearman':>8} {'hit':>5} {'hit+-1':>6} {'regret':>8} "
        f"{'pol.regret':>10} {'Q spread':>9} {'r spread':>9} {'no conv':>7}"
    )
    print(head)
    for i, n in enumerate(per_seed):
        for c in n["critic"]:
            print(
                f"{i:>4} {c['regulator']:>3} {c['spearman']:>8.3f} {c['argmax_hit']:>5.2f} "
                f"{c['argmax_hit1']:>6.2f} {c['regret']:>8.3f} {c['policy_regret']:>10.3f} "
                f"{c['q_spread']:>9.3g} {c['reward_spread']:>9.3g} {c['not_converged']:>7.3f}"
            )
    print(f"\n{'seed':>4} {'states':>6} {'mean r':>9} {'Q(s,mu(s))':>11} {'return':>9} "
          f"{'corr':>6}")  # fmt: skip
    for i, n in enumerate(per_seed):
        print(
            f"{i:>4} {n['states']:>6} {n['mean_reward']:>9.3f} {n['q_policy_mean']:>11.3f} "
            f"{n['return_mean']:>9.3f} {n['q_return_corr']:>6.2f}"
        )
    print(f"\n== actor units (hidden {'-'.join(activations)}) ==")
    print(f"{'seed':>4} {'dead per layer':>22} {'mean |pre-act| per layer':>30} "
          f"{'sat. heads':>10} {'always sat.':>11}")  # fmt: skip
    for i, n in enumerate(per_seed):
        sat, always = (
            "-" if n[k] is None else f"{n[k]:.2f}"
            for k in ("heads_saturated", "heads_always_saturated")
        )
        print(f"{i:>4} {_fmt(n['dead']):>22} {_fmt(n['preact_abs'], 1):>30} {sat:>10} "
              f"{always:>11}")  # fmt: skip
    print("\n== behaviour over the sweep ==")
    for i, n in enumerate(per_seed):
        b = n["behaviour"]
        print(
            f"seed {i}: acts on the state: {bool(b['acts_on_state'])}; discrete changes/day "
            f"{b['discrete_changes_per_day']:.2f}; tap changes/day "
            f"{_fmt(b['tap_changes_per_day'])};"
            f" cap switches/day {_fmt(b['cap_switches_per_day'])} (rate "
            f"{b['cap_switch_rate']:.3f}/step)\n        |q|>0.99 share {_fmt(b['q_saturated'])};"
            f" q pinned {int(np.sum(b['q_pinned']))}/{len(b['q_pinned'])}; std taps "
            f"{_fmt(b['taps_std'])}, caps {_fmt(b['caps_std'])}, q {_fmt(b['q_std'])}"
        )


def plot(path: Path, sweeps, title: str, n_panels: int = 4) -> None:
    """Q and the true reward over the taps at ``n_panels`` states, one row per seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = len(sweeps[0].q)
    picks = np.unique(np.linspace(0, s - 1, min(n_panels, s)).astype(int))
    shape = (len(sweeps), len(picks))
    fig, axes = plt.subplots(*shape, figsize=(4 * shape[1], 3.2 * shape[0]), squeeze=False)
    panels = [(ax, sw, i, seed) for seed, (row, sw) in enumerate(zip(axes, sweeps, strict=True))
              for ax, i in zip(row, picks, strict=True)]  # fmt: skip
    for ax, sweep, i, seed in panels:
        taps = np.arange(sweep.q.shape[1])
        ax.plot(taps, sweep.q[i], color="tab:blue", label="critic Q")
        ax.set_xlabel("tap position")
        ax.set_ylabel("Q (discounted return)", color="tab:blue")
        tw = ax.twinx()
        tw.plot(taps, sweep.reward[i], color="tab:red", label="true reward")
        tw.set_ylabel("true one-step reward", color="tab:red")
        ax.axvline(int(sweep.policy_tap[i]), color="k", ls=":", label="policy")
        ax.axvline(int(np.argmax(sweep.q[i])), color="tab:blue", ls="--", lw=0.8)
        tw.axvline(int(np.argmax(sweep.reward[i])), color="tab:red", ls="--", lw=0.8)
        ax.set_title(f"seed {seed}, state {i}")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run_dir", help="a folder written by `jaxvvo train`")
    p.add_argument("--states", type=int, default=120, help="states drawn along the sweep")
    p.add_argument("--split", default="test", help="split to sweep (default test)")
    p.add_argument("--regulators", type=int, nargs="*", help="regulators to sweep (default all)")
    p.add_argument("--chunk", type=int, default=32, help="states per vmapped tap sweep")
    p.add_argument(
        "--stage",
        choices=("final", "pretrained"),
        default="final",
        help="the checkpointed learner (final), or the learner right after pre-training, "
        "recomputed from the run's keys (pretrained)",
    )
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    out = Path(args.run_dir)
    loaded = load_run(out, progress=False)
    env, params = loaded.setup.eval_env(args.split)
    spec = env.action_spec
    regulators = args.regulators if args.regulators else list(range(spec.n_regulators))
    bad = [r for r in regulators if not 0 <= r < spec.n_regulators]
    if bad:
        raise SystemExit(f"--regulators {bad}: the case has {spec.n_regulators} regulators")
    states = loaded.states if args.stage == "final" else pretrained_states(loaded)
    per_seed, first = [], []
    for state, key in zip(states, loaded.keys, strict=True):
        numbers, sweeps = diagnose_seed(
            loaded, env, params, state, key,
            n_states=args.states, regulators=regulators, chunk=args.chunk,
        )  # fmt: skip
        per_seed.append(numbers)
        first.append(sweeps[regulators[0]])
    name = f"{loaded.setup.case_name}, {loaded.run['algo']} ({args.stage}), {args.split} split"
    print_tables(name, per_seed, loaded.config.hidden_activations)
    stem = "diagnostics" if args.stage == "final" else "diagnostics_pretrained"
    (out / f"{stem}.json").write_text(json.dumps({"run": name, "seeds": per_seed}, indent=1))
    plot(out / f"{stem}.png", first, f"{name}: regulator {regulators[0]}")
    print(f"\n{time.perf_counter() - t0:.0f} s; wrote {out / stem}.json and .png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
