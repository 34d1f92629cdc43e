"""``jaxvvo paper CASE --out DIR``: every method of the paper and ours on one case, one report.

The methods (``--methods``; default :data:`DEFAULT_METHODS`) are the case's own controllers,
the MICP planned on the forecasts and its oracle planned on the actual values, and the learners
(any name of ``jaxvvo train --algo``) with Table II's hyperparameters for the case, the same
sample budget, the same data and the same test half-hours; each is a set of jobs
(:mod:`jaxvvo.cli.paper_methods`) that writes ``DIR/<method>/``. ``--jobs J`` runs up to ``J``
jobs at once, each in its own process (a learner's training keeps about one core busy); every
job's output goes to ``DIR/logs/<job>.log``. A job whose files are complete is not run again,
and a learner cut off in training resumes from its last checkpoint, so running the same command
again finishes an interrupted run; ``DIR/plan.json`` holds the run's options, and a second call
with other options is refused.

At the end (:mod:`jaxvvo.cli.paper_report`) ``DIR/report.md`` holds Tables III-VI beside the
paper's numbers, the MICP's subset with its 95 % interval, the VVR floor and a provenance stamp,
``DIR/figures/`` the figures (Figs. 7-8 intervals, 9/12/13 training, 10 voltages, 11 actions),
``DIR/summary.json`` the summary, which ``--json`` also prints as the last line.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime as dt
import json
import multiprocessing
import os
import platform
import subprocess
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import NamedTuple

from tqdm import tqdm

from jaxvvo.cli import add_command, paper_methods
from jaxvvo.cli.data_options import (
    add_data_arguments,
    add_load_arguments,
    data_options,
    load_options,
)
from jaxvvo.cli.paper_methods import BASELINES, PaperPlan

__all__ = [
    "DEFAULT_METHODS",
    "Job",
    "check_methods",
    "check_plan",
    "paper_jobs",
    "register",
    "run_jobs",
    "run_paper",
]

#: The methods of the paper, in its order, then this project's robust configuration.
DEFAULT_METHODS = (
    "controllers", "micp", "micp_oracle", "dqn", "sac", "ddpg", "robust_ddpg",
    "robust_ddpg_minmax",
)  # fmt: skip
#: Feeders of at most this many nodes are "small": 8 seeds, the MICP on every test half-hour.
SMALL_NODES = 100
#: The MICP's half-hours on a larger feeder (evenly spread over the test sweep).
MICP_ROWS = 192


class Job(NamedTuple):
    """One job: ``fn`` of :mod:`jaxvvo.cli.paper_methods` called with the plan and ``kwargs``,
    after the jobs named in ``after``; ``weight`` orders ready jobs (heaviest first)."""

    name: str
    fn: str
    kwargs: dict
    after: tuple[str, ...] = ()
    weight: float = 1.0


def check_methods(methods) -> None:
    """Raise a ValueError naming unknown methods, or the MICP's missing solvers."""
    from agents import ALL_ALGORITHMS

    unknown = [m for m in methods if m not in BASELINES and m not in ALL_ALGORITHMS]
    if unknown:
        raise ValueError(
            f"unknown method(s) {unknown}: choose from {list(BASELINES)} and the learners "
            f"{list(ALL_ALGORITHMS)}"
        )
    if {"micp", "micp_oracle"} & set(methods):
        from jaxvvo.cli.micp import require_solvers

        require_solvers()


def paper_jobs(plan: PaperPlan, methods, n_micp_rows: int, *, floor: bool = True) -> list[Job]:
    """The jobs of ``methods`` under ``plan``."""
    check_methods(methods)
    jobs: list[Job] = []
    learners = [m for m in methods if m not in BASELINES]
    if learners:
        jobs.append(Job("history", "run_history", {}, weight=50.0))
    for m in learners:
        heavy = 3.0 if "minmax" in m else 1.0
        jobs.append(Job(m, "run_learner", {"method": m}, ("history",), 100.0 * heavy))
        jobs.append(Job(f"{m}:attack", "run_attack", {"method": m}, (m,), 10.0))
    if "controllers" in methods:
        jobs.append(Job("controllers", "run_controllers", {}, weight=20.0))
    parts = paper_methods.micp_parts(plan, n_micp_rows)
    for m in ("micp", "micp_oracle"):
        if m not in methods:
            continue
        names = tuple(f"{m}:{k}" for k in range(parts))
        for k, name in enumerate(names):
            jobs.append(Job(name, "run_micp_part", {"method": m, "part": k}, weight=30.0))
        jobs.append(Job(m, "finish_micp", {"method": m, "parts": parts}, names, 5.0))
    if floor:
        jobs.append(Job("floor", "run_floor", {}, weight=40.0))
    return jobs


