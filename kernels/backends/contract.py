"""The contract every forward backend implements, and what a rollout starts from and records into.

A backend is a module with

- ``prepare(cm: CompiledModel, **options) -> model``: whatever the backend builds once per compiled
  population (incidence lists, a generated kernel); the result has ``cm``, the compiled model;
- ``rollout(model, control, params, state, steps, *, record=None) -> State``: advance every world of
  ``state`` by ``steps`` steps in place (a failed world stays frozen) and return it. ``record``: a
  :class:`Recording` whose frame f receives the state after f × ``every`` steps (frame 0: the start), a
  failed world's later frames its last good state. The fused and unrolled backends also take ``step0`` to
  continue a rollout in pieces; the per-step and tiled ones start the controller's clock at step 0, and the
  tiled gather layout starts muscles at their rest lengths, so they take a fresh state (:func:`new_state`),
  which is what every evaluation gives them;
- ``suits(spec) -> bool``: whether the evaluator's automatic choice should use it for a creature;
- ``RECORDS_FULL``: whether it can fill a full recording (muscle lengths, commands, grips) or only node
  positions.

Forward rollouts overwrite state in place and are never taped; the differentiable path is
:mod:`crawlies.kernels.gradient.simulator`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from crawlies.kernels.model import CompiledModel
from crawlies.kernels.physics import State

#: Host bytes a recording takes per byte of recorded arrays: the arrays (host memory on the CPU), their float32
#: copy and the trajectories' float64 arrays.
RECORDING_HOST_COPIES = 4


@dataclass(frozen=True)
class GenericModel:
    """The model of the backends whose kernels read the compiled model's arrays as they are (fused, per-step)."""

    cm: CompiledModel


def new_state(cm: CompiledModel) -> State:
    """Rest pose, zero velocity, natural lengths at rest, claws open, all worlds alive."""
    d = cm.device
    s = State()
    s.node_q = wp.clone(cm.model.node_rest)
    s.node_qd = wp.zeros(cm.node_count, dtype=wp.vec3, device=d)
    s.node_f = wp.zeros(cm.node_count, dtype=wp.vec3, device=d)
    s.spring_natural = wp.clone(cm.model.spring_rest_length)
    s.claw_anchor = wp.zeros(max(cm.claw_count, 1), dtype=wp.vec3, device=d)
    s.claw_grip = wp.zeros(max(cm.claw_count, 1), dtype=wp.int32, device=d)
    s.channel_command = wp.zeros(max(cm.channel_count, 1), dtype=wp.float32, device=d)
    s.channel_lag = wp.zeros(max(cm.channel_count, 1), dtype=wp.float32, device=d)
    s.world_failed = wp.zeros(cm.world_count, dtype=wp.int32, device=d)
    s.world_failed_step = wp.full(cm.world_count, -1, dtype=wp.int32, device=d)
    s.world_work = wp.zeros(cm.world_count, dtype=wp.float32, device=d)
    distinct = {id(spec): spec for spec in cm.specs}  # a population repeats one spec object
    heights = {key: spec.rest_com[1] for key, spec in distinct.items()}
    rest_com_y = np.array([heights[id(spec)] for spec in cm.specs], dtype=np.float32)
    s.world_com_max_y = wp.array(rest_com_y, dtype=wp.float32, device=d)
    return s


@dataclass
class Recording:
    """Frames a rollout writes: frame f holds the state after f × ``every`` steps (frame 0 the initial state).

    ``node_q`` is always recorded; a *full* recording (:func:`new_recording` with ``full=True``) also holds
    every spring's length / rest length, every channel's command and every claw's grip (0 or 1).
    """

    every: int
    node_q: wp.array  # (frames, node_count) of wp.vec3 [m]
    spring_length: wp.array | None = None  # (frames, spring_count)
    channel_command: wp.array | None = None  # (frames, channel_count)
    claw_grip: wp.array | None = None  # (frames, claw_count)

    @property
    def full(self) -> bool:
        return self.spring_length is not None

    @property
    def frame_count(self) -> int:
        return int(self.node_q.shape[0])

    def check(self, cm: CompiledModel, steps: int, *, full_allowed: bool, backend: str) -> None:
        """Refuse a recording this rollout cannot fill (a backend that records positions only, wrong shape).

        Raises:
            ValueError: naming the backend, what was expected and what was given.
        """
        if self.full and not full_allowed:
            raise ValueError(f"record: the {backend} backend records node positions only; "
                             "use the fused or per-step backend for a full recording")
        if self.every < 1 or self.node_q.ndim != 2 or self.node_q.shape[1] != cm.node_count \
                or self.node_q.shape[0] <= steps // self.every:
            raise ValueError(
                f"record: expected node positions of shape (> {steps // max(self.every, 1)}, {cm.node_count}) "
                f"and every >= 1, got shape {self.node_q.shape} and every {self.every}"
            )
        if self.full:
            frames = self.node_q.shape[0]
            for name, width, _ in _columns(cm, True)[1:]:
                array = getattr(self, name)
                if array is None or array.shape != (frames, width):
                    raise ValueError(f"record: {name}: expected shape ({frames}, {width}), got "
                                     f"{None if array is None else array.shape}")


