"""The world axis over the local devices: one code path for one device or many.

A rollout's arguments are ``(model, plan, params, inits)``.  The model's fields that its
``in_axes`` marks ``0``, the per-world params and the inits carry a leading world axis;
the plan and the model's other fields are shared by every world.  :func:`shard` places
the world axis over a 1-D :class:`~jax.sharding.Mesh` of devices (axis name
:data:`WORLD_AXIS`, ``NamedSharding(mesh, P('worlds'))``) and replicates the rest.  The
batched rollout runs under :func:`jax.shard_map`: every device runs the single-device
program on its own worlds, with no communication, since worlds never interact.

A batch that the device count does not divide is padded by repeating its last world
(:func:`select` with :func:`padded_index`); callers drop the padding from the results.

Memory: :func:`program_bytes` reads a compiled program's own memory analysis (argument,
output and temporary buffers, per device); :func:`memory_budget_bytes` is
:data:`MEMORY_FRACTION` of a device's memory, or ``$BHR6P_MEMORY_BUDGET_BYTES``;
:func:`largest_batch` is the most worlds whose program fits it, from a per-world cost
measured on a compiled program.
"""
from __future__ import annotations

import math
import os
from typing import Any, Callable, NamedTuple, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from bhr6p_jax.errors import ConfigError

WORLD_AXIS = "worlds"
# Share of a device's memory one rollout program may plan for; the rest is headroom for the
# runtime, fragmentation, the arrays kept between chunks, the buffers XLA's GPU autotuner
# allocates beside the placed arguments while compiling, and other processes on the card.  A
# program planned much closer to the allocator's limit can compile and then fail to get its
# temporaries on a shared card (benchmarks/RESULTS.md); chunks of half the memory still hold far
# more worlds than it takes for throughput to stop growing.
MEMORY_FRACTION = 0.5
# Batches above this many worlds per device are not compiled whole to learn their memory: a
# program of this size is compiled first and its bytes per world extrapolated (compiling a
# batch far above the device's memory fails on GPU, where XLA autotunes on buffers of the
# program's own sizes).
PROBE_WORLDS_PER_DEVICE = 65536
# A chunk planned from that extrapolation is made this much smaller than the estimate allows.
# The memory per world of a compiled program is not quite constant in its batch, so the
# extrapolated estimate can fall a little short of what the chunk's own program then needs; a
# chunk over the budget is then compiled a second time, one size smaller (benchmarks/RESULTS.md).
# A margin of 1 % costs at most 1 % more chunks and no compile.
EXTRAPOLATION_MARGIN = 0.01
BUDGET_ENV = "BHR6P_MEMORY_BUDGET_BYTES"


def _is_axis(x) -> bool:
    return x is None or isinstance(x, int)


def rollout_axes(model_in_axes) -> tuple:
    """The world axis of each of the rollout's arguments, as ``vmap``'s ``in_axes``."""
    return (model_in_axes, None, 0, 0)


def local_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh named :data:`WORLD_AXIS` over ``devices`` (default: every local device)."""
    devices = list(jax.local_devices() if devices is None else devices)
    return Mesh(np.array(devices), (WORLD_AXIS,))


def specs(axes) -> Any:
    """``P('worlds')`` where ``axes`` is ``0``, ``P()`` (replicated) where it is ``None``."""
    return jax.tree.map(lambda a: P() if a is None else P(WORLD_AXIS), axes, is_leaf=_is_axis)


def shard(batched_fn: Callable, mesh: Mesh, axes) -> Callable:
    """``jit(shard_map(batched_fn))`` over ``mesh``: inputs placed by ``axes``, outputs by world.

    ``batched_fn`` is vmapped over ``axes``; every output carries a leading world axis.
    The batch must be a multiple of ``mesh.size`` (see :func:`padded`).
    """
    in_specs = specs(axes)
    # The body has no collectives, so shard_map's check of which values vary over the mesh
    # guards nothing here; MJX's solver (a cond inside a scan) does not pass it.
    mapped = jax.shard_map(batched_fn, mesh=mesh, in_specs=in_specs, out_specs=P(WORLD_AXIS), check_vma=False)
    in_shardings = jax.tree.map(lambda s: NamedSharding(mesh, s), in_specs, is_leaf=lambda x: isinstance(x, P))
    return jax.jit(mapped, in_shardings=in_shardings, out_shardings=NamedSharding(mesh, P(WORLD_AXIS)))


def padded(n: int, n_devices: int) -> int:
    """``n`` rounded up to a multiple of ``n_devices``."""
    return -(-n // n_devices) * n_devices


def padded_index(n: int, size: int, start: int = 0) -> np.ndarray:
    """World indices ``start .. start + size - 1``, those past the last world ``n - 1`` repeating it."""
    return np.minimum(np.arange(start, start + size), n - 1)


def select(args, axes, index: np.ndarray):
    """The worlds ``index`` of ``args``: batched leaves indexed along their world axis."""
    index = np.asarray(index)

    def pick(axis, sub):
        if axis is None:
            return sub
        return jax.tree.map(lambda x: x[index], sub)

    return jax.tree.map(pick, axes, args, is_leaf=_is_axis)


def place(args, axes, mesh: Mesh):
    """``args`` on the devices of ``mesh``: batched leaves split by world, the rest replicated.

    A compiled program takes its inputs only where it was compiled to find them, so every
    call of a :func:`shard` program goes through this.
    """

    def put(axis, sub):
        return jax.device_put(sub, NamedSharding(mesh, P() if axis is None else P(WORLD_AXIS)))

    return jax.tree.map(put, axes, args, is_leaf=_is_axis)


def world_count(args, axes) -> int:
    """The number of worlds in ``args`` (the leading size of its first batched leaf)."""
    sizes = []

    def look(axis, sub):
        if axis is not None:
            sizes.extend(np.shape(x)[0] for x in jax.tree.leaves(sub))
        return axis

    jax.tree.map(look, axes, args, is_leaf=_is_axis)
    if not sizes:
        raise ValueError("the arguments have no batched leaf")
    return int(sizes[0])


def replicated_bytes(args, axes) -> int:
    """Bytes of the arguments every device holds whole (the plan and the shared model fields)."""
    total = 0

    def count(axis, sub):
        nonlocal total
        if axis is None:
            total += sum(int(np.prod(np.shape(x))) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(sub))
        return axis

    jax.tree.map(count, axes, args, is_leaf=_is_axis)
    return total


# -- memory ----------------------------------------------------------------------------------


def program_bytes(compiled) -> int:
    """Device memory one run of ``compiled`` holds at its peak, per device: arguments, outputs
    and XLA's temporary buffers (donated inputs counted once)."""
    ma = compiled.memory_analysis()
    if ma is None:
        raise RuntimeError("this backend gives no memory analysis of compiled programs; "
                           f"set {BUDGET_ENV} high enough for one batch")
    return int(ma.argument_size_in_bytes + ma.output_size_in_bytes + ma.temp_size_in_bytes
               - ma.alias_size_in_bytes)


