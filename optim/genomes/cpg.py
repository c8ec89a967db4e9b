"""Periodic (CPG) controllers: amplitude, phase, frequency and offset per channel — the standard continuous
baseline of the differentiable-physics literature, and the program the gait genome (:mod:`.gait`) decodes to.

Also the chain rule from the device arrays' gradients to the CPG's parameters and to its unit-box genome
(:meth:`CpgProgram.parameter_gradient`, :func:`cpg_vector_gradient`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.limits import LIMITS
from crawlies.creatures.spec import CreatureSpec
from crawlies.optim.genomes.common import Perturbable

#: Row order of a CPG gradient, shape (4, channel_count).
CPG_FIELDS = ("frequency", "amplitude", "phase", "offset")
#: The strongest phase warp a nudged program keeps (|k| < 1 keeps the warped phase increasing).
WARP_LIMIT = 0.95


@dataclass(frozen=True)
class CpgConfig:
    """Bounds of periodic controllers.

    Attributes:
        min_frequency, max_frequency: Oscillation frequency bounds [Hz].
        shared_frequency: One frequency for all channels (else one per channel).
    """

    min_frequency: float = 0.5
    max_frequency: float = 3.0
    shared_frequency: bool = True

    def __post_init__(self) -> None:
        if not 0 < self.min_frequency <= self.max_frequency:
            raise ValueError(
                "CpgConfig: expected 0 < min_frequency <= max_frequency, "
                f"got {self.min_frequency}, {self.max_frequency}"
            )

    def dimension(self, channel_count: int) -> int:
        """Length of the unit-box genome vector."""
        return (1 if self.shared_frequency else channel_count) + 3 * channel_count


@dataclass(frozen=True)
class CpgProgram(Perturbable):
    """u_k(t) = offset_k + amplitude_k · sin(2π f_k t + phase_k − lag_k), clipped to [-1, 1] (claws: closed if > 0).

    Without contact feedback lag_k = 0: an open-loop pattern. With it (``feedback`` given), channel k belongs to
    the leg whose foot is node ``foot[k]``, and its lag grows while that foot is loaded near its lift-off
    (Tegotae, Owaki et al. 2013): d lag_k / dt = feedback_k · N · cos(2π f_k t + leg_phase_k − lag_k), N the
    foot's load in body weights (:func:`crawlies.kernels.control.cpg_lag_next`). A loaded leg is held in
    stance until it unloads, so stance can coincide with contact.

    Attributes:
        frequency: [Hz], shape (channel_count,).
        amplitude: [-], shape (channel_count,).
        phase: [rad], shape (channel_count,).
        offset: [-], shape (channel_count,).
        feedback: Contact-feedback gain [rad/s per body weight], shape (channel_count,), or empty for none.
        foot: The foot node (creature-local index) whose load drives channel k, -1 for none; empty or
            (channel_count,).
        leg_phase: Phase [rad] of channel k's leg at which its foot lifts off; empty or (channel_count,).
        feedback_limit: With feedback, the most feedback_k · N may reach, as a share of 2π f_k (0: no limit).
            Below 1 the phase always advances: a loaded leg is slowed in stance, never held for good, so
            every leg of a standing body cannot lock at once.
        warp: Phase-warp strength k_k in (-1, 1), shape (channel_count,), or empty for none: the sine's argument
            θ_k = 2π f_k t + phase_k − lag_k becomes θ_k − k_k · sin(θ_k − warp_phase_k), which runs 1 − k_k
            times as fast where θ_k is near warp_phase_k and 1 + k_k times half a cycle later. The stroke keeps
            its range and period and spends a share of about 1/2 + k/π of each cycle in its slow half (a long,
            even stance and a quick swing).
        warp_phase: ω_k [rad], the centre of the slow half; empty or (channel_count,).
    """

    frequency: tuple[float, ...]
    amplitude: tuple[float, ...]
    phase: tuple[float, ...]
    offset: tuple[float, ...]
    feedback: tuple[float, ...] = ()
    foot: tuple[int, ...] = ()
    leg_phase: tuple[float, ...] = ()
    feedback_limit: float = 0.0
    warp: tuple[float, ...] = ()
    warp_phase: tuple[float, ...] = ()
    kind: str = field(default="cpg", init=False)

    def __post_init__(self) -> None:
        n = len(self.amplitude)
        lengths = {len(self.frequency), len(self.phase), len(self.offset)}
        if lengths != {n}:
            raise ValueError(f"cpg: expected frequency, amplitude, phase and offset of one length, got "
                             f"{[len(self.frequency), n, len(self.phase), len(self.offset)]}")
        if not (isinstance(self.feedback_limit, int | float) and 0.0 <= self.feedback_limit < 1.0):
            raise ValueError(f"cpg: feedback_limit: expected a share in [0, 1), got {self.feedback_limit!r}")
        if (self.feedback or self.foot or self.leg_phase) and \
                not (len(self.feedback) == len(self.foot) == len(self.leg_phase) == n):
            raise ValueError(f"cpg: feedback, foot and leg_phase: expected {n} values each, got "
                             f"{len(self.feedback)}, {len(self.foot)} and {len(self.leg_phase)}")
        if (self.warp or self.warp_phase) and not (len(self.warp) == len(self.warp_phase) == n):
            raise ValueError(f"cpg: warp and warp_phase: expected {n} values each, got {len(self.warp)} and "
                             f"{len(self.warp_phase)}")
        if not all(math.isfinite(k) and abs(k) < 1.0 for k in self.warp) or \
                not all(math.isfinite(v) for v in self.warp_phase):
            raise ValueError("cpg: warp: expected strengths in (-1, 1) and finite phases")

    @property
    def has_warp(self) -> bool:
        return bool(self.warp)

    @property
    def has_feedback(self) -> bool:
        return bool(self.feedback)

    def commands_at(self, t: float) -> NDArray[np.float64]:
        f, a, p, o = (np.array(v) for v in (self.frequency, self.amplitude, self.phase, self.offset))
        arg = 2.0 * np.pi * f * t + p
        if self.has_warp:
            arg = arg - np.array(self.warp) * np.sin(arg - np.array(self.warp_phase))
        return np.clip(o + a * np.sin(arg), -1.0, 1.0)

    @classmethod
    def from_vector(cls, x: NDArray[np.float64], channel_count: int, config: CpgConfig | None = None) -> CpgProgram:
        """Decode a genome in the unit box [0, 1]^dimension (the shared continuous parameter space)."""
        config = config or CpgConfig()
        x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
        if x.shape != (config.dimension(channel_count),):
            raise ValueError(f"cpg: genome shape: expected ({config.dimension(channel_count)},), got {x.shape}")
        nf = 1 if config.shared_frequency else channel_count
        f = config.min_frequency + x[:nf] * (config.max_frequency - config.min_frequency)
        f = np.broadcast_to(f, (channel_count,))
        c = channel_count
        amp = x[nf : nf + c]
        phase = x[nf + c : nf + 2 * c] * 2.0 * np.pi
        offset = x[nf + 2 * c : nf + 3 * c] * 2.0 - 1.0
        fields = [tuple(float(v) for v in arr) for arr in (f, amp, phase, offset)]
        return cls(fields[0], fields[1], fields[2], fields[3])

    def to_dict(self) -> dict:
        d: dict[str, object] = {
            "kind": self.kind,
            "frequency": list(self.frequency),
            "amplitude": list(self.amplitude),
            "phase": list(self.phase),
            "offset": list(self.offset),
        }
        if self.has_feedback:  # only then: files of open-loop programs stay as they were
            d.update(feedback=list(self.feedback), foot=list(self.foot), leg_phase=list(self.leg_phase))
            if self.feedback_limit:
                d["feedback_limit"] = float(self.feedback_limit)
        if self.has_warp:  # likewise
            d.update(warp=list(self.warp), warp_phase=list(self.warp_phase))
        return d

    @classmethod
    def from_dict(cls, d: dict) -> CpgProgram:
        f, a, p, o = (tuple(float(v) for v in d[k]) for k in ("frequency", "amplitude", "phase", "offset"))
        warp, warp_phase = (tuple(float(v) for v in d.get(k, ())) for k in ("warp", "warp_phase"))
        if "feedback" not in d:
            return cls(f, a, p, o, warp=warp, warp_phase=warp_phase)
        return cls(f, a, p, o, feedback=tuple(float(v) for v in d["feedback"]),
                   foot=tuple(_node_index(v) for v in d["foot"]), leg_phase=tuple(float(v) for v in d["leg_phase"]),
                   feedback_limit=float(d.get("feedback_limit", 0.0)), warp=warp, warp_phase=warp_phase)

    def perturbed(self, rng: np.random.Generator, sigma: float) -> CpgProgram:
        """Frequency, amplitude × (1 + N(0, sigma²)); phase and offset + N(0, sigma²) (see
        :meth:`~crawlies.optim.genomes.common.Perturbable.perturbed`)."""

        def nudge(x: float) -> float:
            return float(x * (1.0 + sigma * rng.normal()))

        n = len(self.amplitude)
        nudged = CpgProgram(
            tuple(max(1e-9, nudge(f)) for f in self.frequency),
            tuple(nudge(a) for a in self.amplitude),
            tuple(float(p + sigma * v) for p, v in zip(self.phase, rng.normal(size=n), strict=True)),
            tuple(float(o + sigma * v) for o, v in zip(self.offset, rng.normal(size=n), strict=True)),
        )
        if self.has_feedback:  # (the open-loop program's draws come first, unchanged)
            nudged = replace(nudged, feedback=tuple(nudge(k) for k in self.feedback), foot=self.foot,
                             feedback_limit=self.feedback_limit,
                             leg_phase=tuple(float(p + sigma * v) for p, v in
                                             zip(self.leg_phase, rng.normal(size=n), strict=True)))
        if self.has_warp:
            nudged = replace(nudged, warp=tuple(float(np.clip(k + sigma * v, -WARP_LIMIT, WARP_LIMIT)) for k, v in
                                                zip(self.warp, rng.normal(size=n), strict=True)),
                             warp_phase=tuple(float(p + sigma * v) for p, v in
                                              zip(self.warp_phase, rng.normal(size=n), strict=True)))
        return nudged

    def parameter_gradient(
        self, device_gradient: Mapping[str, NDArray[np.float64]], creature: CreatureSpec
    ) -> NDArray[np.float64]:
        """d fitness / d (frequency [1/Hz], amplitude, phase [1/rad], offset), shape (4, channel_count), from the
        gradients of this world's slice of the compiled ``cpg_*`` arrays (one value per channel each)."""
        return np.stack([device_gradient[f"cpg_{name}"] for name in CPG_FIELDS])


def _node_index(v) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not -1 <= v < LIMITS.node_count:
        raise ValueError(f"cpg: foot: expected node indices (integers from -1 below {LIMITS.node_count:,}), "
                         f"got {v!r}")
    return v


def cpg_vector_gradient(grad: NDArray[np.float64], config: CpgConfig) -> NDArray[np.float64]:
    """d fitness / d genome for the unit-box genome of :meth:`CpgProgram.from_vector` (inside the box), from
    :meth:`CpgProgram.parameter_gradient`'s (4, channel_count) rows."""
    g = np.asarray(grad, dtype=np.float64)
    c = g.shape[1]
    span = config.max_frequency - config.min_frequency
    frequency = g[0].sum(keepdims=True) if config.shared_frequency else g[0]
    return np.concatenate([frequency * span, g[1], g[2] * 2.0 * np.pi, g[3] * 2.0])[: config.dimension(c)]
