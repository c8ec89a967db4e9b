"""The per-step forward backend: one launch per step, one thread per world (CPU and CUDA).

The simplest spelling of a rollout and the baseline the benchmarks compare the others with; it runs the
same :func:`~crawlies.kernels.backends.world.step_world` as the fused backend, so the two agree bit for bit.
"""

from __future__ import annotations

import warp as wp

from crawlies.kernels.backends.contract import GenericModel, Recording
from crawlies.kernels.backends.fused import prepare, suits
from crawlies.kernels.backends.world import Recorder, device_recorder, record_after, record_world, step_world
from crawlies.kernels.control import Control, eval_controller
from crawlies.kernels.model import Model
from crawlies.kernels.physics import SimParams, State
from crawlies.kernels.step import control_due, control_time

wp.set_module_options({"enable_backward": False})

RECORDS_FULL = True
__all__ = ["RECORDS_FULL", "prepare", "rollout", "suits"]  # prepare and suits: the fused backend's (the same model)


@wp.kernel
def _step_once(m: Model, c: Control, s: State, p: SimParams, r: Recorder, step: int):
    w = wp.tid()
    if s.world_failed[w] == 0:
        if c.kind != 0 and control_due(p, step):
            eval_controller(m, c, s, p, w, control_time(p, step))
        if r.every > 0 and step == 0:
            record_world(m, s, r, w, 0)
        step_world(m, s, p, w, step)
    record_after(m, s, r, w, step)


def rollout(model: GenericModel, control: Control, params: SimParams, state: State, steps: int, *,
            record: Recording | None = None) -> State:
    """Advance every world of ``state`` by ``steps`` steps, one launch each (see the backend contract)."""
    cm = model.cm
    if steps < 0:
        raise ValueError(f"steps: expected >= 0, got {steps}")
    if record is not None:
        record.check(cm, steps, full_allowed=True, backend="per-step")
    recorder = device_recorder(record, cm.device)
    with wp.ScopedDevice(cm.device):
        for k in range(steps):
            wp.launch(_step_once, dim=cm.world_count, inputs=[cm.model, control, state, params, recorder, k])
    return state
