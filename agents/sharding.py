"""Seeds sharded over devices and processes with JAX's own runtime: a one-axis ``Mesh`` and
``shard_map``.

A run's seeds are independent: nothing in a training step mixes two seeds. So the seeds axis
(``S``, the leading axis of keys, training states and logs) is split over a one-dimensional
:class:`jax.sharding.Mesh` named ``"seeds"``, and each device runs the same vmapped step on its
own ``S / D`` seeds under :func:`jax.shard_map`: no collective inside a step, and on every
device exactly the program of the unsharded path (:func:`agents.run.vmapped_trainer`) at a
smaller batch. The environment's parameters and the historical transitions are replicated.

Devices come from JAX: the local accelerators, or, on a CPU, host devices made by
``jax_num_cpu_devices`` (or ``XLA_FLAGS=--xla_force_host_platform_device_count``), which must be
set before JAX starts its backend; :func:`configure_devices` does that for the command line,
and nothing here changes a setting at import. Under :func:`jax.distributed.initialize` the mesh
spans the chosen devices of every process (processes on one machine or hosts of a cluster), and
each process holds its own seeds' shard: :func:`gather` brings the whole state to every process
(an all-gather, Gloo's on CPUs) so that process 0, the one writer (:func:`is_writer`), can
checkpoint it. A checkpoint holds whole ``[S, ...]`` arrays, so a run resumes on any device or
process count that divides ``S`` (:func:`shard_seeds` places the restored arrays on the new mesh).
"""

from __future__ import annotations

import functools

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

__all__ = [
    "SEED_AXIS",
    "barrier",
    "check_seeds",
    "configure_devices",
    "gather",
    "is_writer",
    "replicate",
    "seed_mesh",
    "shard_seeds",
    "sharded_trainer",
]

#: The name of the mesh axis that the seeds are split over.
SEED_AXIS = "seeds"


def configure_devices(
    *,
    devices: int | None = None,
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    distributed: bool = False,
) -> None:
    """Prepare JAX for ``devices`` local devices and, where asked, several processes.

    Call it before anything starts JAX's backend (the first array or jit): it sets
    ``jax_num_cpu_devices`` to ``devices`` (the CPU's host devices; an accelerator's devices are
    what the machine has) and, with ``coordinator`` (``HOST:PORT`` of process 0), or
    ``distributed`` (JAX detects the rest: SLURM, Open MPI, ``JAX_COORDINATOR_ADDRESS``), calls
    :func:`jax.distributed.initialize`. CPU collectives across processes are Gloo's: the
    installed JAX's default, set here only where a JAX without that default has none.

    Raises:
      ValueError: ``devices`` below 1.
      RuntimeError: the backend has already started (naming what to do instead).
    """
    if devices is not None and devices < 1:
        raise ValueError(f"--devices must be >= 1, got {devices}")
    multi = distributed or coordinator is not None or num_processes is not None
    try:
        if devices is not None and devices > 1:
            jax.config.update("jax_num_cpu_devices", int(devices))
        if multi and jax.config.jax_cpu_collectives_implementation is None:
            jax.config.update("jax_cpu_collectives_implementation", "gloo")
    except RuntimeError as err:
        raise RuntimeError(
            f"{err}; or start the program with "
            f"XLA_FLAGS=--xla_force_host_platform_device_count={devices}"
        ) from err
    if multi:
        jax.distributed.initialize(
            coordinator_address=coordinator, num_processes=num_processes, process_id=process_id
        )


def seed_mesh(devices: int | None = None) -> Mesh:
    """A one-axis mesh (``"seeds"``) over ``devices`` devices of every process (all of each
    process's devices where ``None``): ``devices x processes`` devices in all.

    Raises:
      ValueError: a process has fewer devices than asked (naming how to get host devices).
    """
    local = jax.local_device_count()
    per = local if devices is None else int(devices)
    if per < 1:
        raise ValueError(f"devices must be >= 1, got {per}")
    if per > local:
        platform = jax.local_devices()[0].platform
        hint = (
            f" (on a CPU, set jax.config.update('jax_num_cpu_devices', {per}) or "
            f"XLA_FLAGS=--xla_force_host_platform_device_count={per} before JAX starts; "
            f"`jaxvvo train --devices {per}` does it)"
            if platform == "cpu"
            else ""
        )
        raise ValueError(f"{per} devices asked, but this process has {local} {platform}{hint}")
    chosen = []
    for p in range(jax.process_count()):
        mine = sorted((d for d in jax.devices() if d.process_index == p), key=lambda d: d.id)
        chosen.extend(mine[:per])
    return Mesh(np.array(chosen), (SEED_AXIS,))


