"""Fast forward evaluation: one call scores a batch of controllers for one creature and task.

The whole batch runs in one fused kernel launch (no recording, no per-step Python); fitness comes from
accumulators the kernel keeps (peak COM height, actuator work) and the final state.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import warp as wp

from crawlies.creatures.spec import CreatureSpec
from crawlies.kernels.control import compile_control
from crawlies.kernels.controllers import Program
from crawlies.kernels.model import CompiledModel, compile_model
from crawlies.kernels.options import SimOptions
from crawlies.kernels.physics import sim_params
from crawlies.kernels.rollout import rollout
from crawlies.kernels.simulate import resolve_device, simulate
from crawlies.kernels.tasks import Score, Task, score


@dataclass(frozen=True)
class EvaluationStats:
    rollouts: int
    seconds: float  # wall time of the batch [s]


class Evaluator:
    """Scores controllers of one creature on one task; compiled models are cached per batch size.

    Args:
        creature: The morphology every world shares.
        task: What to score.
        options: Physics settings (the task may add terrain).
        seconds: Evaluation duration [s].
        device: Warp device (``None``: CUDA if present).
    """

    def __init__(
        self,
        creature: CreatureSpec,
        task: Task,
        *,
        options: SimOptions | None = None,
        seconds: float = 10.0,
        device: str | None = None,
    ) -> None:
        self.creature = creature
        self.task = task
        self.options = task.sim_options(creature, options or SimOptions())
        self.seconds = float(seconds)
        self.steps = self.options.steps_for(seconds)
        self.device = resolve_device(device)
        self.params = sim_params(self.options)
        self._models: dict[int, CompiledModel] = {}
        self.rollouts = 0
        self.last = EvaluationStats(0, 0.0)

    def _model(self, count: int) -> CompiledModel:
        if count not in self._models:
            self._models[count] = compile_model([self.creature] * count, self.device)
        return self._models[count]

    def evaluate(self, programs: Sequence[Program]) -> Score:
        """Fitness and metrics for each program (one world each)."""
        if len(programs) == 0:
            raise ValueError("evaluate: expected at least one program, got none")
        start = time.perf_counter()
        cm = self._model(len(programs))
        control = compile_control(cm, list(programs), self.seconds)
        result = rollout(cm, control, self.params, self.steps, record_every=0)
        wp.synchronize_device(self.device)
        n = self.creature.node_count
        q = result.state.node_q.numpy().astype(np.float64).reshape(len(programs), n, 3)
        m = self.creature.masses
        final_com = (q * m[None, :, None]).sum(axis=1) / m.sum()
        out = score(
            self.task,
            self.creature,
            final_com,
            result.state.world_com_max_y.numpy().astype(np.float64),
            result.state.world_work.numpy().astype(np.float64),
            result.state.world_failed.numpy() != 0,
        )
        self.rollouts += len(programs)
        self.last = EvaluationStats(len(programs), time.perf_counter() - start)
        return out

    def replay(self, program: Program, *, record_every: int = 10):
        """Re-simulate one program with recording; returns (trajectory, score) — the score matches evaluate."""
        traj = simulate(
            self.creature,
            controls=[program],
            seconds=self.seconds,
            options=self.options,
            device=self.device,
            record_every=record_every,
        )[0]
        return traj, self.evaluate([program])