def _call(fn: str, plan: dict, kwargs: dict, log: str) -> dict:
    """Run one job (in a worker process or inline), its output appended to ``log``."""
    Path(log).parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        print(f"--- {dt.datetime.now().isoformat(timespec='seconds')} {fn} {kwargs}", flush=True)
        result = getattr(paper_methods, fn)(PaperPlan(**plan), **kwargs)
        print(f"--- done: {result}", flush=True)
        return result


def run_jobs(plan: PaperPlan, jobs: list[Job], *, at_once: int = 1, progress: bool = True) -> dict:
    """Run ``jobs`` in dependency order, up to ``at_once`` in worker processes (``1``: in this
    process, one after another); returns ``{name: error}`` of the jobs that failed (and of
    those that waited on them)."""
    done: set[str] = set()
    failed: dict[str, str] = {}
    pending = sorted(jobs, key=lambda j: -j.weight)
    logs = Path(plan.out) / "logs"
    bar = tqdm(total=len(jobs), desc=f"paper {Path(plan.out).name}", disable=not progress)

    def ready():
        for j in list(pending):
            if any(a in failed for a in j.after):
                pending.remove(j)
                failed[j.name] = f"not run: {', '.join(a for a in j.after if a in failed)} failed"
                bar.update(1)
        return [j for j in pending if all(a in done for a in j.after)]

    def log_of(j: Job) -> str:
        return str(logs / f"{j.name.replace(':', '_')}.log")

    if at_once <= 1:
        while now := ready():
            j = now[0]
            pending.remove(j)
            bar.set_postfix_str(j.name)
            try:
                _call(j.fn, plan.as_dict(), j.kwargs, log_of(j))
                done.add(j.name)
            except Exception as err:
                failed[j.name] = f"{type(err).__name__}: {err} (log: {log_of(j)})"
            bar.update(1)
        bar.close()
        return failed
    ctx = multiprocessing.get_context("spawn")  # a fresh JAX per job, no forked threads
    with ProcessPoolExecutor(max_workers=at_once, mp_context=ctx) as pool:
        running = {}
        while True:
            for j in ready()[: at_once - len(running)]:
                pending.remove(j)
                running[pool.submit(_call, j.fn, plan.as_dict(), j.kwargs, log_of(j))] = j
            bar.set_postfix_str(", ".join(sorted(j.name for j in running.values())))
            if not running:
                break
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                j = running.pop(fut)
                err = fut.exception()
                if err is None:
                    done.add(j.name)
                else:
                    failed[j.name] = f"{type(err).__name__}: {err} (log: {log_of(j)})"
                bar.update(1)
    bar.close()
    return failed


def _commit() -> str:
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               check=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        from jaxvvo import __version__

        return f"jaxvvo {__version__} (not a git checkout)"
    return head + ("+local changes" if dirty else "")


def _machine() -> str:
    name = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    mem = ""
    with contextlib.suppress(OSError, ValueError, IndexError):
        kb = int(Path("/proc/meminfo").read_text().split("\n")[0].split()[1])
        mem = f", {kb / 2**20:.0f} GiB"
    return f"{name}, {os.cpu_count()} cores{mem}, {platform.system()}"


