"""Scoring from recorded frames: an :class:`Evaluator` for tasks whose fitness needs poses over time.

A plain evaluation scores from accumulators the rollout kernel keeps (final state, peak height, work);
whether a gait repeats, and whether it reads as a walk (its feet planted, its body upright and facing
where it goes), needs poses over time, so this evaluator records a few frames per second in the same
launch (recording only reads the state: the physics and so the distance are unchanged) and scores them:
the loop term (:func:`crawlies.kernels.tasks.loop_mismatch`) and the natural-gait objectives
(:mod:`crawlies.kernels.gait_objective`, from :func:`crawlies.creatures.gait_batch.gait_terms`).
:func:`make_evaluator` picks it for a task that needs frames; every other task gets the plain
:class:`Evaluator`.
"""

from __future__ import annotations

import numpy as np

from crawlies.creatures.gait import ANALYSIS_FPS
from crawlies.creatures.gait_batch import gait_terms
from crawlies.creatures.limbs import require_legs
from crawlies.creatures.spec import CreatureSpec
from crawlies.kernels.backends.contract import check_memory_fits, new_recording
from crawlies.kernels.control import compile_control
from crawlies.kernels.evaluate import Evaluator
from crawlies.kernels.gait_objective import gait_fitness
from crawlies.kernels.programs import ControlProgram
from crawlies.kernels.tasks import (
    Score,
    Task,
    add_gait_fitness,
    add_loop_penalty,
    controller_period,
    loop_mismatch,
)

#: Frames recorded per second for the loop penalty and the gait objectives (poses between frames are
#: interpolated by the loop term).
LOOP_FPS = ANALYSIS_FPS


def make_evaluator(creature: CreatureSpec, task: Task, **kwargs) -> Evaluator:
    """The evaluator a task needs: :class:`LoopScoringEvaluator` when it scores frames, else :class:`Evaluator`."""
    cls = LoopScoringEvaluator if task.records_frames else Evaluator
    return cls(creature, task, **kwargs)


class LoopScoringEvaluator(Evaluator):
    """An :class:`Evaluator` that also records frames and scores them: the loop term, a natural-gait objective.

    Records with the backend the plain evaluation uses (every backend records node positions, and all
    give the same frames). A walk's score equals a plain
    evaluation's except for the loop term, ``fitness = distance − loop_weight × loop_mismatch``; a
    natural-gait task's fitness is :func:`~crawlies.kernels.gait_objective.gait_fitness` of the frames (its
    feet being the creature's legs' feet), less the loop term when it has one.
    """

    def __init__(self, creature: CreatureSpec, task: Task, **kwargs) -> None:
        if not task.records_frames:
            raise ValueError("LoopScoringEvaluator: expected a task scored from frames (loop_weight > 0 or a "
                             f"natural-gait task), got {task.to_dict()}")
        if task.scores_gait:
            if task.name.startswith("turn-") and creature.dims == 2:
                raise ValueError(f"task {task.name!r}: creature {creature.name!r} is 2D and cannot turn; "
                                 "use a 3D creature or the natural-walk task")
            self.feet = [leg.foot for leg in require_legs(
                creature, advice=f"task {task.name!r} scores feet: use the walk task (or jump, climb, reach)")]
        super().__init__(creature, task, **kwargs)
        self.record_every = max(1, round(1.0 / (LOOP_FPS * self.options.dt)))
        self.frame_count = self.steps // self.record_every + 1  # recorded per world
        self._mismatch: dict[int, float] = {}
        self._gait: dict[int, tuple[float, dict[str, float]]] = {}

    def check_fits(self, world_count: int) -> None:
        """Refuse a batch of ``world_count`` worlds whose recorded poses the memory left cannot hold.

        Raises:
            ValueError: ``"loop scoring: ... need about X GiB, more than the Y GiB of free memory; ..."``.
        """
        nodes = self.creature.node_count
        # Every shard's poses at once (float32 on the device; on the host that array and its float64 copy).
        check_memory_fits(
            self.frame_count * world_count * nodes * 12,
            self.device,
            f"loop scoring: {self.frame_count:,} frames of {world_count} world(s) of {nodes} nodes",
            "evaluate a shorter duration (--seconds), a smaller population or without the loop term (--loop-weight 0)",
        )

    def _score(self, programs: list[ControlProgram]) -> Score:
        """Fitness and metrics for each program, one world each, the frame-scored terms included."""
        self._mismatch, self._gait = {}, {}
        self.check_fits(len(programs))  # before any is simulated
        result = super()._score(programs)
        # Keyed by program object: a program listed twice is simulated twice, identically.
        if self.task.scores_gait:
            fitness = np.array([self._gait[id(p)][0] for p in programs])
            names = self._gait[id(programs[0])][1].keys()
            penalties = {k: np.array([self._gait[id(p)][1][k] for p in programs]) for k in names}
            result = add_gait_fitness(self.task, result, fitness, penalties)
        if self.task.scores_loops:
            result = add_loop_penalty(self.task, result, np.array([self._mismatch[id(p)] for p in programs]))
        return result

    def _run(self, programs: list[ControlProgram]):
        cm = self._model(len(programs))
        control = compile_control(cm, programs, self.seconds, tree_limits=self.tree_limits)
        record = new_recording(cm, self.steps, self.record_every)
        state = self._rollout(cm, control, record)
        self._wait()
        n = self.creature.node_count
        frames = record.node_q.numpy().astype(np.float64)
        frames = frames.reshape(frames.shape[0], len(programs), n, 3)
        times = np.arange(frames.shape[0]) * (self.record_every * self.options.dt)
        if self.task.scores_loops:
            for w, program in enumerate(programs):
                self._mismatch[id(program)] = loop_mismatch(
                    self.creature, times, frames[:, w], controller_period(program), window=self.task.loop_window
                )
        if self.task.scores_gait:
            self._score_gait(programs, times, frames)
        return self._accumulators(state, len(programs))

    def _score_gait(self, programs: list[ControlProgram], times: np.ndarray, frames: np.ndarray) -> None:
        """The natural-gait fitness of every world from its frames (F, W, N, 3), kept per program."""
        per_world = np.nan_to_num(np.swapaxes(frames, 0, 1))  # a failed world's NaNs: it scores as failed anyway
        strides = None  # the jitter's reference frequency, only where it costs something (it costs a spectrum)
        if self.task.gait is not None and self.task.gait.jitter_weight > 0:
            strides = np.array([1.0 / t if t else np.nan for t in map(controller_period, programs)])
        terms = gait_terms(self.creature, times, per_world, self.feet, stride_frequency=strides)
        assert self.task.gait is not None
        fitness, penalties = gait_fitness(self.task.gait, terms, body_length=self.creature.body_length,
                                          duration=float(times[-1]))
        for w, program in enumerate(programs):
            self._gait[id(program)] = (float(fitness[w]), {k: float(v[w]) for k, v in penalties.items()})
