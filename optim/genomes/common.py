"""What every genome family shares: the file format's version, the seeded draw of weighted choices, and the
robustness nudges (a program's ``perturbed_copies``)."""

from __future__ import annotations

import bisect
import functools
import math
from typing import Self

import numpy as np

#: Version 2 added the wave op-codes (7-entry op lists); version 1 files (4-entry ops only) still load.
CONTROLLER_FORMAT_VERSION = 2
#: Version 3: a CPG with contact feedback (``feedback``, ``foot``, ``leg_phase``), which a reader of version 2
#: would run open-loop; it is written only for such a program, so every other file stays version 2.
FEEDBACK_FORMAT_VERSION = 3
READABLE_CONTROLLER_FORMAT_VERSIONS = (1, 2, 3)

#: Seed of :func:`~crawlies.optim.genomes.perturbed_copies`: ``crawlies replay --perturb`` and ``crawlies
#: compare``'s re-scoring of a best genome draw the same copies, so their numbers agree.
PERTURB_SEED = 0


@functools.lru_cache(maxsize=256)
def _cumulative(weights: tuple[float, ...]) -> tuple[float, ...]:
    # Computed as Generator.choice computes it: p = w / sum(w), cdf = cumsum(p) / cdf[-1].
    w = np.asarray(weights, dtype=np.float64)
    cdf = (w / w.sum()).cumsum()
    cdf /= cdf[-1]
    return tuple(cdf.tolist())


def weighted_index(rng: np.random.Generator, weights) -> int:
    """Index i with probability weights[i] / Σ weights: the very draw of ``rng.choice(len(weights),
    p=weights / Σ weights)`` (one ``rng.random()`` against the same cumulative table, so the random
    stream and every evolved result are unchanged) at a fraction of its cost (~1 µs instead of ~15 µs).
    """
    key = weights if type(weights) is tuple else tuple(float(x) for x in weights)
    return bisect.bisect_right(_cumulative(key), rng.random())


def check_sigma(sigma: float) -> None:
    """``ValueError`` unless ``sigma``, a relative nudge size, is a finite number >= 0."""
    if not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma: expected a finite relative size >= 0, got {sigma!r}")


class Perturbable:
    """A program whose continuous parameters can be nudged: the robustness probe of :func:`crawlies.replay`
    (a gait whose distance changes a lot under a nudge of, say, 1e-6 rides on chaotic contact dynamics rather
    than on a pattern) and a robust task's copies. Each family implements :meth:`perturbed`."""

    def perturbed(self, rng: np.random.Generator, sigma: float) -> Self:
        """A copy with every continuous parameter nudged by relative noise of ``sigma`` drawn from ``rng``; the
        structure (op kinds, targets, tree shapes) is kept, and ``sigma`` 0 gives an equal program."""
        raise NotImplementedError

    def perturbed_copies(self, copies: int, sigma: float, *, seed: int = PERTURB_SEED) -> list[Self]:
        """``copies`` nudged copies (:meth:`perturbed`, one generator seeded ``seed``): the robustness probe's
        batch (:data:`PERTURB_SEED`), or a robust task's (:data:`~crawlies.kernels.tasks.ROBUST_SEED`)."""
        check_sigma(sigma)
        rng = np.random.default_rng(seed)
        return [self.perturbed(rng, sigma) for _ in range(copies)]
