"""Speed and memory of the JAX power flow against OpenDSS, one CPU core each, same scenarios.

    python benchmarks/powerflow.py [--quick] [--json] [--feeders ieee13,ieee123,ieee8500]

For each feeder: random scenarios as ``jaxvvo crosscheck`` draws them (every load x U[0.3,
1.4], taps anywhere, random capacitors, PV and inverter Q), a reference solution (OpenDSS at
Tolerance=1e-12), then

* OpenDSS: the loosest tolerance of 1e-4, 5e-5, 2e-5, ... 1e-9 whose worst error against
  the reference is at most 1e-6 pu ("equal accuracy"), timed over the scenarios
  (``Solution.Solve`` alone, and with setting the scenario's loads, PV, taps and capacitors
  through the API); also with the taps and capacitors held at their compiled settings, where
  OpenDSS need not rebuild Y;
* the surrogate at the loosest tolerance of the same grid whose worst error is at most 1e-6
  pu (or ``--tol``), solves per second at batch sizes 1 ... 4096, and the peak memory XLA
  plans for each batch (compiled memory analysis);
* consecutive half-hours of the profiles with the compiled taps and capacitors held
  (:func:`bench_warm`): OpenDSS in order, each solve from its previous solution (its own warm
  start, no Y rebuild), against the surrogate warm-started from the previous half-hour
  (``solve(..., v0=...)``) and cold, all at equal accuracy (``warm_ratio``).

The process pins itself to one core before JAX starts. The table gives ratios (surrogate
solves per second over OpenDSS's); with ``--json`` the last line is
``{feeder: {"best_ratio", "best_batch", "surrogate_solves_per_s", "opendss_solves_per_s",
"equal_accuracy", "warm_ratio"}}`` (``equal_accuracy`` false where no surrogate tolerance
reaches 1e-6 pu, as float32 on the 8500-node feeder).
Times are CPU time of this process (``time.process_time``, all threads, one core), the best
of a few repeats, so that other work on a shared machine inflates neither side; the load
average is printed beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

ACCURACY_PU = 1e-6
#: Both sides get the same grid (1-2-5 steps), loosest first.
TOLERANCES = (1e-4, 5e-5, 2e-5, 1e-5, 5e-6, 2e-6, 1e-6, 5e-7, 2e-7, 1e-7, 5e-8, 2e-8, 1e-8, 1e-9)


def _load() -> str:
    try:
        return " ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def _dss_times(engine, scenarios, refs, *, fixed_controls: bool, repeats: int):
    """(tolerance, max error, solve-only s/scenario, with-setting s/scenario)."""
    base = np.asarray([1.0])
    dss = engine.dss
    best = None
    for tol in TOLERANCES:
        dss.Text.Command(f"Set Tolerance={tol:g}")
        err, t_solve, t_all = 0.0, [], []
        for _ in range(repeats):
            ts = ta = 0.0
            for s, ref in zip(scenarios, refs, strict=True):
                t0 = time.process_time()
                engine.restore_fixed()
                engine.set_injections(s)
                if not fixed_controls:
                    engine.set_controls(s.taps, s.caps)
                t1 = time.process_time()
                dss.Solution.Solve()
                t2 = time.process_time()
                ts += t2 - t1
                ta += t2 - t0
                v = np.asarray(dss.Circuit.AllBusVolts())
                v = v[0::2] + 1j * v[1::2]
                base = ref[1]
                err = max(err, float(np.max(np.abs(v - ref[0]) / base)))
            t_solve.append(ts / len(scenarios))
            t_all.append(ta / len(scenarios))
        best = (tol, err, min(t_solve), min(t_all))
        if err <= ACCURACY_PU:
            break
    dss.Text.Command("Set Tolerance=1e-10")
    return best


def bench_feeder(name, *, batches, n_dss, tol, repeats, quick, float32=False):
    import jax
    import jax.numpy as jnp

    import powerflow as pf
    from jaxvvo.grid.crosscheck import random_scenarios
    from jaxvvo.grid.opendss import OpenDSSCase, Scenario
    from jaxvvo.grid.surrogate import powerflow_inputs, powerflow_network

    engine = OpenDSSCase(name, tolerance=1e-12, max_iterations=500)
    t0 = time.process_time()
    fdt = jnp.float32 if float32 else jnp.float64
    net = powerflow_network(engine, dtype=fdt)
    t_build = time.process_time() - t0
    rng = np.random.default_rng(2024)
    scen = random_scenarios(engine, n_dss, rng)
    base = np.asarray(net.out_base, dtype=float)
    refs = [(engine.solve(s).voltages, base) for s in scen]
    fixed = [
        s._replace(taps=engine.default_scenario().taps, caps=engine.default_scenario().caps)
        for s in scen
    ]
    refs_fixed = [(engine.solve(s).voltages, base) for s in fixed]
    dss = _dss_times(engine, scen, refs, fixed_controls=False, repeats=repeats)
    s0 = engine.default_scenario()
    engine.set_controls(s0.taps, s0.caps)
    dss_fixed = _dss_times(engine, fixed, refs_fixed, fixed_controls=True, repeats=repeats)

    stacked = Scenario(*(np.stack(c) for c in zip(*scen, strict=True)))
    inj0, ctrl0 = powerflow_inputs(stacked, engine.case, dtype=fdt)
    solve = jax.jit(lambda i, c, t: pf.solve_batch(net, i, c, tol=t, max_iter=100))
    # the surrogate's tolerance at equal accuracy: the loosest whose worst error is <= 1e-6
    err = None
    for t in (tol,) if tol else TOLERANCES:
        v = np.asarray(solve(inj0, ctrl0, t).voltages)
        e = max(float(np.max(np.abs(v[k] - refs[k][0]) / base)) for k in range(n_dss))
        tol_used, err = t, e
        if e <= ACCURACY_PU:
            break
    tol = jnp.asarray(tol_used, fdt)
    rows = []
    for b in batches:
        idx = np.arange(b) % n_dss
        inj = jax.tree_util.tree_map(lambda a, idx=idx: a[idx], inj0)
        ctrl = jax.tree_util.tree_map(lambda a, idx=idx: a[idx], ctrl0)
        t0 = time.process_time()
        compiled = solve.lower(inj, ctrl, tol).compile()
        t_compile = time.process_time() - t0
        mem = compiled.memory_analysis()
        peak = None
        if mem is not None:
            peak = (
                mem.temp_size_in_bytes
                + mem.argument_size_in_bytes
                + mem.output_size_in_bytes
                - mem.alias_size_in_bytes
            )
        r = jax.block_until_ready(compiled(inj, ctrl, tol))
        ts = []
        for _ in range(repeats):
            t0 = time.process_time()
            jax.block_until_ready(compiled(inj, ctrl, tol))
            ts.append(time.process_time() - t0)
        t = min(ts)
        rows.append(
            dict(
                batch=b,
                per_s=b / t,
                us=t / b * 1e6,
                compile_s=t_compile,
                peak_mb=None if peak is None else peak / 2**20,
                iters=float(np.mean(r.iterations)),
                conv=bool(np.all(r.converged)),
            )
        )
    dss_per_s = 1.0 / dss[2]
    best = max(rows, key=lambda x: x["per_s"])
    return dict(
        name=name,
        nodes=len(engine.nodes),
        build_s=t_build,
        err=err,
        tol=tol_used,
        equal_accuracy=err <= ACCURACY_PU,
        dss=dss,
        dss_fixed=dss_fixed,
        rows=rows,
        best_ratio=best["per_s"] / dss_per_s,
        best_batch=best["batch"],
        surrogate_solves_per_s=best["per_s"],
        opendss_solves_per_s=dss_per_s,
        method="dense" if net.plan.dense is not None else "sweep",
    )


def bench_warm(name, *, n_seq, n_steps, repeats):
    """Consecutive half-hours of the profiles (:func:`jaxvvo.data.synthetic_series`), the
    compiled taps and capacitors held: ``n_seq`` runs of ``n_steps`` half-hours each. OpenDSS
    solves them in order, each from its previous solution (its own warm start, no Y rebuild);
    the surrogate solves the runs side by side (batch ``n_seq``), a ``lax.scan`` over the
    half-hours, each warm-started from the one before, and cold (from no load) for comparison.
    Both at equal accuracy (the loosest tolerance of :data:`TOLERANCES` within 1e-6 pu of
    OpenDSS at 1e-12). Returns per-solve seconds and tolerances."""
    import jax
    import jax.numpy as jnp

    import powerflow as pf
    from jaxvvo.data import synthetic_series
    from jaxvvo.grid.opendss import OpenDSSCase, Scenario
    from jaxvvo.grid.surrogate import powerflow_inputs, powerflow_network

    engine = OpenDSSCase(name, tolerance=1e-12, max_iterations=500)
    net = powerflow_network(engine)
    days = max(3, -(-n_seq * n_steps // 48) + 1)
    data = synthetic_series(engine, days=days)
    s0 = engine.default_scenario()
    rows = np.arange(n_seq * n_steps).reshape(n_seq, n_steps)
    scen = [
        [
            s0._replace(
                load_kw=np.asarray(data.load_kw[r], float),
                load_kvar=np.asarray(data.load_kvar[r], float),
                pv_kw=np.asarray(data.pv_kw[r], float),
            )
            for r in seq
        ]
        for seq in rows
    ]
    flat = [s for seq in scen for s in seq]
    refs = [engine.solve(s).voltages for s in flat]
    base = np.asarray(net.out_base, dtype=float)
    dss = engine.dss
    engine.set_controls(s0.taps, s0.caps)
    dss_best = None
    for tol in TOLERANCES:
        dss.Text.Command(f"Set Tolerance={tol:g}")
        times, err = [], 0.0
        for _ in range(repeats):
            t = 0.0
            for s, ref in zip(flat, refs, strict=True):
                engine.set_injections(s)
                t0 = time.process_time()
                dss.Solution.Solve()
                t += time.process_time() - t0
                v = np.asarray(dss.Circuit.AllBusVolts())
                err = max(err, float(np.max(np.abs(v[0::2] + 1j * v[1::2] - ref) / base)))
            times.append(t / len(flat))
        dss_best = (tol, err, min(times))
        if err <= ACCURACY_PU:
            break
    dss.Text.Command("Set Tolerance=1e-10")

    stacked = Scenario(*(np.stack(c) for c in zip(*flat, strict=True)))
    inj, ctrl = powerflow_inputs(stacked, engine.case)
    # [n_steps, n_seq, ...]: the scan runs over the half-hours, the batch over the runs
    inj, ctrl = jax.tree_util.tree_map(
        lambda a: jnp.swapaxes(a.reshape(n_seq, n_steps, *a.shape[1:]), 0, 1), (inj, ctrl)
    )
    vsolve = jax.vmap(lambda i, c, t, v: pf.solve(net, i, c, tol=t, v0=v), (0, 0, None, 0))

    def run(inj, ctrl, tol, warm):
        v0 = jnp.zeros((n_seq, len(engine.nodes)), jnp.complex128)

        def body(v, x):
            r = vsolve(*x, tol, v)
            return (r.voltages if warm else v), (r.voltages, r.iterations)

        return jax.lax.scan(body, v0, (inj, ctrl))[1]

    out = {"dss": dss_best}
    ref = np.stack(refs).reshape(n_seq, n_steps, -1).swapaxes(0, 1)
    for warm in (True, False):
        f = jax.jit(lambda i, c, t, warm=warm: run(i, c, t, warm))
        for tol in TOLERANCES:
            v, it = jax.block_until_ready(f(inj, ctrl, tol))
            err = float(np.max(np.abs(np.asarray(v) - ref) / base))
            if err <= ACCURACY_PU:
                break
        ts = []
        for _ in range(repeats):
            t0 = time.process_time()
            jax.block_until_ready(f(inj, ctrl, tol))
            ts.append(time.process_time() - t0)
        out["warm" if warm else "cold"] = (tol, err, min(ts) / len(flat), float(np.mean(it)))
    return out


def report_warm(name, w) -> None:
    d = w["dss"]
    print(
        f"  consecutive half-hours, compiled taps/caps: OpenDSS warm Tolerance={d[0]:g} (max err "
        f"{d[1]:.1e} pu) {d[2] * 1e3:.3f} ms/solve"
    )
    for k in ("warm", "cold"):
        tol, err, sec, it = w[k]
        print(
            f"    surrogate {k}: tol={tol:g} (max err {err:.1e} pu) {sec * 1e6:.2f} us/solve, "
            f"{it:.1f} iterations, {d[2] / sec:.2f}x OpenDSS warm"
        )


def report(res) -> None:
    d, df = res["dss"], res["dss_fixed"]
    print(
        f"\n{res['name']} ({res['nodes']} nodes, {res['method']} kernel, build "
        f"{res['build_s']:.1f} s, load {_load()})"
    )
    print(
        f"  OpenDSS, random taps/caps: Tolerance={d[0]:g} (max err {d[1]:.1e} pu): "
        f"{d[2] * 1e3:.3f} ms/solve, {d[3] * 1e3:.3f} ms with setting the scenario"
    )
    print(
        f"  OpenDSS, compiled taps/caps: Tolerance={df[0]:g} (max err {df[1]:.1e} pu): "
        f"{df[2] * 1e3:.3f} ms/solve, {df[3] * 1e3:.3f} ms with setting the scenario"
    )
    print(f"  surrogate tol={res['tol']:g}: max err {res['err']:.1e} pu")
    if not res["equal_accuracy"]:
        print(
            f"  (no surrogate tolerance reaches {ACCURACY_PU:g} pu in this precision: the "
            "ratios below are not at equal accuracy)"
        )
    head = (
        f"  {'batch':>6} {'us/solve':>10} {'solves/s':>10} {'x solve':>8} {'x set+solve':>11}"
        f" {'x fixed':>8} {'iters':>6} {'peak MB':>8} {'compile s':>9}"
    )
    print(head)
    for r in res["rows"]:
        ratio = r["per_s"] * d[2]
        peak = f"{r['peak_mb']:8.1f}" if r["peak_mb"] is not None else f"{'n/a':>8}"
        print(
            f"  {r['batch']:>6} {r['us']:>10.2f} {r['per_s']:>10.0f} {ratio:>8.2f}"
            f" {r['per_s'] * d[3]:>11.2f} {r['per_s'] * df[2]:>8.2f} {r['iters']:>6.1f}"
            f" {peak} {r['compile_s']:>9.1f}" + ("" if r["conv"] else "  (not converged)")
        )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="a run under two minutes")
    p.add_argument("--json", action="store_true", help="end with one JSON line")
    p.add_argument("--feeders", default="ieee13,ieee123,ieee8500")
    p.add_argument(
        "--tol",
        type=float,
        default=0.0,
        help="surrogate tolerance (pu); default: the loosest giving <= 1e-6 pu",
    )
    p.add_argument(
        "--float32",
        action="store_true",
        help="the surrogate in float32 (still held to 1e-6 pu against OpenDSS)",
    )
    args = p.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)  # a program, not library code
    plan = {
        "ieee13": ([1, 64, 256, 1024, 4096], 200),
        "ieee123": ([1, 16, 64, 256, 1024], 200),
        "ieee8500": ([1, 16, 64, 256, 1024], 40),
    }
    quick = {"ieee13": ([64, 1024], 50), "ieee123": ([64, 256], 40), "ieee8500": ([16], 8)}
    print(
        f"powerflow benchmark: one core (affinity {sorted(os.sched_getaffinity(0))}), "
        f"load average {_load()}, jax {jax.__version__}"
    )
    out = {}
    for name in args.feeders.split(","):
        batches, n = (quick if args.quick else plan).get(name, ([1, 64, 256], 50))
        res = bench_feeder(
            name,
            batches=batches,
            n_dss=n,
            tol=args.tol,
            repeats=2 if args.quick else 3,
            quick=args.quick,
            float32=args.float32,
        )
        report(res)
        n_seq, n_steps = (16, 4) if args.quick else (64, 12)
        if name == "ieee8500":
            n_seq, n_steps = (4, 4) if args.quick else (16, 6)
        warm = bench_warm(name, n_seq=n_seq, n_steps=n_steps, repeats=2 if args.quick else 3)
        report_warm(name, warm)
        res["warm_ratio"] = warm["dss"][2] / warm["warm"][2]
        out[name] = {
            k: res[k]
            for k in (
                "best_ratio",
                "best_batch",
                "surrogate_solves_per_s",
                "opendss_solves_per_s",
                "equal_accuracy",
                "warm_ratio",
            )
        }
    print(
        f"\nload average at the end {_load()}; x solve: ratio to OpenDSS's Solution.Solve at "
        "equal accuracy on the same random scenarios; x set+solve: to setting the scenario "
        "and solving; x fixed: to OpenDSS with the compiled taps and capacitors (no Y rebuild)"
    )
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
