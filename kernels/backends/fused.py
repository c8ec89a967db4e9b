"""The fused forward backend: one thread per world loops over every step in one launch (CPU and CUDA).

No per-step Python, no per-step launch; any population (worlds may differ in morphology). It is the
reference the unrolled and tiled backends are tested against, and the one that fills a full recording.
"""

from __future__ import annotations

import warp as wp

from crawlies.creatures.spec import CreatureSpec
from crawlies.kernels.backends.contract import GenericModel, Recording
from crawlies.kernels.backends.world import Recorder, device_recorder, record_after, record_world, step_world
from crawlies.kernels.control import Control, eval_controller
from crawlies.kernels.model import CompiledModel, Model
from crawlies.kernels.physics import SimParams, State
from crawlies.kernels.step import control_due, control_time

# Forward rollouts overwrite state in place and are never taped: skip generating adjoints (halves compile time).
wp.set_module_options({"enable_backward": False})

RECORDS_FULL = True


@wp.kernel
def _rollout_fused(m: Model, c: Control, s: State, p: SimParams, r: Recorder, step0: int, steps: int):
    # The step body is spelled out here (not wrapped in one more @wp.func): on the CPU a wrapper that
    # takes the model, control and recorder structs by value costs more than the physics itself.
    w = wp.tid()
    if r.every > 0 and step0 == 0 and steps == 0:
        if c.kind != 0:
            eval_controller(m, c, s, p, w, 0.0)
        record_world(m, s, r, w, 0)
    for k in range(steps):
        step = step0 + k
        if c.kind != 0 and control_due(p, step):
            eval_controller(m, c, s, p, w, control_time(p, step))
        # Frame 0 (the start, with the first commands) once they are evaluated: evaluating them a second time for
        # the frame would advance a contact-feedback lag twice.
        if r.every > 0 and step == 0:
            record_world(m, s, r, w, 0)
        step_world(m, s, p, w, step)
        if s.world_failed[w] != 0:
            break
        record_after(m, s, r, w, step)
    # A failed world is frozen: its remaining frames repeat the last good state.
    if r.every > 0 and s.world_failed[w] != 0:
        first = (s.world_failed_step[w] + r.every) / r.every
        for f in range(first, r.node_q.shape[0]):
            record_world(m, s, r, w, f)


def suits(spec: CreatureSpec) -> bool:
    """Any creature: the fused kernel reads the model's arrays, whatever their size."""
    return True


def prepare(cm: CompiledModel) -> GenericModel:
    """Nothing to build: the kernel reads the compiled model."""
    return GenericModel(cm)


def rollout(model: GenericModel, control: Control, params: SimParams, state: State, steps: int, *,
            record: Recording | None = None, step0: int = 0) -> State:
    """Advance every world of ``state`` by ``steps`` steps in one launch (see the backend contract).

    ``step0``: the step count ``state`` is at (a rollout continued in pieces), for the controller's clock.
    """
    cm = model.cm
    if steps < 0:
        raise ValueError(f"steps: expected >= 0, got {steps}")
    if record is not None:
        record.check(cm, step0 + steps, full_allowed=True, backend="fused")
    inputs = [cm.model, control, state, params, device_recorder(record, cm.device), int(step0), int(steps)]
    wp.launch(_rollout_fused, dim=cm.world_count, inputs=inputs, device=cm.device)
    return state
