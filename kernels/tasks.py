"""Tasks: what a rollout is scored on. Fitness is always "higher is better", in physical units.

Distances are also reported in body lengths (the creature's horizontal rest extent). A failed world
(NaN/inf or out of bounds) scores :data:`FAILED_FITNESS`, far below anything a live world can reach,
so it is never chosen as best and never poisons statistics with NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.spec import CreatureSpec
from crawlies.kernels.options import SimOptions, Terrain

FAILED_FITNESS = -1000.0
TASK_NAMES = ("walk", "walk-efficient", "jump", "climb", "reach")
#: Work below this [J] counts as this much in walk-efficient, so idle creatures cannot divide by ~0.
MIN_WORK = 0.5


@dataclass(frozen=True)
class Task:
    """A named objective plus its parameters.

    Attributes:
        name: One of :data:`TASK_NAMES`.
        step_height: ``climb``: height of the step [m] (``None``: half the creature's rest height).
        step_gap: ``climb``: distance from the creature's front to the step edge [m].
        target: ``reach``: target point [m] (``None``: two body lengths ahead of the rest COM).
    """

    name: str = "walk"
    step_height: float | None = None
    step_gap: float = 0.1
    target: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.name not in TASK_NAMES:
            raise ValueError(f"task: expected one of {TASK_NAMES}, got {self.name!r}")
        if self.step_height is not None and not (math.isfinite(self.step_height) and self.step_height > 0):
            raise ValueError(f"task.step_height: expected a positive height [m], got {self.step_height!r}")
        if self.target is not None and (len(self.target) != 3 or not all(math.isfinite(v) for v in self.target)):
            raise ValueError(f"task.target: expected three finite coordinates [m], got {self.target!r}")

    @property
    def unit(self) -> str:
        return {"walk-efficient": "m/J"}.get(self.name, "m")

    @property
    def is_distance(self) -> bool:
        return self.name != "walk-efficient"

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    @classmethod
    def from_dict(cls, d: dict | str) -> Task:
        if isinstance(d, str):
            return cls(name=d)
        allowed = {f.name for f in fields(cls)}
        unknown = set(d) - allowed
        if unknown:
            raise ValueError(f"task: unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}")
        d = dict(d)
        if d.get("target") is not None:
            d["target"] = tuple(float(v) for v in d["target"])
        return cls(**d)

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
        work: Positive actuator work [J].
    """

    fitness: NDArray[np.float64]
    failed: NDArray[np.bool_]
    distance: NDArray[np.float64]
    body_lengths: NDArray[np.float64]
    height_gain: NDArray[np.float64]
    work: NDArray[np.float64]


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
        work: Positive actuator work [J], shape (W,).
        failed: Failure flags, shape (W,).
    """
    rest = spec.rest_com
    distance = final_com[:, 0] - rest[0]
    height_gain = com_max_y - rest[1]
    if task.name == "walk":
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
        fitness = np.linalg.norm(target - rest) - np.linalg.norm(final_com - target, axis=1)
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
