"""The command line's options for devices and processes: ``--devices``, and one run over several
processes under :func:`jax.distributed.initialize` (``--coordinator``, ``--num-processes``,
``--process-id``, or ``--distributed`` where JAX detects them: SLURM, Open MPI,
``JAX_COORDINATOR_ADDRESS``).

JAX fixes its device count and its processes when its backend starts, so a command applies
these (:func:`configure_scaling`) first, before it builds anything; the command modules import
JAX without starting it.
"""

from __future__ import annotations

import argparse

from agents.sharding import configure_devices

__all__ = ["add_scaling_arguments", "configure_scaling"]


def add_scaling_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``--devices``, ``--coordinator``, ``--num-processes``, ``--process-id`` and
    ``--distributed`` to ``p``."""
    g = p.add_argument_group("devices and processes (docs/scaling.md)")
    g.add_argument(
        "--devices",
        type=int,
        metavar="D",
        help="split the seeds over D devices of each process (on a CPU: D host devices; the "
        "seed count must be a multiple of D x processes); default: one device, unsharded",
    )
    g.add_argument(
        "--coordinator", metavar="HOST:PORT", help="process 0's address: one run over processes"
    )
    g.add_argument("--num-processes", type=int, metavar="P", help="processes of the run")
    g.add_argument("--process-id", type=int, metavar="I", help="this process, 0 to P - 1")
    g.add_argument(
        "--distributed",
        action="store_true",
        help="join a jax.distributed run whose settings JAX detects (SLURM, Open MPI, "
        "JAX_COORDINATOR_ADDRESS)",
    )


def configure_scaling(args: argparse.Namespace) -> None:
    """Apply the options (:func:`agents.sharding.configure_devices`); call it before JAX starts.

    Raises:
      ValueError: ``--process-id`` or ``--num-processes`` without ``--coordinator`` or
        ``--distributed`` (JAX could not place the process).
    """
    explicit = args.num_processes is not None or args.process_id is not None
    if explicit and args.coordinator is None and not args.distributed:
        raise ValueError(
            "--num-processes and --process-id need --coordinator HOST:PORT (process 0's "
            "address), or --distributed where JAX detects the run (SLURM, Open MPI)"
        )
    configure_devices(
        devices=args.devices,
        coordinator=args.coordinator,
        num_processes=args.num_processes,
        process_id=args.process_id,
        distributed=args.distributed,
    )
