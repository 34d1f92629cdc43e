"""Seeds sharded over host devices and processes (agents.sharding, fit's ``devices``): the same
run as the unsharded path, resumable on another device count, and under jax.distributed.

JAX's device count and distributed runtime are fixed when its backend starts, so the runs happen
in fresh processes (tests/sharding_worker.py) with their own host devices.
"""

import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from tolerances import SHARDED_SEEDS_ATOL

from agents.sharding import seed_mesh
from jaxvvo.cli import build_parser
from jaxvvo.cli.scaling_options import configure_scaling

WORKER = Path(__file__).with_name("sharding_worker.py")


def _env():
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)  # the worker's own host device count, not the caller's
    env["PYTHONPATH"] = os.pathsep.join([str(WORKER.parents[1]), env.get("PYTHONPATH", "")])
    return env


def _worker(*args, timeout=240):
    proc = subprocess.run(
        [sys.executable, str(WORKER), *map(str, args)],
        capture_output=True, text=True, timeout=timeout, env=_env(),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def _start(args) -> subprocess.Popen:
    command = [sys.executable, str(WORKER), *map(str, args)]
    out = subprocess.PIPE
    return subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, text=True, env=_env())


def _runs(path) -> dict:
    """The suite's results as ``{config: {name: array}}`` and its error text."""
    out: dict = {}
    with np.load(path) as data:
        for key in data.files:
            if "/" in key:
                config, name = key.split("/", 1)
                out.setdefault(config, {})[name] = data[key]
        out["error"] = str(data["error"])
    return out


def _close(a: dict, b: dict, atol: float, *, prefix: str = "") -> None:
    names = [k for k in a if k.startswith(prefix)]
    assert names and sorted(names) == sorted(k for k in b if k.startswith(prefix))
    for k in names:
        if a[k].dtype.kind == "f":
            np.testing.assert_allclose(a[k], b[k], rtol=0, atol=atol, err_msg=k)
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _suite(tmp_path, case: str, timeout: float = 240) -> dict:
    _worker(
        "--host-devices", 2, "--suite", case, "--out", tmp_path, "--result", tmp_path / "r.npz",
        timeout=timeout,
    )  # fmt: skip
    return _runs(tmp_path / "r.npz")


def _check_suite(runs: dict, n_steps: int) -> None:
    whole = runs["whole"]
    assert whole["log_reward"].shape == (4, n_steps)
    assert not np.array_equal(whole["log_reward"][0], whole["log_reward"][1])  # seeds differ
    # the same seeds on 2 devices: the unsharded run's parameters and logs
    _close(runs["d2"], whole, SHARDED_SEEDS_ATOL)
    # killed after one chunk on 2 devices, resumed on 1 (and the other way round): the
    # uninterrupted run; the first chunk as the 2-device run computed it, exactly
    _close(runs["d2_to_d1"], whole, SHARDED_SEEDS_ATOL)
    _close(runs["d1_to_d2"], whole, SHARDED_SEEDS_ATOL)
    half = runs["d2_first"]["log_reward"].shape[1]
    np.testing.assert_array_equal(runs["d2_to_d1"]["log_reward"][:, :half],
                                  runs["d2"]["log_reward"][:, :half])  # fmt: skip
    assert "3 seeds do not split evenly over 2 devices" in runs["error"], runs["error"]


def test_sharded_runs_equal_the_unsharded_run_and_resume_on_another_device_count(tmp_path):
    _check_suite(_suite(tmp_path, "probe"), n_steps=120)


@pytest.mark.slow
def test_robust_ddpg_on_13_bus_sharded_and_resumed_on_another_device_count(tmp_path):
    _check_suite(_suite(tmp_path, "ieee13", timeout=1800), n_steps=8)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_on_the_loopback_address_give_the_one_process_run(tmp_path):
    """Two processes under jax.distributed (Gloo collectives), one host device each, 2 of the 4
    seeds on each: the run folder and results of one process on one device."""
    coordinator = f"127.0.0.1:{_free_port()}"
    two = ["--devices", 1, "--out", tmp_path / "two", "--coordinator", coordinator,
           "--num-processes", 2]  # fmt: skip
    commands = [
        [*two, "--process-id", 0, "--result", tmp_path / "two.npz"],
        [*two, "--process-id", 1],
        ["--out", tmp_path / "one", "--result", tmp_path / "one.npz"],  # the one-process run
    ]
    procs = [_start(c) for c in commands]
    try:
        outputs = [p.communicate(timeout=240)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, text in zip(procs, outputs, strict=True):
        assert p.returncode == 0, text
    assert all("devices 2 processes 2" in text for text in outputs[:2]), outputs
    two, one = _runs_flat(tmp_path / "two.npz"), _runs_flat(tmp_path / "one.npz")
    _close(two, one, SHARDED_SEEDS_ATOL)
    # one writer: the folder as one process writes it
    names = sorted(p.name for p in (tmp_path / "two").rglob("*") if p.is_file())
    assert names == sorted(p.name for p in (tmp_path / "one").rglob("*") if p.is_file())
    assert not [n for n in names if n.endswith(".tmp")]


def _runs_flat(path) -> dict:
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def test_asking_for_more_devices_than_there_are_names_the_setting():
    n = jax.local_device_count() + 1
    with pytest.raises(ValueError, match="xla_force_host_platform_device_count"):
        seed_mesh(n)


_CLI = """
import sys, jax
import jaxvvo.cli.train as tc
from jaxvvo.cli import main
def train_run(case, **kw):
    print("local devices", jax.local_device_count(), "asked", kw["devices"], "seeds", kw["seeds"])
    return {}
tc.train_run = train_run
sys.exit(main(sys.argv[1:]))
"""


def test_train_devices_option_makes_the_host_devices_before_jax_starts(tmp_path):
    """``jaxvvo train --devices 2``: two host devices in a fresh process (importing the command
    modules must not start JAX), and the count passed on to training."""
    args = ["train", "ieee13", "--out", str(tmp_path), "--devices", "2", "--seeds", "4"]
    proc = subprocess.run(
        [sys.executable, "-c", _CLI, *args], capture_output=True, text=True, env=_env(), timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert "local devices 2 asked 2 seeds 4" in proc.stdout


def test_a_process_id_without_a_coordinator_is_refused():
    args = build_parser().parse_args(["train", "ieee13", "--out", "x", "--process-id", "1"])
    with pytest.raises(ValueError, match="--num-processes and --process-id need --coordinator"):
        configure_scaling(args)