def _plan(args, engine, n_sweep: int) -> PaperPlan:
    small = len(engine.nodes) <= SMALL_NODES
    quick = args.quick
    seeds = args.seeds or (2 if quick else 8 if small else 4)
    steps = args.steps or (1000 if quick else 19354)
    spread = max(1, n_sweep // (48 if quick else MICP_ROWS))
    micp_every = args.micp_every or (1 if small and not quick else spread)
    attack_every = args.attack_every or (32 if small and not quick else spread)
    return PaperPlan(
        case=args.case, out=str(Path(args.out).absolute()), seeds=seeds, steps=steps,
        seed=args.seed, chunk=args.chunk,
        loads=load_options(args).as_dict(),
        train_forecasts=args.train_forecasts, data=data_options(args), micp_every=micp_every,
        micp_time_limit=args.micp_time_limit, micp_corrections=args.micp_corrections,
        attack_every=attack_every,
        attack_steps=args.attack_steps, attack_restarts=args.attack_restarts,
        attack_shrink=args.attack_shrink,
    )  # fmt: skip


def check_plan(out: Path, plan: PaperPlan) -> None:
    """Write ``out/plan.json``, or, where the folder holds one, raise a ValueError naming every
    option that differs from ``plan``."""
    path = out / "plan.json"
    if not path.exists():
        paper_methods.write_json(path, plan.as_dict())
        return
    # a field a plan.json lacks (written before the field existed) had its default
    defaults = {f.name: f.default for f in dataclasses.fields(PaperPlan)
                if f.default is not dataclasses.MISSING}  # fmt: skip
    old = defaults | json.loads(path.read_text())
    diff = {k: (old.get(k), v) for k, v in plan.as_dict().items() if old.get(k) != v}
    if diff:
        said = ", ".join(f"{k}: {a!r} there, {b!r} now" for k, (a, b) in diff.items())
        raise ValueError(f"{out}/plan.json holds a run with other options ({said}); run with "
                         "the same options to resume it, or choose another --out")  # fmt: skip


def run_paper(args) -> dict:
    """The command's work (see the module docstring); returns the JSON summary."""
    from jaxvvo.cli.paper_figures import paper_figures
    from jaxvvo.cli.paper_report import collect, write_report

    methods = list(dict.fromkeys(args.methods or DEFAULT_METHODS))
    for name, value in (("--jobs", args.jobs), ("--micp-every", args.micp_every),
                        ("--attack-every", args.attack_every), ("--seeds", args.seeds),
                        ("--steps", args.steps)):  # fmt: skip
        if value is not None and value < 1:
            raise ValueError(f"{name} must be >= 1, not {value}")
    check_methods(methods)
    started = time.perf_counter()
    out = Path(args.out)
    probe = PaperPlan(**{**_plan_defaults(args), "out": str(out.absolute())})
    engine, data, sweep = paper_methods.case_series(probe, progress=not args.quiet)
    plan = _plan(args, engine, len(sweep))
    check_plan(out, plan)
    n_micp = len(paper_methods.micp_rows(plan, sweep))
    jobs = paper_jobs(plan, methods, n_micp, floor=not args.no_floor)
    failed = run_jobs(plan, jobs, at_once=args.jobs, progress=not args.quiet)
    seconds = time.perf_counter() - started
    history = _invocations(out, seconds)
    n_mon = int(sum(engine.monitored))
    floor_path = out / "floor.json"
    floor = json.loads(floor_path.read_text()) if floor_path.exists() else None
    result = collect(out, methods, n_mon, floor=floor, case=engine.case.name)
    report = Path(args.report or out)
    figures = paper_figures(plan, engine, data, sweep, result, folder=report / "figures")
    provenance = {
        "command": _command(args),
        "date": dt.date.today().isoformat(), "commit": _commit(), "machine": _machine(),
        "wall_minutes": sum(h["seconds"] for h in history) / 60, "invocations": len(history),
        "test_steps": len(sweep), "seeds": plan.seeds, "steps": plan.steps,
        "micp_every": plan.micp_every, "jobs": args.jobs, "out": str(out),
        "attack": {"every": plan.attack_every, "steps": plan.attack_steps,
                   "restarts": plan.attack_restarts, "shrink": plan.attack_shrink},
    }  # fmt: skip
    result["provenance"] = provenance
    result["failed"] = failed
    write_report(report / "report.md", result, provenance=provenance,
                 figures=[str(Path(f).relative_to(report)) for f in figures])  # fmt: skip
    paper_methods.write_json(report / "summary.json", result)
    result["report"] = str(report / "report.md")
    return result


def _command(args) -> str:
    """The command line as a user would type it again (the options given)."""
    words = ["jaxvvo paper", args.case, "--out", args.out]
    for flag in ("seeds", "steps", "micp_every", "attack_every"):
        if getattr(args, flag) is not None:
            words += [f"--{flag.replace('_', '-')}", str(getattr(args, flag))]
    if args.methods:
        words += ["--methods", *args.methods]
    words += ["--quick"] if args.quick else []
    return " ".join([*words, "--jobs", str(args.jobs)])


def _plan_defaults(args) -> dict:
    """A plan good enough to build the case series (the data options only)."""
    return dict(case=args.case, out="", seeds=1, steps=1, seed=0, chunk=1,
                loads=load_options(args).as_dict(),
                train_forecasts=args.train_forecasts, data=data_options(args), micp_every=1,
                micp_time_limit=1.0, attack_every=1, attack_steps=1, attack_restarts=1,
                attack_shrink=1.0)  # fmt: skip


def _invocations(out: Path, seconds: float) -> list[dict]:
    path = out / "invocations.json"
    history = json.loads(path.read_text()) if path.exists() else []
    history.append({"date": dt.datetime.now().isoformat(timespec="seconds"),
                    "seconds": seconds, "commit": _commit()})  # fmt: skip
    paper_methods.write_json(path, history)
    return history


def _run(args: argparse.Namespace) -> int:
    result = run_paper(args)
    if not args.quiet:
        print(Path(result["report"]).read_text())
    for name, err in result["failed"].items():
        print(f"jaxvvo paper: job {name} failed: {err}", file=sys.stderr)
    if args.json:
        keep = ("case", "methods", "floor_vvr_pct", "subset_steps", "failed")
        print(json.dumps({k: result[k] for k in keep}, default=float))
    return 1 if result["failed"] else 0


def register(sub) -> None:
    p = add_command(sub, "paper")
    p.add_argument("case", help="case or feeder name (ieee13, ieee123, ieee8500) or a .dss path")
    p.add_argument("--out", required=True, help="results folder (resumed when it holds a run)")
    p.add_argument("--methods", nargs="+", metavar="NAME",
                   help=f"methods to run (default: {' '.join(DEFAULT_METHODS)}); any learner "
                   "of `jaxvvo train --algo`")  # fmt: skip
    p.add_argument("--seeds", type=int, help="learners' seeds (default 8 on feeders of at most "
                   f"{SMALL_NODES} nodes, else 4; --quick 2)")  # fmt: skip
    p.add_argument("--steps", type=int, help="training samples (default 19354, the paper's; "
                   "--quick 1000)")  # fmt: skip
    p.add_argument("--quick", action="store_true", help="a small configuration: 2 seeds, 1000 "
                   "samples, the MICP and the attack on 48 half-hours")  # fmt: skip
    p.add_argument(
        "--jobs",
        type=int,
        default=max(1, os.cpu_count() or 1),
        help="jobs at once, each its own process (default: the cores)",
    )
    p.add_argument("--seed", type=int, default=0, help="master seed (default 0)")
    p.add_argument("--chunk", type=int, default=1000, help="training steps per checkpoint")
    p.add_argument(
        "--micp-every",
        type=int,
        help="the MICP on every N-th test half-hour "
        f"(default 1 on small feeders, else about {MICP_ROWS} half-hours)",
    )
    p.add_argument(
        "--micp-time-limit",
        type=float,
        default=10.0,
        help="seconds of local search per MICP step (default 10)",
    )
    p.add_argument(
        "--micp-corrections",
        type=int,
        default=1,
        help="exact-power-flow voltage corrections per MICP step (default 1; 0 on the largest "
        "feeders, as `jaxvvo micp --corrections`)",
    )
    p.add_argument(
        "--attack-every",
        type=int,
        help="attack every N-th test half-hour "
        "(default 32 on small feeders, else the MICP's half-hours)",
    )
    p.add_argument("--attack-steps", type=int, default=10, help="attack pgd steps (default 10)")
    p.add_argument(
        "--attack-restarts", type=int, default=2, help="attack random starts (default 2)"
    )
    p.add_argument(
        "--attack-shrink",
        type=float,
        default=1.0,
        help="the uncertainty set's budget in (0, 1] (default 1: the EnbPI box)",
    )
    p.add_argument(
        "--report",
        metavar="DIR",
        help="folder of report.md, summary.json and "
        "figures/ (default: --out), e.g. to publish them without the run folders",
    )
    p.add_argument("--no-floor", action="store_true", help="skip the VVR floor's search")
    add_load_arguments(p)
    add_data_arguments(p)
    p.add_argument("--json", action="store_true", help="end with one JSON line (the summary)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no report printed")
    p.set_defaults(func=_run)
