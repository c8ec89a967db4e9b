"""Rollouts: the fused forward kernel (one thread per world looping over all steps) and the simple
per-step path (one launch per step), both built from the same ``@wp.func`` physics.

The fused kernel is the product: no per-step Python, no per-step launch. The per-step path is the
reference it is tested against and the baseline benchmarks compare it with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from crawlies.kernels.control import Control, eval_controller
from crawlies.kernels.model import CompiledModel, Model
from crawlies.kernels.physics import SimParams, State, step_world

# Forward rollouts overwrite state in place and are never taped: skip generating adjoints (halves compile time).
wp.set_module_options({"enable_backward": False})


@wp.struct
class Recorder:
    """Frame buffers: frame f holds the state after f * every steps (frame 0 = initial state)."""

    every: int  # 0 disables recording
    node_q: wp.array2d(dtype=wp.vec3)  # (frames, node_count)
    spring_length: wp.array2d(dtype=wp.float32)  # (frames, spring_count), length / rest length
    channel_command: wp.array2d(dtype=wp.float32)  # (frames, channel_count)
    claw_grip: wp.array2d(dtype=wp.float32)  # (frames, claw_count)


@wp.func
def record_world(m: Model, s: State, r: Recorder, w: int, frame: int):
    for i in range(m.world_node_start[w], m.world_node_start[w + 1]):
        r.node_q[frame, i] = s.node_q[i]
    for i in range(m.world_spring_start[w], m.world_spring_start[w + 1]):
        d = s.node_q[m.spring_b[i]] - s.node_q[m.spring_a[i]]
        r.spring_length[frame, i] = wp.length(d) / m.spring_rest_length[i]
    for g in range(m.world_channel_start[w], m.world_channel_start[w + 1]):
        r.channel_command[frame, g] = s.channel_command[g]
    for k in range(m.world_claw_start[w], m.world_claw_start[w + 1]):
        r.claw_grip[frame, k] = float(s.claw_grip[k])


@wp.kernel
def _rollout_fused(m: Model, c: Control, s: State, p: SimParams, r: Recorder, step0: int, steps: int):
    # The step body is spelled out here (not wrapped in one more @wp.func): on the CPU a wrapper that
    # takes the model, control and recorder structs by value costs more than the physics itself.
    w = wp.tid()
    if r.every > 0 and step0 == 0:
        if c.kind != 0:
            eval_controller(m, c, s, p, w, 0.0)
        record_world(m, s, r, w, 0)
    for k in range(steps):
        step = step0 + k
        if c.kind != 0 and step % p.control_every == 0:
            eval_controller(m, c, s, p, w, float(step) * p.dt)
        step_world(m, s, p, w, step)
        if s.world_failed[w] != 0:
            break
        if r.every > 0 and (step + 1) % r.every == 0:
            record_world(m, s, r, w, (step + 1) / r.every)
    # A failed world is frozen: its remaining frames repeat the last good state.
    if r.every > 0 and s.world_failed[w] != 0:
        first = (s.world_failed_step[w] + r.every) / r.every
        for f in range(first, r.node_q.shape[0]):
            record_world(m, s, r, w, f)


@wp.kernel
def _step_once(m: Model, c: Control, s: State, p: SimParams, r: Recorder, step: int):
    w = wp.tid()
    if s.world_failed[w] == 0:
        if c.kind != 0 and step % p.control_every == 0:
            eval_controller(m, c, s, p, w, float(step) * p.dt)
        if r.every > 0 and step == 0:
            record_world(m, s, r, w, 0)
        step_world(m, s, p, w, step)
    if r.every > 0 and (step + 1) % r.every == 0:
        record_world(m, s, r, w, (step + 1) / r.every)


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
    s.world_failed = wp.zeros(cm.world_count, dtype=wp.int32, device=d)
    s.world_failed_step = wp.full(cm.world_count, -1, dtype=wp.int32, device=d)
    s.world_work = wp.zeros(cm.world_count, dtype=wp.float32, device=d)
    distinct = {id(spec): spec for spec in cm.specs}  # a population repeats one spec object
    heights = {key: spec.rest_com[1] for key, spec in distinct.items()}
    rest_com_y = np.array([heights[id(spec)] for spec in cm.specs], dtype=np.float32)
    s.world_com_max_y = wp.array(rest_com_y, dtype=wp.float32, device=d)
    return s


#: Host bytes a recording takes per byte of recorder: the recorder (host memory on the CPU), its float32 copy
#: and the trajectories' float64 arrays.
RECORDING_HOST_COPIES = 4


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


def _recorder_columns(cm: CompiledModel) -> tuple[tuple[str, int, type], ...]:
    """(Recorder field, values per frame, dtype) of each recorded array."""
    return (
        ("node_q", max(cm.node_count, 1), wp.vec3),
        ("spring_length", max(cm.spring_count, 1), wp.float32),
        ("channel_command", max(cm.channel_count, 1), wp.float32),
        ("claw_grip", max(cm.claw_count, 1), wp.float32),
    )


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


def check_recording_fits(cm: CompiledModel, frames: int) -> None:
    """Refuse, before allocating anything, a recording larger than the memory left for it.

    Raises:
        ValueError: with the frame count, the bytes needed and the bytes free.
    """
    need = frames * sum(width * wp.types.type_size_in_bytes(dtype) for _, width, dtype in _recorder_columns(cm))
    check_memory_fits(
        need,
        cm.device,
        f"recording: {frames:,} frames of {cm.world_count} world(s)",
        "record fewer frames (a larger record_every, a lower --fps) or a shorter duration",
    )


def new_recorder(cm: CompiledModel, steps: int, every: int) -> Recorder:
    r = Recorder()
    r.every = int(every)
    frames = steps // every + 1 if every > 0 else 1
    check_recording_fits(cm, frames)
    for name, width, dtype in _recorder_columns(cm):
        setattr(r, name, wp.zeros((frames, width), dtype=dtype, device=cm.device))
    if every <= 0:
        r.every = 0
    return r


@dataclass
class RolloutResult:
    """Device buffers after a rollout (host copies are made on demand)."""

    model: CompiledModel
    state: State
    recorder: Recorder
    steps: int


def rollout(
    cm: CompiledModel,
    control: Control,
    params: SimParams,
    steps: int,
    *,
    record_every: int = 0,
    fused: bool = True,
    state: State | None = None,
) -> RolloutResult:
    """Run ``steps`` steps for every world; ``fused=False`` uses the per-step reference path."""
    if steps < 0:
        raise ValueError(f"steps: expected >= 0, got {steps}")
    state = state or new_state(cm)
    rec = new_recorder(cm, steps, record_every)
    inputs = [cm.model, control, state, params, rec]
    with wp.ScopedDevice(cm.device):
        if fused:
            wp.launch(_rollout_fused, dim=cm.world_count, inputs=[*inputs, 0, steps])
        else:
            for k in range(steps):
                wp.launch(_step_once, dim=cm.world_count, inputs=[*inputs, k])
    return RolloutResult(cm, state, rec, steps)
