"""``simulate``: the public entry point that turns creatures (+ controls) into recorded trajectories."""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import tempfile
from collections.abc import Iterator, Sequence

import numpy as np
import warp as wp

from crawlies.creatures.spec import CreatureSpec
from crawlies.creatures.trajectory import Trajectory
from crawlies.kernels.backends import fused as fused_backend
from crawlies.kernels.backends import per_step
from crawlies.kernels.backends.contract import Recording, new_recording, new_state
from crawlies.kernels.control import compile_control
from crawlies.kernels.model import CompiledModel, compile_model
from crawlies.kernels.options import SimOptions
from crawlies.kernels.physics import State, sim_params

log = logging.getLogger(__name__)
_initialized = False

#: Lines Warp's native library writes to stderr while it initialises that say only what
#: :func:`resolve_device` and ``crawlies doctor`` report anyway: on a machine without an NVIDIA driver, every
#: command used to open with this one. They go to the debug log (``crawlies -v``) instead.
NATIVE_NOTICES = ("Warp CUDA warning: Could not find or load the NVIDIA CUDA driver.",)


@contextlib.contextmanager
def filtered_native_stderr(drop: Sequence[str] = NATIVE_NOTICES) -> Iterator[None]:
    """Capture what native code writes to file descriptor 2 inside the block, then write it back, less the
    lines that start with one of ``drop`` (logged at debug level). Where descriptor 2 cannot be duplicated
    (no console), the block runs uncaptured."""
    sys.stderr.flush()
    with tempfile.TemporaryFile() as captured:
        try:
            saved = os.dup(2)
        except OSError:
            yield
            return
        try:
            os.dup2(captured.fileno(), 2)
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            captured.seek(0)
            text = captured.read().decode("utf-8", "replace")
            kept = []
            for line in text.splitlines(keepends=True):
                if line.startswith(tuple(drop)):
                    log.debug("warp: %s", line.rstrip())
                else:
                    kept.append(line)
            if kept:
                sys.stderr.write("".join(kept))
                sys.stderr.flush()


def init_warp() -> None:
    """Initialise Warp once, quietly (library code never prints; see :data:`NATIVE_NOTICES`)."""
    global _initialized
    if not _initialized:
        wp.config.log_level = wp.LOG_WARNING
        with filtered_native_stderr():
            wp.init()
        _initialized = True


def cuda_unavailable_reason(runtime=None) -> str:
    """Why Warp has no CUDA device, in a few words, from its ``runtime`` (default: the initialised one)."""
    if runtime is None:
        init_warp()
        runtime = wp._src.context.runtime
    if not getattr(runtime, "is_cuda_enabled", False):
        return "this Warp build has no CUDA support"
    driver = getattr(runtime, "driver_version", None)
    if not driver:
        return "Warp found no NVIDIA driver"
    return f"the NVIDIA driver ({'.'.join(str(v) for v in driver)}) reports no GPU"


def resolve_device(device: str | None) -> str:
    """``None`` → ``cuda:0`` when CUDA is present, else ``cpu``; otherwise validate the name."""
    init_warp()
    if device is None:
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    device = str(device)
    if device == "cuda":
        device = "cuda:0"
    try:
        wp.get_device(device)
    except (RuntimeError, ValueError) as exc:
        available = [str(d) for d in wp.get_devices()]
        hint = (f"; no CUDA device is available ({cuda_unavailable_reason()}; `crawlies doctor` reports what it "
                "sees)" if device.startswith("cuda") and not wp.is_cuda_available() else "")
        raise ValueError(f"device: expected one of {available}, got {device!r}{hint}") from exc
    return device