_PLACEHOLDERS: dict[tuple[str, type], wp.array] = {}


def _placeholder(device: str, dtype) -> wp.array:
    if (device, dtype) not in _PLACEHOLDERS:
        _PLACEHOLDERS[device, dtype] = wp.zeros((1, 1), dtype=dtype, device=device)
    return _PLACEHOLDERS[device, dtype]


def no_frames(device: str) -> wp.array:
    """A (1, 1) placeholder for the positions argument of a kernel that records nothing (one per device)."""
    return _placeholder(device, wp.vec3)


def no_values(device: str) -> wp.array:
    """A (1, 1) float placeholder for a recorded column a kernel does not write (one per device)."""
    return _placeholder(device, wp.float32)


def available_host_memory() -> int | None:
    """Bytes of memory the system can still give (Linux ``MemAvailable``), or ``None`` where unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _columns(cm: CompiledModel, full: bool) -> tuple[tuple[str, int, type], ...]:
    """(Recording field, values per frame, dtype) of each recorded array."""
    columns: list[tuple[str, int, type]] = [("node_q", max(cm.node_count, 1), wp.vec3)]
    if full:
        columns += [
            ("spring_length", max(cm.spring_count, 1), wp.float32),
            ("channel_command", max(cm.channel_count, 1), wp.float32),
            ("claw_grip", max(cm.claw_count, 1), wp.float32),
        ]
    return tuple(columns)


def check_memory_fits(need: int, device: str, what: str, advice: str) -> None:
    """Refuse, before anything is allocated, ``need`` bytes of recorded arrays that the memory left cannot hold.

    On the host they count :data:`RECORDING_HOST_COPIES` times (the arrays themselves on the CPU, their NumPy
    copies); on a CUDA device once, against its free memory.

    Raises:
        ValueError: ``"{what} need about X GiB, more than the Y GiB of free memory; {advice}"``.
    """
    limits = []
    host = available_host_memory()
    if host is not None:
        limits.append((need * RECORDING_HOST_COPIES, host, "memory"))
    if device.startswith("cuda"):
        limits.append((need, int(wp.get_device(device).free_memory), f"{device} memory"))
    for needed, free, where in limits:
        if needed > free:
            raise ValueError(
                f"{what} need about {needed / 2**30:.1f} GiB, more than the {free / 2**30:.1f} GiB of free {where}; "
                f"{advice}"
            )


def check_recording_fits(cm: CompiledModel, frames: int, *, full: bool = True) -> None:
    """Refuse, before allocating anything, a recording larger than the memory left for it.

    Raises:
        ValueError: with the frame count, the bytes needed and the bytes free.
    """
    need = frames * sum(width * wp.types.type_size_in_bytes(dtype) for _, width, dtype in _columns(cm, full))
    check_memory_fits(
        need,
        cm.device,
        f"recording: {frames:,} frames of {cm.world_count} world(s)",
        "record fewer frames (a larger record_every, a lower --fps) or a shorter duration",
    )


def new_recording(cm: CompiledModel, steps: int, every: int, *, full: bool = False) -> Recording:
    """Zeroed frames for a rollout of ``steps`` steps recorded every ``every`` steps (after a memory check).

    Raises:
        ValueError: ``every`` < 1, or the frames would not fit in the memory left.
    """
    if not isinstance(every, int) or every < 1:
        raise ValueError(f"record every: expected an integer >= 1, got {every!r}")
    frames = steps // every + 1
    check_recording_fits(cm, frames, full=full)
    arrays = {name: wp.zeros((frames, width), dtype=dtype, device=cm.device) for name, width, dtype in
              _columns(cm, full)}
    return Recording(int(every), **arrays)
