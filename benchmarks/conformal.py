"""EnbPI in JAX against MAPIE 1.6.0's EnbPI on the same data, base model, resamples and alpha.

Data: a SimBench 2016 profile at 30 minutes (default household H0-A), features 48 lags plus
sin/cos of the time of day, the first 70 % fitted, the rest online. Both sides use ridge
(scikit-learn ``Ridge(alpha=1)`` / :func:`conformal.ridge`), B bootstrap models on day-long
blocks drawn by MAPIE's ``BlockBootstrap`` (the same index arrays feed both), mean
aggregation, absolute (symmetric) scores, MAPIE's window (every training residual), and an
update after every step (``update(X, y, ensemble=True)``, s = 1).

Measured, in one run on one machine (quote the ratios, not the times):

* fit: MAPIE's ``fit`` against the jitted fit + initial window (compile excluded, reported);
* online step: MAPIE's ``predict`` + ``update`` of one step against one synchronised call of
  the jitted ``step`` of :func:`conformal.make_enbpi` (what an online user pays per half-hour:
  the new observation comes from the host, the interval goes back, the state stays on the
  device, donated), the two alternating in three rounds (a third of ``--mapie-steps`` MAPIE steps,
  then a third of the test part for JAX) so that both meet the same load; timed with JAX's
  synchronous CPU dispatch (``jax_cpu_enable_async_dispatch=False``, which suits one step at
  a time) and again with the default asynchronous dispatch; per-step medians (means in the
  JSON). Also the per-step cost inside one ``lax.scan`` over the whole test part (best of
  three) and a jitted no-op call, the per-call floor of the machine;
* the intervals' agreement (max |difference| of centre and bounds over the steps MAPIE ran),
  coverage and mean width of both;
* vmap: every series of the 123-bus case (its loads, one customer series each, and its PV
  units): one vmapped online step against one call per series, and the whole EnbPI run
  (:func:`conformal.enbpi_series`, ``--chunk`` series at a time) against one run per series.

``--json`` ends with one JSON object holding ``speedup_online`` and ``speedup_fit``.

    python benchmarks/conformal.py [--profile H0-A] [--mapie-steps 300] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _features(y, sow, lags=48):
    import jax.numpy as jnp

    from conformal import FeatureSpec, lag_features

    X, Y = lag_features(FeatureSpec(lags=lags), jnp.asarray(y), jnp.asarray(sow))
    return np.asarray(X), np.asarray(Y[:, 0])


def _best(f, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return best


def _block(x):
    import jax

    return jax.block_until_ready(x)


def compare_mapie(y, sow, *, n_models, alpha, train_frac, mapie_steps, seed):
    import jax
    import jax.numpy as jnp
    from mapie.conformity_scores import AbsoluteConformityScore
    from mapie.regression import TimeSeriesRegressor
    from mapie.subsample import BlockBootstrap
    from sklearn.linear_model import Ridge

    from conformal import EnbPIConfig, counts_from_indices, make_enbpi, ridge

    X, Yv = _features(y, sow)
    n = round(train_frac * X.shape[0])
    Xtr, ytr, Xte, yte = X[:n], Yv[:n], X[n:], Yv[n:]
    cv = BlockBootstrap(n_resamplings=n_models, length=48, overlapping=False, random_state=seed)
    counts = counts_from_indices([tr for tr, _ in cv.split(Xtr)], n)
    cfg = EnbPIConfig(n_models=n_models, block_length=48, alpha=alpha, window=None)
    enbpi = make_enbpi(cfg, ridge(1.0))

    def mapie_fit():
        m = TimeSeriesRegressor(
            Ridge(alpha=1.0),
            method="enbpi",
            cv=cv,
            agg_function="mean",
            conformity_score=AbsoluteConformityScore(sym=True),
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m.fit(Xtr, ytr)
        return m

    # MAPIE's blocks are ours ([k l, (k + 1) l), the tail in none): fit from block counts.
    per_block = jnp.asarray(counts[:, : (n // 48) * 48 : 48])
    args = (jax.random.key(0), jnp.asarray(Xtr), jnp.asarray(ytr)[:, None], per_block)

    def jax_fit():
        f = _block(enbpi.fit_blocks(*args))
        return f, enbpi.init(f, np.zeros(n, int))

    t0 = time.perf_counter()
    fitted, state0 = jax_fit()
    compile_fit = time.perf_counter() - t0
    t_fit_jax = _best(jax_fit)
    t_fit_mapie = _best(mapie_fit, repeat=2)

    # Online, one step at a time. JAX: one jitted call per step, the state on the device and
    # updated in place (donated), each step's observation from the host and its interval
    # back, as in a live system. MAPIE and JAX alternate in three rounds so that both meet
    # the same load on a shared CPU (step by step, MAPIE's spinning BLAS threads would slow
    # the JAX step right after); per-step medians.
    def one(s, x, yy):
        s, (c, lo, hi) = enbpi.step(fitted, s, x, yy, 0)
        return s, jnp.concatenate([c, lo, hi])  # one transfer back per step

    step = jax.jit(one, donate_argnums=0)
    m = mapie_fit()
    k = min(mapie_steps, Xte.shape[0])
    ref = np.zeros((k, 3))
    out = np.zeros((Xte.shape[0], 3))

    def run(sync_dispatch: bool):
        """(MAPIE per-step times over k steps or None, JAX per-step times over all steps),
        in three rounds of a third of MAPIE's steps then a third of JAX's."""
        was = jax.config.values["jax_cpu_enable_async_dispatch"]
        jax.config.update("jax_cpu_enable_async_dispatch", not sync_dispatch)
        try:
            _block(step(jax.tree.map(jnp.asarray, state0), Xte[0], yte[0]))  # compile
            state = jax.tree.map(jnp.asarray, state0)
            t_m, t_j = np.zeros(k), np.zeros(Xte.shape[0])
            rounds = zip(
                np.array_split(np.arange(k), 3),
                np.array_split(np.arange(Xte.shape[0]), 3),
                strict=True,
            )
            for mapie_part, jax_part in rounds:
                for i in mapie_part if sync_dispatch else ():
                    t = time.perf_counter()
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        yp, b = m.predict(Xte[i : i + 1], ensemble=True, confidence_level=1 - alpha)
                        m.update(Xte[i : i + 1], yte[i : i + 1], ensemble=True)
                    t_m[i] = time.perf_counter() - t
                    ref[i] = yp[0], b[0, 0, 0], b[0, 1, 0]
                for i in jax_part:
                    t = time.perf_counter()
                    state, interval = step(state, Xte[i], yte[i])
                    out[i] = np.asarray(interval)
                    t_j[i] = time.perf_counter() - t
            return (t_m if sync_dispatch else None), t_j
        finally:
            jax.config.update("jax_cpu_enable_async_dispatch", was)

    # JAX's default CPU dispatch is asynchronous (each call handed to another thread), which
    # a one-step-at-a-time consumer pays for: timed with synchronous dispatch (the headline)
    # and with the default.
    t_m, t_j = run(sync_dispatch=True)
    _, t_j_async = run(sync_dispatch=False)
    t_step_mapie, t_step_mapie_mean = float(np.median(t_m)), float(np.mean(t_m))
    t_step_jax, t_step_jax_mean = float(np.median(t_j)), float(np.mean(t_j))
    t_step_async = float(np.median(t_j_async))
    t_step_async_mean = float(np.mean(t_j_async))

    Xj, yj = jnp.asarray(Xte), jnp.asarray(yte)

    # The floor of any synchronised jitted call on this machine (dispatch + wake-up).
    noop = jax.jit(lambda x: x + 1.0)
    _block(noop(yj[0]))

    noop_times = np.zeros(2000)
    for i in range(2000):
        t = time.perf_counter()
        float(noop(yte[i]))
        noop_times[i] = time.perf_counter() - t
    t_noop = float(np.median(noop_times))

    # Online: JAX, the whole test part in one lax.scan.
    centers = enbpi.predict(fitted, Xj)
    scan = jax.jit(lambda s, c, yy: enbpi.run(s, c, yy, jnp.zeros(yy.shape[0], int)))
    st = jax.tree.map(jnp.asarray, state0)
    _block(scan(st, centers, yj))
    t_scan = _best(lambda: _block(scan(st, centers, yj))) / Xte.shape[0]

    def cov(lo, hi, yy):
        return float(np.mean((yy >= lo) & (yy <= hi))), float(np.mean(hi - lo))

    return {
        "n_train": int(n),
        "n_test": int(Xte.shape[0]),
        "mapie_steps": int(k),
        "window": int(n),
        "fit_s": {"mapie": t_fit_mapie, "jax": t_fit_jax, "jax_compile": compile_fit},
        "step_s": {
            "mapie": t_step_mapie,
            "jax_jit_call": t_step_jax,
            "jax_scan": t_scan,
            "jax_noop_call": t_noop,
            "mapie_mean": t_step_mapie_mean,
            "jax_jit_call_mean": t_step_jax_mean,
            "jax_jit_call_async_dispatch": t_step_async,
            "jax_jit_call_async_dispatch_mean": t_step_async_mean,
        },
        "speedup_fit": t_fit_mapie / t_fit_jax,
        "speedup_online": t_step_mapie / t_step_jax,
        "speedup_online_async_dispatch": t_step_mapie / t_step_async,
        "speedup_online_scan": t_step_mapie / t_scan,
        "parity_max_abs": float(np.max(np.abs(out[:k] - ref))),
        "coverage": {
            "mapie_first_steps": cov(ref[:, 1], ref[:, 2], yte[:k])[0],
            "jax_first_steps": cov(out[:k, 1], out[:k, 2], yte[:k])[0],
            "jax_all": cov(out[:, 1], out[:, 2], yte)[0],
        },
        "mean_width": {
            "mapie_first_steps": cov(ref[:, 1], ref[:, 2], yte[:k])[1],
            "jax_first_steps": cov(out[:k, 1], out[:k, 2], yte[:k])[1],
            "jax_all": cov(out[:, 1], out[:, 2], yte)[1],
        },
    }


def vmap_case(profiles, *, case, n_models, alpha, steps, seed, chunk):
    """Every series of a case (its loads, one customer series each, and its PV units): one
    vmapped online step against one call per series, and the whole EnbPI run
    (:func:`conformal.enbpi_series`, vmapped over ``chunk`` series at a time) against one run
    per series."""
    import jax
    import jax.numpy as jnp

    from conformal import block_counts, enbpi_series, lag_features, make_enbpi
    from conformal.defaults import load_model
    from jaxvvo.data import assign_profiles, assign_pv

    try:
        from jaxvvo.grid.opendss import OpenDSSCase

        engine = OpenDSSCase(case)
        n_loads, n_pv = len(engine.loads), len(engine.pvs)
    except Exception:  # no feeders here: the paper's Table I counts
        n_loads, n_pv = {"ieee13": (9, 3), "ieee123": (85, 8), "ieee8500": (1177, 20)}[case]
    names = assign_profiles(n_loads, profiles, seed=seed) + assign_pv(n_pv, profiles, seed=seed)
    ys = np.stack([profiles.column(nm) / profiles.column(nm).mean() for nm in names])
    k = len(names)
    model = load_model(n_models=n_models, alpha=alpha)
    cfg, spec = model.enbpi, model.features
    enbpi = make_enbpi(cfg, model.regressor)
    sow = profiles.step_of_week
    n_fit = 12000
    rows_fit = n_fit - spec.max_lag

    # End to end: features, fit, LOO and online intervals of every series.
    keys = jax.random.split(jax.random.key(seed), k)
    enbpi_series(ys[:chunk], sow, n_fit, keys[:chunk], model, chunk=chunk)  # compile
    enbpi_series(ys[0], sow, n_fit, keys[0][None], model)
    t = time.perf_counter()
    enbpi_series(ys, sow, n_fit, keys, model, chunk=chunk)
    t_batch = time.perf_counter() - t
    t = time.perf_counter()
    for i in range(k):
        enbpi_series(ys[i], sow, n_fit, keys[i][None], model)
    t_single = time.perf_counter() - t

    # Online step of all series at once against one call per series: every series' ensemble
    # (fitted on its first rows_fit rows, as enbpi_series does), its test features and values.
    @jax.jit
    @jax.vmap
    def fit_series(key, y):
        X, Y = lag_features(spec, y, jnp.asarray(sow))
        k_boot, k_fit = jax.random.split(key)
        per_block = block_counts(
            k_boot, rows_fit, n_models=cfg.n_models, block_length=cfg.block_length
        )
        return enbpi.fit_blocks(k_fit, X[:rows_fit], Y[:rows_fit], per_block), X, Y[:, 0]

    parts = [
        fit_series(keys[a : a + chunk], jnp.asarray(ys[a : a + chunk])) for a in range(0, k, chunk)
    ]
    fitted, X, first = jax.tree.map(lambda *a: jnp.concatenate(a), *parts)
    phases = (spec.max_lag + np.arange(X.shape[1])) % spec.steps_per_day
    state = enbpi.init(jax.tree.map(np.asarray, fitted), phases[:rows_fit])
    state = jax.tree.map(jnp.asarray, state)
    Xte, yte = X[:, rows_fit:], first[:, rows_fit:]
    ph = jnp.asarray(phases[rows_fit:])

    vstep = jax.jit(jax.vmap(enbpi.step, in_axes=(0, 0, 0, 0, None)))
    sstep = jax.jit(enbpi.step)
    singles = [jax.tree.map(lambda a, i=i: a[i], (fitted, state)) for i in range(k)]
    _block(vstep(fitted, state, Xte[:, 0], yte[:, 0], ph[0]))
    _block(sstep(*singles[0], Xte[0, 0], yte[0, 0], ph[0]))

    def run_vmap():
        s = state
        for t in range(steps):
            s, out = vstep(fitted, s, Xte[:, t], yte[:, t], ph[t])
            _block(out)

    def run_loop():
        st = [s for _, s in singles]
        for t in range(steps):
            for i in range(k):
                st[i], out = sstep(singles[i][0], st[i], Xte[i, t], yte[i, t], ph[t])
            _block(out)

    t_vmap = _best(run_vmap, repeat=2) / steps
    t_loop = _best(run_loop, repeat=1) / steps
    return {
        "case": case,
        "series": k,
        "loads": n_loads,
        "pv": n_pv,
        "model": model.key,
        "chunk": chunk,
        "step_s": {"vmap": t_vmap, "one_by_one": t_loop},
        "vmap_speedup": t_loop / t_vmap,
        "enbpi_series_s": {"vmap": t_batch, "one_by_one": t_single},
        "enbpi_series_vmap_speedup": t_single / t_batch,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--profile", default="H0-A", help="SimBench profile (default H0-A)")
    p.add_argument("--models", type=int, default=20, help="bootstrap models B")
    p.add_argument("--alpha", type=float, default=0.05)
    p.add_argument("--train-frac", type=float, default=0.7)
    p.add_argument("--mapie-steps", type=int, default=300, help="online steps timed on MAPIE")
    p.add_argument("--vmap-case", default="ieee123")
    p.add_argument("--vmap-steps", type=int, default=50)
    p.add_argument("--chunk", type=int, default=8, help="series vmapped at once end to end")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)

    import jax

    from jaxvvo.data import read_simbench

    with jax.enable_x64(True):
        prof = read_simbench()
        y = prof.column(args.profile)
        res = compare_mapie(
            y,
            prof.step_of_week,
            n_models=args.models,
            alpha=args.alpha,
            train_frac=args.train_frac,
            mapie_steps=args.mapie_steps,
            seed=args.seed,
        )
        vm = vmap_case(
            prof,
            case=args.vmap_case,
            n_models=args.models,
            alpha=args.alpha,
            steps=args.vmap_steps,
            seed=args.seed,
            chunk=args.chunk,
        )
    res.update(
        profile=args.profile,
        n_models=args.models,
        alpha=args.alpha,
        vmap=vm,
        device=str(jax.devices()[0]),
    )

    f, s = res["fit_s"], res["step_s"]
    print(
        f"EnbPI, SimBench {args.profile}, ridge, B={args.models}, alpha={args.alpha}, "
        f"window = all {res['window']} training residuals, s = 1, on {res['device']}"
    )
    print(f"{'':28s}{'MAPIE 1.6.0':>14s}{'JAX':>14s}{'ratio':>10s}")
    print(
        f"{'fit (s)':28s}{f['mapie']:14.4f}{f['jax']:14.4f}{res['speedup_fit']:10.1f}"
        f"   (JAX compile {f['jax_compile']:.2f} s, once)"
    )
    print(
        f"{'online step, jitted call':28s}{1e3 * s['mapie']:11.3f} ms"
        f"{1e6 * s['jax_jit_call']:11.1f} us{res['speedup_online']:10.0f}"
        "   (synchronous CPU dispatch)"
    )
    print(
        f"{'  same, default async disp.':28s}{'':14s}"
        f"{1e6 * s['jax_jit_call_async_dispatch']:11.1f} us"
        f"{res['speedup_online_async_dispatch']:10.0f}"
    )
    print(
        f"{'online step, inside scan':28s}{'':14s}{1e6 * s['jax_scan']:11.1f} us"
        f"{res['speedup_online_scan']:10.0f}"
    )
    print(
        f"{'(a jitted no-op call)':28s}{'':14s}{1e6 * s['jax_noop_call']:11.1f} us"
        "   <- the per-call floor on this machine"
    )
    c, w = res["coverage"], res["mean_width"]
    print(
        f"coverage over the first {res['mapie_steps']} test steps: MAPIE "
        f"{c['mapie_first_steps']:.4f}, JAX {c['jax_first_steps']:.4f}; JAX over all "
        f"{res['n_test']}: {c['jax_all']:.4f} (mean width {w['jax_all']:.4f})"
    )
    print(
        f"max |JAX - MAPIE| (centre and bounds, first {res['mapie_steps']} steps): "
        f"{res['parity_max_abs']:.2e}"
    )
    e = vm["enbpi_series_s"]
    print(
        f"vmap over the {vm['series']} series of {vm['case']} ({vm['loads']} loads + "
        f"{vm['pv']} PV, load model): online step {1e3 * vm['step_s']['vmap']:.3f} ms "
        f"vmapped vs {1e3 * vm['step_s']['one_by_one']:.3f} ms one by one "
        f"({vm['vmap_speedup']:.1f}x); whole EnbPI run {e['vmap']:.1f} s ({vm['chunk']} at "
        f"a time) vs {e['one_by_one']:.1f} s ({vm['enbpi_series_vmap_speedup']:.1f}x)"
    )
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