def check_seeds(n_seeds: int, mesh: Mesh) -> None:
    """Raise ``ValueError`` unless ``n_seeds`` splits evenly over the mesh's devices."""
    n = mesh.devices.size
    if n_seeds % n:
        procs = jax.process_count()
        where = f"{n} devices" if procs == 1 else f"{n} devices ({procs} processes)"
        raise ValueError(
            f"{n_seeds} seeds do not split evenly over {where}: choose a seed count that is a "
            f"multiple of {n}, or fewer devices"
        )


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _place(tree, sharding):
    """Every array leaf of ``tree`` (the same values on every process) as a global array laid
    out by ``sharding``; under several processes each copies in only its own devices' shards.
    Python scalars stay as they are (jit takes them as replicated, weakly typed constants)."""
    if jax.process_count() == 1:
        return jax.device_put(tree, sharding)

    def one(x):
        if not isinstance(x, (jax.Array, np.ndarray, np.generic)):
            return x
        if _is_key(x):
            impl = jax.random.key_impl(x)
            return jax.random.wrap_key_data(one(jax.random.key_data(x)), impl=impl)
        host = np.asarray(x)
        return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])

    return jax.tree_util.tree_map(one, tree)


def shard_seeds(tree, mesh: Mesh):
    """``tree``'s leaves (``[S, ...]``, the same on every process) split over the mesh on their
    leading axis."""
    return _place(tree, NamedSharding(mesh, P(SEED_AXIS)))


def replicate(tree, mesh: Mesh):
    """``tree``'s leaves copied whole to every device of the mesh (``None`` stays ``None``)."""
    return _place(tree, NamedSharding(mesh, P()))


def gather(tree):
    """The whole of every leaf as host (numpy) arrays on every process; typed PRNG keys stay
    typed. With several processes this is a collective: every process must call it."""
    multi = jax.process_count() > 1

    def one(x):
        if _is_key(x):
            impl = jax.random.key_impl(x)
            return jax.random.wrap_key_data(one(jax.random.key_data(x)), impl=impl)
        if multi and isinstance(x, jax.Array) and not x.is_fully_addressable:
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(jax.device_get(x))

    return jax.tree_util.tree_map(one, tree)


def is_writer() -> bool:
    """Whether this process writes the run's files (process 0: one writer per file)."""
    return jax.process_index() == 0


def barrier(name: str) -> None:
    """Wait until every process gets here (nothing to wait for in one process)."""
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


@functools.lru_cache(maxsize=16)
def sharded_trainer(trainer, mesh: Mesh):
    """``(init, pretrain, chunk)`` of ``trainer`` (an :class:`agents.train.Trainer`) vmapped over
    each device's seeds under ``shard_map`` and jitted, with the signatures of
    :func:`agents.run.vmapped_trainer`: keys and states sharded on ``"seeds"``, the
    environment's parameters and the history replicated; ``chunk`` donates its state."""
    s, r = P(SEED_AXIS), P()

    def sharded(fn, in_axes, in_specs, out_specs, **jit_kw):
        body = jax.vmap(fn, in_axes=in_axes)
        return jax.jit(
            jax.shard_map(body, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False),
            **jit_kw,
        )

    init = sharded(trainer.init, (0, None, None), (s, r, r), s)
    pretrain = sharded(trainer.pretrain, 0, (s,), (s, s))
    chunk = sharded(trainer.chunk, (0, None, None), (s, r, r), (s, s), donate_argnums=0)
    return init, pretrain, chunk
