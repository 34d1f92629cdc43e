"""Online testing of a trained agent on the VVO environment: a sweep with voltages, the metrics.

:func:`make_sweep` runs a policy deterministically through one episode of an environment
(built to span the test split, see :func:`jaxvvo.cli.train.build_setup`) with the environment's
own step pieces (:func:`~jaxvvo.env.core.pre_physics`, the physics,
:func:`~jaxvvo.env.core.transition`), keeping every step's node voltages as well as its ``info``,
so that the paper's metrics (Tables III-V: loss mean and std, VVR Eq. 22, voltage extremes) are
computed by :func:`jaxvvo.metrics.summarize` from the voltages themselves, as for the MICP
baseline. :func:`metrics_rows` gives one row per seed and one over all seeds' steps; the plots are
one day of control actions (Fig. 11) and the voltage profile (Fig. 10).
"""

from __future__ import annotations

import numpy as np

__all__ = ["make_sweep", "metrics_rows", "plot_actions", "plot_voltage_profile", "record_frame"]


def make_sweep(env, params, agent, n_steps: int):
    """``sweep(agent_state, key) -> record``, jitted: ``n_steps`` deterministic decisions from the
    first start row of ``params`` without resets; ``record`` holds ``[T, ...]`` arrays: ``obs``,
    ``taps``, ``caps``, ``q``, ``reward``, ``vpu`` (node voltages, pu) and ``info/<name>``."""
    import jax

    from jaxvvo.env.core import observation, pre_physics, reset_state, transition

    if env.physics is None:
        raise ValueError("make_sweep needs an environment with physics")
    if n_steps > env.episode_length:
        raise ValueError(f"{n_steps} steps asked, the episode holds {env.episode_length}")

    def sweep(agent_state, key):
        state = reset_state(env, None, params, start=params.series.starts[0])
        obs = observation(env, params, state)

        def body(carry, k):
            state, obs = carry
            action = agent.act(k, agent_state, obs, explore=False)
            scenario = pre_physics(env, params, state, action)
            result = env.physics(params.network, scenario)
            next_obs, state, reward, _, _, info = transition(env, params, state, scenario, result)
            record = {
                "obs": obs,
                "taps": action.taps,
                "caps": action.caps,
                "q": action.q,
                "reward": reward,
                "vpu": result.vpu,
                **{f"info/{k}": v for k, v in info.items() if k != "final_obs"},
            }
            return (state, next_obs), record

        return jax.lax.scan(body, (state, obs), jax.random.split(key, n_steps))[1]

    return jax.jit(sweep)


def metrics_rows(records, monitored, *, name: str, seconds_per_step: float, v_min, v_max):
    """One :class:`jaxvvo.metrics.MetricsRow` per seed (``records`` a list of sweep records) and
    one over every seed's steps pooled, with the seeds' spread of loss and VVR as extra columns."""
    from jaxvvo.metrics import summarize

    lim = {"v_min": float(v_min), "v_max": float(v_max)}

    def per_step(n):  # summarize reads one number as the total over all steps
        return np.full(n, float(seconds_per_step))

    rows = [
        summarize(f"{name} seed {i}", r["info/p_loss_kw"], r["vpu"], monitored,
                  per_step(len(r["reward"])), **lim)
        for i, r in enumerate(records)
    ]  # fmt: skip
    pooled = summarize(
        f"{name} (all seeds)",
        np.concatenate([r["info/p_loss_kw"] for r in records]),
        np.concatenate([r["vpu"] for r in records]),
        monitored,
        per_step(sum(len(r["reward"]) for r in records)),
        **lim,
        seeds=len(records),
        vvr_pct_std=float(np.std([r.vvr_pct for r in rows])),
        loss_mean_mw_std=float(np.std([r.loss_mean_mw for r in rows])),
    )
    return [*rows, pooled]


def record_frame(records):
    """Every seed's sweep as one tidy DataFrame (seed, step, actions, reward, ``info``)."""
    import pandas as pd

    frames = []
    for seed, r in enumerate(records):
        cols = {"seed": np.full(len(r["reward"]), seed), "step": np.arange(len(r["reward"]))}
        for name, value in r.items():
            if name in ("obs", "vpu"):
                continue
            value = np.asarray(value)
            if value.ndim == 1:
                cols[name] = value
            else:
                cols.update({f"{name}.{j}": value[:, j] for j in range(value.shape[1])})
        frames.append(pd.DataFrame(cols))
    return pd.concat(frames, ignore_index=True)


def plot_actions(record, path, title: str) -> None:
    """One day of control actions (Fig. 11): taps, capacitor states, inverter Q fractions."""
    from matplotlib.figure import Figure

    day = min(48, len(record["reward"]))
    hours = np.arange(day) / 2
    fig = Figure(figsize=(8, 6), constrained_layout=True)
    axes = fig.subplots(3, 1, sharex=True)
    for key, ax, label in (
        ("taps", axes[0], "regulator tap"),
        ("caps", axes[1], "capacitor on"),
        ("q", axes[2], "inverter Q (fraction)"),
    ):
        values = np.asarray(record[key])[:day]
        for j in range(values.shape[1]):
            ax.step(hours, values[:, j], where="post", label=f"{key} {j}")
        ax.set_ylabel(label)
        if values.shape[1] > 1:
            ax.legend(fontsize=7, ncol=4)
    axes[-1].set_xlabel("hour of the first day of the split")
    fig.suptitle(f"{title}: control actions over one day")
    fig.savefig(path, dpi=120)


def plot_voltage_profile(record, monitored, path, title: str, v_min, v_max) -> None:
    """Voltage profile (Fig. 10): each monitored phase's range and mean over the sweep."""
    from matplotlib.figure import Figure

    v = np.asarray(record["vpu"])[:, np.asarray(monitored, bool)]
    x = np.arange(v.shape[1])
    fig = Figure(figsize=(8, 4), constrained_layout=True)
    ax = fig.subplots()
    ax.fill_between(x, v.min(0), v.max(0), alpha=0.3, lw=0, label="min-max over the steps")
    ax.plot(x, v.mean(0), lw=1.2, label="mean")
    for lim in (v_min, v_max):
        ax.axhline(float(lim), color="k", ls="--", lw=0.8)
    ax.set_xlabel("monitored phase voltage (node order of the case)")
    ax.set_ylabel("voltage (pu)")
    ax.legend(fontsize=8)
    fig.suptitle(f"{title}: voltage profile in online testing")
    fig.savefig(path, dpi=120)
