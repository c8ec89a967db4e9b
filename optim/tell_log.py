"""Checkpoints by replay, for optimizers whose state lives in a library we don't serialise (cmaes, NLopt).

An optimizer whose every random draw comes from its own generator is a deterministic function of the
generator's starting state and what it was told. :class:`TellLog` records exactly that — the starting
state, then per batch the fitness told (plus the gradient, and the candidates when they differ from
the asked ones) — so a checkpoint is the log, and restoring one replays it through the optimizer's
own ask/tell code without a single rollout. A SHA-256 over every asked batch detects a replay that
went elsewhere (another library version, another problem) instead of resuming silently wrong.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class ToldBatch:
    """One batch as told: fitness (batch,), gradient (batch, dimension) or ``None``, candidates or ``None``
    (``None``: the asked batch itself)."""

    fitness: NDArray[np.float64]
    grad: NDArray[np.float64] | None = None
    candidates: NDArray[np.float64] | None = None


class TellLog:
    """The generator's starting state and every batch told since; JSON-ready through :meth:`to_dict`."""

    def __init__(self, initial_rng: Mapping[str, Any]) -> None:
        self.initial_rng = dict(initial_rng)
        self.batches: list[ToldBatch] = []
        self._asked = hashlib.sha256()

    def record(self, asked: NDArray[np.float64], candidates, fitness, grad) -> None:
        """Note one told batch (``asked``: what ask() returned; ``candidates``: what tell() got)."""
        asked = np.ascontiguousarray(asked, dtype=np.float64)
        told = np.asarray(candidates, dtype=np.float64)
        self._asked.update(asked.tobytes())
        self.batches.append(
            ToldBatch(
                fitness=np.array(fitness, dtype=np.float64),
                grad=None if grad is None else np.array(grad, dtype=np.float64),
                candidates=None if np.array_equal(told, asked) else told.copy(),
            )
        )

    @property
    def asked_digest(self) -> str:
        """SHA-256 of every asked batch, in order."""
        return self._asked.hexdigest()

    def to_dict(self) -> dict[str, Any]:
        batches = []
        for b in self.batches:
            entry: dict[str, Any] = {"fitness": b.fitness.tolist()}
            if b.grad is not None:
                entry["grad"] = b.grad.tolist()
            if b.candidates is not None:
                entry["candidates"] = b.candidates.tolist()
            batches.append(entry)
        return {"initial_rng": self.initial_rng, "batches": batches, "asked_sha256": self.asked_digest}

    @staticmethod
    def batches_from_dict(state: Mapping[str, Any]) -> tuple[dict, list[ToldBatch], str]:
        """(initial generator state, batches, asked digest) of a :meth:`to_dict`; ``KeyError``/``TypeError``
        when malformed (the caller's ``load_state_dict`` turns those into ``ValueError``)."""
        batches = []
        for entry in state["batches"]:
            grad, told = entry.get("grad"), entry.get("candidates")
            batches.append(
                ToldBatch(
                    fitness=np.asarray(entry["fitness"], dtype=np.float64),
                    grad=None if grad is None else np.asarray(grad, dtype=np.float64),
                    candidates=None if told is None else np.asarray(told, dtype=np.float64),
                )
            )
        return dict(state["initial_rng"]), batches, str(state["asked_sha256"])


def check_replay(name: str, log: TellLog, expected_digest: str, rng: np.random.Generator, expected_rng) -> None:
    """Raise ``ValueError`` unless a replay asked the recorded batches and left the generator as saved."""
    if log.asked_digest != expected_digest:
        raise ValueError(
            f"optimizer state ({name}): replaying the told batches asked different candidates than the run did "
            "(another library version or problem?)"
        )
    if dict(rng.bit_generator.state) != dict(expected_rng):
        raise ValueError(f"optimizer state ({name}): replay left the generator in another state than the checkpoint")
