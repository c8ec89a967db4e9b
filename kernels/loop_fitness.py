"""Loop-aware scoring: an :class:`Evaluator` for tasks whose fitness rewards gaits that repeat themselves.

A plain evaluation scores from accumulators the rollout kernel keeps (final state, peak height, work);
whether a gait repeats needs poses over time, so this evaluator records a few frames per second in the
same fused launch (recording only reads the state: the physics and so the distance are unchanged) and
adds :func:`crawlies.kernels.tasks.loop_mismatch` to the score. :func:`make_evaluator` picks it for a
task with ``loop_weight > 0``; every other task gets the plain :class:`Evaluator`.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from crawlies.creatures.spec import CreatureSpec
from crawlies.kernels.control import compile_control
from crawlies.kernels.controllers import Program
from crawlies.kernels.evaluate import Evaluator
from crawlies.kernels.rollout import check_memory_fits, new_state, rollout
from crawlies.kernels.tasks import Score, Task, add_loop_penalty, controller_period, loop_mismatch

#: Frames recorded per second for the loop penalty (poses between frames are interpolated).
LOOP_FPS = 50.0


def make_evaluator(creature: CreatureSpec, task: Task, **kwargs) -> Evaluator:
    """The evaluator a task needs: :class:`LoopScoringEvaluator` when it scores loops, else :class:`Evaluator`."""
    cls = LoopScoringEvaluator if task.scores_loops else Evaluator
    return cls(creature, task, **kwargs)


class LoopScoringEvaluator(Evaluator):
    """An :class:`Evaluator` that also records frames and scores how well each gait repeats itself.

    Records with the kernel the plain evaluation would use — the unrolled one on the CPU, the tiled one
    for CUDA batches below :data:`~crawlies.kernels.evaluate.CUDA_UNROLLED_MIN_WORLDS` — and with the
    fused kernel for the per-step path; all give the same frames. Scores equal a plain evaluation's except
    for the loop term: ``fitness = distance − loop_weight × loop_mismatch``.
    """

    def __init__(self, creature: CreatureSpec, task: Task, **kwargs) -> None:
        if not task.scores_loops:
            raise ValueError(f"LoopScoringEvaluator: expected a task with loop_weight > 0, got {task.to_dict()}")
        super().__init__(creature, task, **kwargs)
        self.record_every = max(1, round(1.0 / (LOOP_FPS * self.options.dt)))
        self.frame_count = self.steps // self.record_every + 1  # recorded per world
        self._mismatch: dict[int, float] = {}

    def _score(self, programs: list[Program]) -> Score:
        """Fitness and metrics for each program, one world each, the loop penalty included."""
        self._mismatch = {}
        nodes = self.creature.node_count
        # Every shard's poses at once (float32 on the device; on the host that array and its float64 copy),
        # refused before any is simulated.
        check_memory_fits(
            self.frame_count * len(programs) * nodes * 12,
            self.device,
            f"loop scoring: {self.frame_count:,} frames of {len(programs)} world(s) of {nodes} nodes",
            "evaluate a shorter duration (--seconds), a smaller population or without the loop term (--loop-weight 0)",
        )
        base = super()._score(programs)
        # Keyed by program object: a program listed twice is simulated twice, identically.
        return add_loop_penalty(self.task, base, np.array([self._mismatch[id(p)] for p in programs]))

    def _run(self, programs: list[Program]):
        cm = self._model(len(programs))
        control = compile_control(cm, programs, self.seconds, tree_config=self.tree_config)
        path = self.path_for(len(programs))
        state = None
        if path in ("unrolled", "tiled"):
            recorded = wp.zeros((self.frame_count, cm.node_count), dtype=wp.vec3, device=self.device)
            record = (recorded, self.record_every)
            if path == "unrolled":
                from crawlies.kernels.unrolled import rollout_unrolled

                state = rollout_unrolled(
                    self._unrolled[len(programs)], control, self.params, new_state(cm), self.steps, record=record
                )
            else:
                state = self._rollout_tiled(cm, control, record=record)  # None: fall back to the fused kernel
        if state is None:
            result = rollout(cm, control, self.params, self.steps, record_every=self.record_every, fused=True)
            state, recorded = result.state, result.recorder.node_q
        self._wait()
        n = self.creature.node_count
        frames = recorded.numpy().astype(np.float64)
        frames = frames.reshape(frames.shape[0], len(programs), n, 3)
        times = np.arange(frames.shape[0]) * (self.record_every * self.options.dt)
        for w, program in enumerate(programs):
            self._mismatch[id(program)] = loop_mismatch(
                self.creature, times, frames[:, w], controller_period(program), window=self.task.loop_window
            )
        return self._accumulators(state, len(programs))