def device_memory_bytes(device: jax.Device) -> int:
    """A device's memory: the allocator's limit where the device reports one (GPU, TPU); on
    the CPU, the host's physical memory shared by the local CPU devices."""
    stats = device.memory_stats()
    if stats and stats.get("bytes_limit"):
        return int(stats["bytes_limit"])
    if device.platform == "cpu":
        host = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        n_cpu = sum(1 for d in jax.local_devices() if d.platform == "cpu")
        return int(host // max(n_cpu, 1))
    raise RuntimeError(f"device {device} reports no memory limit; set {BUDGET_ENV}")


def memory_budget_bytes(mesh: Mesh, environ=os.environ) -> int:
    """Bytes one rollout program may use per device: ``$BHR6P_MEMORY_BUDGET_BYTES`` if set,
    else :data:`MEMORY_FRACTION` of the smallest device memory in ``mesh``."""
    value = environ.get(BUDGET_ENV)
    if value is not None:
        try:
            budget = int(value)
        except ValueError:
            budget = 0
        if budget <= 0:
            raise ConfigError(f"{BUDGET_ENV}: expected a positive integer number of bytes, got {value!r}")
        return budget
    return int(MEMORY_FRACTION * min(device_memory_bytes(d) for d in mesh.devices.flat))


class MemoryPlan(NamedTuple):
    """What one batch of ``worlds`` needs per device, measured on its compiled program."""

    worlds: int  # worlds in the measured program (all devices)
    devices: int
    program_bytes: int  # per device
    replicated_bytes: int  # per device: plan and shared model fields
    budget_bytes: int  # per device

    @property
    def per_world_bytes(self) -> float:
        """Bytes per world, per device: everything not replicated, spread over its worlds."""
        return max(self.program_bytes - self.replicated_bytes, 0) / (self.worlds / self.devices)

    @property
    def fits(self) -> bool:
        return self.program_bytes <= self.budget_bytes

    def scaled(self, worlds: int) -> "MemoryPlan":
        """The plan of ``worlds`` worlds extrapolated from this one: the same replicated bytes
        and bytes per world (an estimate; the chunk actually run is compiled and measured)."""
        program = self.replicated_bytes + math.ceil(self.per_world_bytes * worlds / self.devices)
        return MemoryPlan(worlds, self.devices, program, self.replicated_bytes, self.budget_bytes)

    def largest_batch(self) -> int:
        """The most worlds (a multiple of the device count) whose program fits the budget; 0 if
        not even one world per device does."""
        return largest_batch(self.per_world_bytes, self.replicated_bytes, self.budget_bytes, self.devices)

    def as_dict(self) -> dict:
        return {
            "devices": self.devices,
            "measured_worlds": self.worlds,
            "program_bytes_per_device": self.program_bytes,
            "replicated_bytes_per_device": self.replicated_bytes,
            "per_world_bytes": self.per_world_bytes,
            "budget_bytes_per_device": self.budget_bytes,
            "largest_batch": self.largest_batch(),
        }


def largest_batch(per_world_bytes: float, fixed_bytes: int, budget_bytes: int, n_devices: int) -> int:
    """``n_devices * floor((budget - fixed) / per_world)``: the most worlds that fit per device,
    over all devices (0 if one world per device does not fit)."""
    room = budget_bytes - fixed_bytes
    if room <= 0:
        return 0
    if per_world_bytes <= 0:
        raise ValueError("per_world_bytes must be positive")
    return int(math.floor(room / per_world_bytes)) * n_devices


def less_margin(worlds: int, n_devices: int, margin: float) -> int:
    """``worlds`` less the fraction ``margin`` of them, in whole worlds per device (rounded so
    that below ``1 / margin`` worlds per device nothing is taken off)."""
    return worlds - n_devices * math.floor(margin * worlds / n_devices)


def measure(compiled, args, axes, mesh: Mesh, budget_bytes: int) -> MemoryPlan:
    """The :class:`MemoryPlan` of ``compiled`` run on ``args`` over ``mesh``."""
    return MemoryPlan(world_count(args, axes), mesh.size, program_bytes(compiled),
                      replicated_bytes(args, axes), budget_bytes)
