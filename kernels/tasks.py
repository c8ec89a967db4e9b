"""Tasks: what a rollout is scored on. Fitness is always "higher is better", in physical units.

Distances are also reported in body lengths (the creature's horizontal rest extent). A failed world
(NaN/inf or out of bounds) scores :data:`FAILED_FITNESS`, far below anything a live world can reach,
so it is never chosen as best and never poisons statistics with NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.spec import CreatureSpec
from crawlies.kernels.gait_objective import GAIT_TASKS, GaitObjective
from crawlies.kernels.options import SimOptions, Terrain

FAILED_FITNESS = -1000.0
TASK_NAMES = ("walk", "walk-efficient", "jump", "climb", "reach", *GAIT_TASKS)
#: The tasks the loop term applies to.
LOOP_TASKS = ("walk", *GAIT_TASKS)
#: Work below this [J] counts as this much in walk-efficient, so idle creatures cannot divide by ~0.
MIN_WORK = 0.5
#: Shortest lag [s] the loop penalty compares poses over (shorter "periods" are jitter, not gait cycles).
MIN_LOOP_LAG = 0.25
#: The loop term asks a gait's final window to move at least this multiple of the exporter's floor
#: (:data:`crawlies.creatures.loop.MIN_MOTION` of body length): a cycle that spreads less is "standing
#: still" to the exporter, however well it closes, and a single cycle spreads less than the whole window.
LOOP_MOTION_MARGIN = 1.25
#: Most nudged copies a robust task may score each genome with.
MAX_ROBUST_COPIES = 64
#: Seed of a robust task's nudges: the same for every genome (so a genome's fitness is a function of the
#: genome, and a replay reproduces it), and not the robustness probe's (:data:`PERTURB_SEED` of
#: :mod:`crawlies.optim.genomes`), which would otherwise re-score the very copies evolution saw.
ROBUST_SEED = 1


@dataclass(frozen=True)
class Task:
    """A named objective plus its parameters.

    Attributes:
        name: One of :data:`TASK_NAMES`.
        step_height: ``climb``: height of the step [m] (``None``: half the creature's rest height).
        step_gap: ``climb``: distance from the creature's front to the step edge [m].
        target: ``reach``: target point [m] (``None``: two body lengths ahead of the rest COM).
        loop_weight: ``walk``: metres of distance traded per metre of loop mismatch (0: plain walk). The
            fitness becomes distance − loop_weight × :func:`loop_mismatch`, which rewards gaits that
            repeat themselves (loopable animation clips); it needs recorded frames, so only
            :class:`crawlies.kernels.loop_fitness.LoopScoringEvaluator` adds it (see :func:`add_loop_penalty`;
            a plain :class:`~crawlies.kernels.evaluate.Evaluator` scores the distance alone).
        loop_window: ``walk`` with ``loop_weight``: the final seconds whose poses must repeat [s].
        robust_copies: Score each genome as the median fitness of itself and this many copies with every
            continuous parameter nudged by relative noise ``robust_sigma``
            (the program's ``perturbed_copies``, seeded :data:`ROBUST_SEED`), so that
            evolution favours gaits that survive small changes over ones riding on chaotic contacts; each
            fitness then costs ``1 + robust_copies`` simulated worlds. The score's other metrics (distance,
            work, ...) are the genome's own. 0: the genome alone. Gradients (``grad``, the hybrid's
            refinement) are of the genome's own fitness; their steps are accepted on this one.
        robust_sigma: Relative size of those nudges.
        gait: The natural-gait tasks' (:data:`~crawlies.kernels.gait_objective.GAIT_TASKS`) targets and
            weights (``None``: the task's defaults, :meth:`GaitObjective.for_task`); scored from recorded
            frames by :class:`crawlies.kernels.loop_fitness.LoopScoringEvaluator`. Other tasks have none.
    """

    name: str = "walk"
    step_height: float | None = None
    step_gap: float = 0.1
    target: tuple[float, float, float] | None = None
    loop_weight: float = 0.0
    loop_window: float = 2.0
    robust_copies: int = 0
    robust_sigma: float = 1e-3
    gait: GaitObjective | None = None

    def __post_init__(self) -> None:
        if self.name not in TASK_NAMES:
            raise ValueError(f"task: expected one of {TASK_NAMES}, got {self.name!r}")
        if self.name in GAIT_TASKS and self.gait is None:
            object.__setattr__(self, "gait", GaitObjective.for_task(self.name))
        if self.gait is not None and (self.name not in GAIT_TASKS or not isinstance(self.gait, GaitObjective)):
            raise ValueError(f"task.gait: applies to the tasks {GAIT_TASKS} only, got task {self.name!r}")
        if self.step_height is not None and not (math.isfinite(self.step_height) and self.step_height > 0):
            raise ValueError(f"task.step_height: expected a positive height [m], got {self.step_height!r}")
        if self.target is not None and (len(self.target) != 3 or not all(math.isfinite(v) for v in self.target)):
            raise ValueError(f"task.target: expected three finite coordinates [m], got {self.target!r}")
        if not (math.isfinite(self.loop_weight) and self.loop_weight >= 0):
            raise ValueError(f"task.loop_weight: expected a weight >= 0, got {self.loop_weight!r}")
        if self.loop_weight > 0 and self.name not in LOOP_TASKS:
            raise ValueError(f"task.loop_weight: applies to the walk tasks only, got task {self.name!r}")
        if not (math.isfinite(self.loop_window) and self.loop_window > 0):
            raise ValueError(f"task.loop_window: expected a positive duration [s], got {self.loop_window!r}")
        k = self.robust_copies
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k <= MAX_ROBUST_COPIES:
            raise ValueError(f"task.robust_copies: expected a whole number of copies from 0 to {MAX_ROBUST_COPIES}, "
                             f"got {k!r}")
        s = self.robust_sigma
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not (math.isfinite(s) and s > 0):
            raise ValueError(f"task.robust_sigma: expected a finite relative size > 0, got {s!r}")

    @property
    def unit(self) -> str:
        return {"walk-efficient": "m/J"}.get(self.name, "m")

    @property
    def is_distance(self) -> bool:
        return self.name != "walk-efficient"

    @property
    def label(self) -> str:
        """Short human-readable name for captions and titles: ``walk``, ``walk (loop weight 40)``,
        ``walk (median of 9 nudged by 0.001)``."""
        terms = [f"loop weight {self.loop_weight:g}"] if self.scores_loops else []
        if self.robust_copies:
            terms.append(f"median of {self.robust_copies + 1} nudged by {self.robust_sigma:g}")
        return f"{self.name} ({', '.join(terms)})" if terms else self.name

    @property
    def scores_loops(self) -> bool:
        """Whether the fitness includes the loop penalty (and so needs recorded frames)."""
        return self.loop_weight > 0

    @property
    def scores_gait(self) -> bool:
        """Whether the fitness is a natural-gait objective (scored from recorded frames)."""
        return self.gait is not None

    @property
    def records_frames(self) -> bool:
        """Whether scoring needs recorded frames (the loop term or a natural-gait objective)."""
        return self.scores_loops or self.scores_gait

    def to_dict(self) -> dict:
        # The loop and robust fields are written only when used, so plain tasks keep their old, shorter form.
        skip = (() if self.scores_loops else ("loop_weight", "loop_window")) + (
            () if self.robust_copies else ("robust_copies", "robust_sigma"))
        out = {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if getattr(self, f.name) is not None and f.name not in (*skip, "gait")
        }
        if self.gait is not None:
            out["gait"] = self.gait.to_dict()
        return out

    @classmethod
    def from_dict(cls, d: dict | str) -> Task:
        """A task from its table, or from a string as :meth:`parse` reads it."""
        if isinstance(d, str):
            return cls.parse(d)
        allowed = {f.name for f in fields(cls)}
        unknown = set(d) - allowed
        if unknown:
            raise ValueError(f"task: unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}")
        d = dict(d)
        if d.get("target") is not None:
            d["target"] = tuple(float(v) for v in d["target"])
        if d.get("gait") is not None:
            d["gait"] = _gait_from_dict(d.get("name", "walk"), d["gait"])
        return cls(**d)

    @classmethod
    def parse(cls, text: str) -> Task:
        """A task from one string: its name, then ``:key=value`` options, e.g. ``walk:robust_copies=4`` or
        ``walk:loop_weight=40:loop_window=1.5`` (every field but ``target``, whose value is a point).

        Raises:
            ValueError: an unknown name or key, or a value that is not a number, naming it.
        """
        name, *options = str(text).split(":")
        table: dict[str, Any] = {"name": name}
        numeric = {f.name for f in fields(cls)} - {"name", "target", "gait"}
        gait_keys = {f.name for f in fields(GaitObjective)} if name in GAIT_TASKS else set()
        gait: dict[str, float] = {}
        for option in options:
            key, sep, value = option.partition("=")
            if not sep or key not in numeric | gait_keys:
                raise ValueError(f"task {text!r}: expected NAME[:KEY=VALUE...] with KEY among "
                                 f"{sorted(numeric | gait_keys)}, got {option!r}")
            try:
                number = int(value) if key == "robust_copies" else float(value)
            except ValueError:
                raise ValueError(f"task {text!r}: {key}: expected a number, got {value!r}") from None
            (gait if key in gait_keys else table)[key] = number
        if gait:
            table["gait"] = gait
        return cls.from_dict(table)

    def sim_options(self, spec: CreatureSpec, options: SimOptions) -> SimOptions:
        """The options this task simulates with (``climb`` puts a step in front of the creature)."""
        if self.name != "climb":
            return options
        rest = spec.rest_positions
        height = self.step_height or 0.5 * float(rest[:, 1].max())
        front = float(rest[:, 0].max() + max(n.radius for n in spec.nodes))
        return replace(options, terrain=Terrain(kind="step", height=height, position=front + self.step_gap))

    def resolved_target(self, spec: CreatureSpec) -> NDArray[np.float64]:
        if self.target is not None:
            return np.array(self.target, dtype=np.float64)
        com = spec.rest_com
        return com + np.array([2.0 * spec.body_length, 0.0, 0.0])


@dataclass(frozen=True)
class Score:
    """Per-world results of one batch evaluation (all arrays shape (world_count,)).

    Attributes:
        fitness: The task's fitness (:data:`FAILED_FITNESS` for failed worlds).
        failed: Whether the world failed.
        distance: Forward COM displacement along +x [m].
        body_lengths: ``distance`` in body lengths.
        height_gain: Peak COM height above rest [m].
        work: Actuator work ∫ Σ |F · v| dt over muscles and actuated joints [J] (absorbed work counts too).
        loop_mismatch: :func:`loop_mismatch` [m] when the task scores loops, else None.
        penalties: A natural-gait task's hinge costs [body lengths], name -> shape (world_count,), else None.
    """

    fitness: NDArray[np.float64]
    failed: NDArray[np.bool_]
    distance: NDArray[np.float64]
    body_lengths: NDArray[np.float64]
    height_gain: NDArray[np.float64]
    work: NDArray[np.float64]
    loop_mismatch: NDArray[np.float64] | None = None
    penalties: dict[str, NDArray[np.float64]] | None = None

    def rows(self, index: NDArray[np.intp]) -> Score:
        """The worlds ``index`` of this score, in that order."""
        mismatch = None if self.loop_mismatch is None else self.loop_mismatch[index]
        penalties = None if self.penalties is None else {k: v[index] for k, v in self.penalties.items()}
        return Score(self.fitness[index], self.failed[index], self.distance[index], self.body_lengths[index],
                     self.height_gain[index], self.work[index], mismatch, penalties)


def score(
    task: Task,
    spec: CreatureSpec,
    final_com: NDArray[np.float64],
    com_max_y: NDArray[np.float64],
    work: NDArray[np.float64],
    failed: NDArray[np.bool_],
) -> Score:
    """Fitness of every world of one creature from its rollout accumulators.

    Args:
        final_com: COM at the end [m], shape (W, 3).
        com_max_y: Peak COM height [m], shape (W,).
        work: Actuator work ∫ Σ |F · v| dt [J] (absorbed work counts too), shape (W,).
        failed: Failure flags, shape (W,).

    A task that scores loops gets its loop term from :func:`add_loop_penalty` (it needs recorded frames).
    """
    rest = spec.rest_com
    distance = final_com[:, 0] - rest[0]
    height_gain = com_max_y - rest[1]
    if task.name == "walk" or task.scores_gait:  # a natural-gait task's fitness comes from its frames
        fitness = distance
    elif task.name == "walk-efficient":
        fitness = distance / np.maximum(work, MIN_WORK)
    elif task.name == "jump":
        fitness = height_gain
    elif task.name == "climb":
        # Final height gain, shaped by forward progress (capped at the step edge) so that creatures
        # approaching the step are ranked above those that stay put.
        gap = task.step_gap + float(spec.rest_positions[:, 0].max() - rest[0])
        fitness = (final_com[:, 1] - rest[1]) + 0.1 * np.clip(distance, -gap, gap)
    else:
        target = task.resolved_target(spec)
        fitness = _lengths(target - rest) - _lengths(final_com - target)
    failed = np.asarray(failed, dtype=bool) | ~np.isfinite(fitness)
    fitness = np.where(failed, FAILED_FITNESS, fitness)
    return Score(
        fitness=fitness.astype(np.float64),
        failed=failed,
        distance=distance,
        body_lengths=distance / spec.body_length,
        height_gain=height_gain,
        work=np.asarray(work, dtype=np.float64),
    )


def _gait_from_dict(name: str, table: Any) -> GaitObjective:
    """A task's ``gait`` table over the task's defaults; unknown keys are refused, naming the allowed ones."""
    if isinstance(table, GaitObjective):
        return table
    if not isinstance(table, dict):
        raise ValueError(f"task.gait: expected a table of targets and weights, got {table!r}")
    allowed = {f.name for f in fields(GaitObjective)}
    if unknown := set(table) - allowed:
        raise ValueError(f"task.gait: unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}")
    return replace(GaitObjective.for_task(name), **table)  # Task refuses a gait table on another task


def _lengths(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Euclidean lengths along the last axis, summed the same way on every machine.

    ``np.linalg.norm`` of a single vector goes through the BLAS ``dot``, whose rounding depends on the CPU
    and the NumPy build, while with ``axis=`` it does not: mixing the two made a reach fitness differ in
    the last bit between machines, and a creature that ends at rest score not exactly 0.
    """
    return np.sqrt(np.add.reduce(v * v, axis=-1))


def add_gait_fitness(task: Task, result: Score, fitness: NDArray[np.float64],
                     penalties: dict[str, NDArray[np.float64]]) -> Score:
    """``result`` scored by a natural-gait objective: its ``fitness`` [m] and ``penalties``, each shape (W,).

    Failed worlds, and worlds whose fitness is not finite, score :data:`FAILED_FITNESS`.
    """
    if not task.scores_gait:
        raise ValueError(f"add_gait_fitness: expected a natural-gait task, got {task.to_dict()}")
    fitness = np.asarray(fitness, dtype=np.float64)
    failed = result.failed | ~np.isfinite(fitness)
    return replace(result, fitness=np.where(failed, FAILED_FITNESS, fitness), failed=failed, penalties=penalties)


def add_loop_penalty(task: Task, result: Score, mismatch: NDArray[np.float64]) -> Score:
    """``result`` with the loop term: fitness = base − loop_weight × ``mismatch`` [m], shape (W,), the base
    being the distance (a walk) or the natural-gait fitness already in ``result`` (:func:`add_gait_fitness`).

    Failed worlds, and worlds whose penalised fitness is not finite, score :data:`FAILED_FITNESS`.
    """
    if not task.scores_loops:
        raise ValueError(f"add_loop_penalty: expected a task with loop_weight > 0, got {task.to_dict()}")
    mismatch = np.asarray(mismatch, dtype=np.float64)
    if mismatch.shape != result.fitness.shape:
        raise ValueError(f"add_loop_penalty: mismatch: expected shape {result.fitness.shape}, got {mismatch.shape}")
    base = result.fitness if task.scores_gait else result.distance
    fitness = base - task.loop_weight * mismatch
    failed = result.failed | ~np.isfinite(fitness)
    return replace(result, fitness=np.where(failed, FAILED_FITNESS, fitness), failed=failed, loop_mismatch=mismatch)


def controller_period(program) -> float | None:
    """The period [s] of a controller program that has one (op-codes: its loop; CPG: one shared frequency), read
    from the fields of :mod:`crawlies.kernels.programs`' protocols (a ``PeriodicProgram``'s ``frequency``, an
    ``OpcodeSequence``'s ``period``)."""
    frequency = getattr(program, "frequency", None)
    if frequency is not None:
        values = sorted(set(np.atleast_1d(frequency).tolist()))
        return 1.0 / values[0] if len(values) == 1 and values[0] > 0 else None
    period = getattr(program, "period", None)
    return float(period) if period is not None and period > 0 else None


def loop_mismatch(
    spec: CreatureSpec,
    times: NDArray[np.float64],
    positions: NDArray[np.float64],
    period: float | None,
    *,
    window: float,
) -> float:
    """How far one rollout's final ``window`` seconds are from repeating themselves [m].

    The body-relative poses b(t) (node positions in the root frame of
    :func:`crawlies.creatures.bodyframe.root_motion`, the frame loop errors are measured in) over the last
    ``window`` seconds are compared with those a lag L earlier: RMS over those frames and the nodes of
    |b(t) − b(t − L)|, minimised over the lags L = k · ``period`` (k = 1, 2, …) that fit before the
    window, so that only gaits locked to their controller score well; without a period, over every
    frame lag of at least :data:`MIN_LOOP_LAG`. When no lag fits, √2 × the window's pose spread (what
    unrelated poses give). Poses between frames are interpolated linearly.

    A window that hardly moves closes trivially, but the exporter does not call it a gait (its poses
    must spread at least :data:`~crawlies.creatures.loop.MIN_MOTION` of the body length). With
    f = :data:`LOOP_MOTION_MARGIN` × that floor, a window whose pose spread is below f gets
    √2 × (f − spread) added — what unrelated poses of the missing spread would give — so the term
    pulls near-still gaits towards clips the exporter can cut.

    Args:
        spec: The creature.
        times: Frame times [s], uniformly spaced, shape (F,).
        positions: Node positions [m], shape (F, N, 3).
        period: The controller's period [s], or None.
        window: Final duration compared [s].
    """
    from crawlies.creatures.bodyframe import BodyFacts, body_pose, root_motion
    from crawlies.creatures.loop import MIN_MOTION

    facts = BodyFacts(spec.masses, spec.rest_positions, spec.dims == 2, spec.body_length)
    p = np.nan_to_num(np.asarray(positions, dtype=np.float64))
    body = body_pose(p, *root_motion(p, facts))
    step = float(times[1] - times[0])
    last = len(times) - 1
    span = min(last, max(1, round(window / step)))
    late = body[last - span :]
    room = (last - span) * step  # the longest lag that still has frames before the window [s]
    if period is not None:
        lags = [k * period for k in range(1, math.floor(room / period + 1e-9) + 1) if k * period >= MIN_LOOP_LAG]
    else:
        lags = [k * step for k in range(max(1, math.ceil(MIN_LOOP_LAG / step - 1e-9)), last - span + 1)]
    spread = float(np.sqrt(((late - late.mean(axis=0)) ** 2).sum(axis=-1).mean()))
    stillness = math.sqrt(2.0) * max(0.0, LOOP_MOTION_MARGIN * MIN_MOTION * spec.body_length - spread)
    best = math.inf
    for lag in lags:
        shift = lag / step
        lower = int(math.floor(shift + 1e-9))
        frac = shift - lower
        end = last + 1 - lower
        earlier = body[last - span - lower : end]
        if frac > 1e-9:
            earlier = (1.0 - frac) * earlier + frac * body[last - span - lower - 1 : end - 1]
        best = min(best, float(np.sqrt(((late - earlier) ** 2).sum(axis=-1).mean())))
    return (best if math.isfinite(best) else math.sqrt(2.0) * spread) + stillness
