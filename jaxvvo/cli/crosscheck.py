"""``jaxvvo crosscheck CASE``: the JAX power flow against OpenDSS on random scenarios.

Draws ``N`` scenarios (:func:`jaxvvo.grid.crosscheck.random_scenarios`), solves them with the
surrogate and with OpenDSS and prints the worst voltage, angle and loss errors. Exit status 1
when an error is above :data:`jaxvvo.grid.crosscheck.TOLERANCES` or the surrogate fails to
converge where OpenDSS converged; with ``--json`` the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json

import jax

from jaxvvo.cli import add_command
from jaxvvo.grid.crosscheck import crosscheck

__all__ = ["register"]


def _run(args: argparse.Namespace) -> int:
    if args.scenarios < 1:
        raise ValueError("--scenarios must be at least 1")
    jax.config.update("jax_enable_x64", True)  # a program entry point: float64 checks need it
    s = crosscheck(
        args.case,
        scenarios=args.scenarios,
        seed=args.seed,
        dtype="float32" if args.float32 else "float64",
        progress=not args.json,
    )
    print(f"crosscheck {s['case']} ({s['feeder']}), {s['scenarios']} scenarios, {s['dtype']}")
    print(f"  max |dV|          {s['max_dv_pu']:.3e} pu   (tolerance {s['tolerance_pu']:g})")
    print(f"  max angle error   {s['max_angle_err_deg']:.3e} deg")
    print(
        f"  max loss error    {s['max_loss_err_kw']:.3e} kW, relative {s['max_loss_rel_err']:.3e}"
        f"   (tolerance {s['tolerance_loss_rel']:g})"
    )
    print(
        f"  iterations        {s['iterations_mean']:.1f} mean, {s['iterations_max']} max"
        f" (OpenDSS {s['opendss_iterations_mean']:.1f})"
    )
    print(
        f"  converged         {s['converged_frac']:.3f} (OpenDSS {s['opendss_converged_frac']:.3f},"
        f" missed {s['missed']})"
    )
    print(f"  result            {'PASS' if s['passed'] else 'FAIL'}")
    if args.json:
        print(json.dumps(s))
    return 0 if s["passed"] else 1


def register(sub) -> None:
    p = add_command(sub, "crosscheck")
    p.add_argument("case", help="case or feeder name (ieee13, ieee123, ieee8500) or a .dss path")
    p.add_argument("--scenarios", type=int, default=20, help="random scenarios (default 20)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--json", action="store_true", help="end with one JSON line")
    p.add_argument("--float32", action="store_true", help="solve in float32 (tolerance 1e-5 pu)")
    p.set_defaults(func=_run)
