"""A world's gait terms and natural-gait fitness do not depend on its batch: scored among W others, in the
memory layout the loop-scoring evaluator hands over, they equal bit for bit what the world scores alone (the
batch of one a replay scores), so a replay reproduces the fitness its generation logged."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.typing import NDArray

from crawlies.creatures.format import load_creature
from crawlies.creatures.gait_batch import GaitTerms, gait_terms
from crawlies.creatures.limbs import find_legs
from crawlies.creatures.spec import CreatureSpec
from crawlies.kernels.gait_objective import GaitObjective, gait_fitness

FPS = 50.0  # the evaluator's recording rate (crawlies.kernels.loop_fitness.LOOP_FPS)
SECONDS = 4.0


def _rotations(yaw: NDArray[np.float64], pitch: NDArray[np.float64], roll: NDArray[np.float64]) -> NDArray[np.float64]:
    """R_y(yaw) R_z(pitch) R_x(roll), shape (F, 3, 3)."""
    def about(axis: int, angle: NDArray[np.float64]) -> NDArray[np.float64]:
        i, j = [k for k in range(3) if k != axis]
        out = np.zeros((len(angle), 3, 3))
        out[:, axis, axis] = 1.0
        out[:, i, i], out[:, j, j] = np.cos(angle), np.cos(angle)
        sign = -1.0 if axis == 1 else 1.0  # R_y's sine sits the other way round
        out[:, i, j], out[:, j, i] = -sign * np.sin(angle), sign * np.sin(angle)
        return out

    return about(1, yaw) @ about(2, pitch) @ about(0, roll)


def _motion(spec: CreatureSpec, feet: list[int], times: NDArray[np.float64], rng: np.random.Generator) -> NDArray:
    """One world's frames (F, N, 3) [m]: the rest pose carried along a wobbling, turning heading, feet lifted in
    turn, the body bobbing low enough for knees to touch, jitter on every node; a fifth of the worlds keep their
    centre of mass still (no travel, no jitter) and so have no stance slip."""
    stride = rng.uniform(0.8, 2.5)  # [Hz]
    still = rng.random() < 0.2
    speed = 0.0 if still else rng.uniform(0.05, 0.5)  # [m/s]
    yaw = rng.uniform(-np.pi, np.pi) + rng.uniform(-0.3, 0.3) * times + 0.1 * np.sin(2 * np.pi * stride * times)
    pitch, roll = (rng.uniform(0.0, 0.1) * np.sin(2 * np.pi * stride * times + rng.uniform(0, 2 * np.pi))
                   for _ in range(2))
    rest = spec.rest_positions
    com = spec.masses @ rest / spec.masses.sum()
    heading = np.stack([np.cos(yaw), np.zeros_like(yaw), -np.sin(yaw)], axis=1)
    travel = np.cumsum(speed * heading, axis=0) / FPS
    bob = -rng.uniform(0.0, 0.1) * np.maximum(0.0, np.sin(2 * np.pi * stride * times))
    p = np.einsum("fij,nj->fni", _rotations(yaw, pitch, roll), rest - com) + (com + travel)[:, None, :]
    p[..., 1] += bob[:, None]
    lift = 0.03 * np.maximum(0.0, np.sin(2 * np.pi * stride * times[:, None] + rng.uniform(0, 2 * np.pi, len(feet))))
    p[:, feet, 1] += lift
    return p + (0.0 if still else rng.normal(0.0, 1e-3, p.shape))


def _as_evaluator_scores(frames: NDArray[np.float32]) -> NDArray[np.float64]:
    """Recorded frames (F, W, N, 3), float32, as LoopScoringEvaluator._score_gait passes them to gait_terms."""
    return np.nan_to_num(np.swapaxes(frames.astype(np.float64), 0, 1))


def _recorded(spec: CreatureSpec, feet: list[int], world_count: int, seed: int):
    """(times (F,), frames (F, W, N, 3) float32 as the rollout records them); one world failed (NaN) if W > 1."""
    times = np.arange(round(SECONDS * FPS) + 1) / FPS
    rng = np.random.default_rng(seed)
    frames = np.stack([_motion(spec, feet, times, rng) for _ in range(world_count)], axis=1).astype(np.float32)
    if world_count > 1:
        frames[times.size // 2:, rng.integers(world_count)] = np.nan
    return times, frames


def _fitness(spec: CreatureSpec, times, terms: GaitTerms):
    return gait_fitness(GaitObjective(), terms, body_length=spec.body_length, duration=float(times[-1]))


@pytest.mark.parametrize("world_count", [1, 7, 64])
@pytest.mark.parametrize("name", ["quadruped-3d", "hexapod-3d", "crab-3d"])
def test_a_worlds_gait_terms_and_fitness_are_the_same_alone_and_in_a_batch(name, world_count):
    """Every world's terms, fitness and penalties in a batch of W equal (==) those of its frames scored alone."""
    spec = load_creature(name)
    feet = [leg.foot for leg in find_legs(spec)]
    times, frames = _recorded(spec, feet, world_count, seed=world_count)
    batch = gait_terms(spec, times, _as_evaluator_scores(frames), feet)
    batch_fitness, batch_penalties = _fitness(spec, times, batch)
    if world_count == 64:  # the batch holds walkers and worlds that stand still (slip undefined)
        assert np.isfinite(batch.stance_slip).any() and np.isnan(batch.stance_slip).any()
    for w in range(world_count):
        alone = gait_terms(spec, times, _as_evaluator_scores(frames[:, w:w + 1].copy()), feet)
        for f in dataclasses.fields(GaitTerms):
            assert np.array_equal(getattr(alone, f.name)[0], getattr(batch, f.name)[w], equal_nan=True), \
                f"world {w} of {world_count}: {f.name}"
        fitness, penalties = _fitness(spec, times, alone)
        assert fitness[0] == batch_fitness[w], f"world {w} of {world_count}: fitness"
        for k, v in penalties.items():
            assert np.array_equal(v[0], batch_penalties[k][w], equal_nan=True), f"world {w} of {world_count}: {k}"