def trajectories_from(cm: CompiledModel, state: State, record: Recording, options: SimOptions) -> list[Trajectory]:
    """Host copies of a rollout's full recording, one :class:`Trajectory` per world."""
    assert record.spring_length is not None and record.channel_command is not None and record.claw_grip is not None
    q = record.node_q.numpy().astype(np.float64)
    lengths = record.spring_length.numpy().astype(np.float64)
    cmd = record.channel_command.numpy().astype(np.float64)
    grip = record.claw_grip.numpy().astype(np.float64)
    failed = state.world_failed.numpy()
    failed_step = state.world_failed_step.numpy()
    times = np.arange(q.shape[0]) * (record.every * options.dt)
    out = []
    for w, spec in enumerate(cm.specs):
        springs = cm.world_slice("spring", w)
        muscles = slice(springs.start + len(spec.bones), springs.stop)
        chans = cm.world_slice("channel", w)
        out.append(
            Trajectory(
                times=times,
                positions=q[:, cm.world_slice("node", w)],
                muscle_length=lengths[:, muscles],
                muscle_command=cmd[:, chans.start : chans.start + len(spec.muscles)],
                claw_grip=grip[:, cm.world_slice("claw", w)],
                channel_command=cmd[:, chans],
                failed=bool(failed[w]),
                failed_step=int(failed_step[w]),
                creature=spec,
            )
        )
    return out


def simulate(
    creatures: CreatureSpec | Sequence[CreatureSpec],
    *,
    controls=None,
    seconds: float = 10.0,
    options: SimOptions | None = None,
    device: str | None = None,
    record_every: int = 1,
    fused: bool = True,
    initial_velocities=None,
) -> list[Trajectory]:
    """Simulate one world per creature from its rest pose and return one :class:`Trajectory` each.

    Args:
        creatures: One spec or a list (one world each; morphologies may differ).
        controls: ``None`` (muscles relaxed, claws open); a command array per world of shape
            (frames, channel_count) — or (frames, muscle_count) — with values in [-1, 1], row f held for
            ``seconds / frames``; or one controller program per world (or one for all).
        seconds: Simulated duration [s].
        options: Physics settings (defaults to :class:`SimOptions`).
        device: ``"cpu"``, ``"cuda:0"``; ``None`` picks CUDA when present.
        record_every: Record a frame every this many steps (frame 0 is the initial state).
        fused: Use the fused rollout kernel (``False``: the per-step reference path).
        initial_velocities: Optional node velocities [m/s] at t = 0: one (node_count, 3) array per
            world (or one for all); the default is rest.
    """
    options = options or SimOptions()
    if not isinstance(record_every, int) or record_every < 1:
        raise ValueError(f"record_every: expected an integer >= 1, got {record_every!r}")
    cm = compile_model(creatures, resolve_device(device))
    steps = options.steps_for(seconds)
    control = compile_control(cm, controls, seconds)
    state = new_state(cm)
    if initial_velocities is not None:
        state.node_qd = wp.array(_stack_velocities(cm, initial_velocities), dtype=wp.vec3, device=cm.device)
    record = new_recording(cm, steps, record_every, full=True)
    backend = fused_backend if fused else per_step
    backend.rollout(backend.prepare(cm), control, sim_params(options), state, steps, record=record)
    trajs = trajectories_from(cm, state, record, options)
    for w, t in enumerate(trajs):
        if t.failed:
            log.warning("world %d (%s) failed at step %d", w, cm.specs[w].name, t.failed_step)
    return trajs


def compile_population(creatures, device: str | None = None) -> CompiledModel:
    """Compile creatures once for repeated evaluation (see ``crawlies.kernels.evaluate``)."""
    return compile_model(creatures, resolve_device(device))


def _stack_velocities(cm: CompiledModel, velocities) -> np.ndarray:
    items = [velocities] if isinstance(velocities, np.ndarray) and velocities.ndim == 2 else list(velocities)
    if len(items) == 1:
        items = items * cm.world_count
    if len(items) != cm.world_count:
        raise ValueError(f"initial_velocities: expected one array per world ({cm.world_count}), got {len(items)}")
    out = []
    for w, (v, spec) in enumerate(zip(items, cm.specs, strict=True)):
        v = np.asarray(v, dtype=np.float64)
        if v.shape != (spec.node_count, 3) or not np.all(np.isfinite(v)):
            raise ValueError(
                f"initial_velocities: world {w}: expected finite shape ({spec.node_count}, 3), got {v.shape}"
            )
        if spec.dims == 2:
            v = v * np.array([1.0, 1.0, 0.0])
        out.append(v)
    return np.concatenate(out).astype(np.float32)
