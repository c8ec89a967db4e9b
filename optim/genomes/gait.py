"""The gait-structured controller's genome: a few tens of numbers that decode to a periodic controller.

A legged animal moves every leg with the same stroke, shifted in time: a trot is one stroke with the
diagonal legs half a cycle apart. The gait genome says exactly that and no more:

- one stride frequency *f* [Hz] for the whole body;
- one phase offset per leg; with ``symmetric`` (a *symmetrical* gait in Hildebrand's sense: walk, trot,
  pace), one per left–right pair, the right leg of each pair half a stride after the left;
- one **stroke**: for the *k*-th muscle of every leg (the same role in each, see
  :mod:`crawlies.creatures.limbs`) an amplitude, a phase and an offset, and for the *k*-th claw of every
  leg a phase and an offset;
- for every channel outside the legs (body muscles, actuated joints, body claws) its own amplitude, phase
  and offset;
- with ``contact_feedback``, two more: a feedback gain and the stroke's lift-off phase. Each leg's channels
  are then held back while its foot is loaded near lift-off (:class:`~crawlies.optim.genomes.cpg.CpgProgram`'s
  Tegotae rule), so a foot stays planted until the body has moved over it;
- with ``stance_warp``, two more: a **stance share** and the stance's centre in the stride. Every leg's clock
  then runs slowly through one half of its stride and quickly through the other (the CPG's phase warp,
  θ − k sin(θ − ω), with the same k for every leg and ω at the same point of each leg's stride), so one
  stroke can have a long, even stance and a quick swing where a plain sine spends half of every stride on
  each.

It decodes to a :class:`~crawlies.optim.genomes.cpg.CpgProgram` with one shared frequency, channel *j*
of leg *ℓ* in role *r* being ``u_j(t) = clip(o_r + a_r · sin(2π f t + φ_r + θ_ℓ), −1, 1)``: the stance
share of a stroke (how long a muscle is held past its mid-length) is set by how far the offset pushes
the clipped sine to one side. Because the decoding is linear in the genome (phases are not wrapped), the
CPG's gradients from the differentiable rollout map back through its transpose exactly, and every
optimizer that takes a vector — the GA's blend crossover, CMA-ES, NLopt, ``grad`` — works on it. A run's
``best.json`` holds the decoded CPG program, so replays, renders and exports need nothing new.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.limbs import Leg, mirror_pairs, require_legs
from crawlies.creatures.spec import CreatureSpec
from crawlies.optim.genomes.cpg import CpgProgram


@dataclass(frozen=True)
class GaitConfig:
    """Bounds of the gait genome.

    Attributes:
        min_frequency, max_frequency: Stride frequency bounds [Hz].
        max_amplitude: Largest stroke amplitude, as a share of a muscle's command range [-]. Strokes much
            larger than half the range throw the body into hops and bounds rather than steps.
        symmetric: The right leg of each left–right pair moves half a stride after the left (Hildebrand's
            symmetrical gaits); else every leg has a free phase (bounds and gallops become possible).
        contact_feedback: Hold each leg in stance while its foot is loaded (two more genes: the gain and the
            lift-off phase). Not differentiable: the gradient path refuses such programs.
        max_feedback: Largest feedback gain [rad/s per body weight]; a leg carrying a quarter of the body
            is held against a stride of f Hz from a gain of about 8π f.
        feedback_limit: The most a leg's feedback may slow its phase, as a share of 2π f (0: no limit, legs
            can be held in stance for good; below 1 every leg keeps stepping).
        stance_warp: Warp every leg's stride clock (two more genes: the warp's strength, up to ``max_warp``, and
            the stride phase it is slowest at). Not differentiable yet: the gradient path refuses such programs.
        max_warp: Largest warp strength k in (0, 1); the slow half then takes about 1/2 + k/π of each stride.
    """

    min_frequency: float = 0.5
    max_frequency: float = 3.0
    max_amplitude: float = 0.6
    symmetric: bool = False
    contact_feedback: bool = False
    max_feedback: float = 80.0
    feedback_limit: float = 0.0
    stance_warp: bool = False
    max_warp: float = 0.8

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min_frequency) and math.isfinite(self.max_frequency)
                and 0 < self.min_frequency <= self.max_frequency):
            raise ValueError("gait: expected 0 < min_frequency <= max_frequency, "
                             f"got {self.min_frequency!r}, {self.max_frequency!r}")
        if not (math.isfinite(self.max_amplitude) and 0 < self.max_amplitude <= 2):
            raise ValueError(f"gait.max_amplitude: expected a number in (0, 2], got {self.max_amplitude!r}")
        for name in ("symmetric", "contact_feedback", "stance_warp"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"gait.{name}: expected true or false, got {getattr(self, name)!r}")
        if not (isinstance(self.feedback_limit, int | float) and 0.0 <= self.feedback_limit < 1.0):
            raise ValueError(f"gait.feedback_limit: expected a share in [0, 1), got {self.feedback_limit!r}")
        if isinstance(self.max_warp, bool) or not (isinstance(self.max_warp, int | float)
                                                   and 0.0 < self.max_warp <= 0.95):
            raise ValueError(f"gait.max_warp: expected a strength in (0, 0.95], got {self.max_warp!r}")
        if not (math.isfinite(self.max_feedback) and 0 < self.max_feedback <= 1000):
            raise ValueError(f"gait.max_feedback: expected a number in (0, 1000], got {self.max_feedback!r}")


@dataclass(frozen=True)
class GaitLayout:
    """How a gait genome of one creature maps onto its CPG channels: ``cpg = matrix · x + bias``.

    ``cpg`` stacks the CPG program's per-channel frequency, amplitude, phase and offset, then with contact
    feedback its feedback gain and leg phase, and with a stance warp its warp strength and centre (shape
    (fields · channel_count,), fields 4, 6 or 8: :attr:`field_names`); ``x`` is the genome in the unit box
    (shape (dimension,)).

    Attributes:
        legs: The creature's legs.
        names: One name per genome entry (``frequency``, ``leg 2 phase``, ``role 0 amplitude``, ...).
        matrix: Shape (fields · channel_count, dimension).
        bias: Shape (fields · channel_count,).
        feet: Per channel, the foot node of its leg (-1 outside the legs); used with contact feedback.
    """

    legs: tuple[Leg, ...]
    names: tuple[str, ...]
    matrix: NDArray[np.float64]
    bias: NDArray[np.float64]
    feet: tuple[int, ...] = ()
    feedback_limit: float = 0.0
    warp: bool = False

    @property
    def dimension(self) -> int:
        return len(self.names)

    @property
    def field_names(self) -> tuple[str, ...]:
        return field_names(bool(self.feet), self.warp)

    @property
    def fields(self) -> int:
        return len(self.field_names)

    @property
    def channel_count(self) -> int:
        return self.bias.shape[0] // self.fields

    def program(self, x: NDArray[np.float64]) -> CpgProgram:
        """The CPG program of genome ``x`` (clipped into the unit box)."""
        x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
        if x.shape != (self.dimension,):
            raise ValueError(f"gait: genome shape: expected ({self.dimension},), got {x.shape}")
        values = (self.matrix @ x + self.bias).reshape(self.fields, -1)
        rows = {name: tuple(float(v) for v in row) for name, row in zip(self.field_names, values, strict=True)}
        return CpgProgram(rows["frequency"], rows["amplitude"], rows["phase"], rows["offset"],
                          feedback=rows.get("feedback", ()), foot=self.feet, leg_phase=rows.get("leg_phase", ()),
                          feedback_limit=self.feedback_limit, warp=rows.get("warp", ()),
                          warp_phase=rows.get("warp_phase", ()))

    def vector_gradient(self, grad: NDArray[np.float64]) -> NDArray[np.float64]:
        """d fitness / d genome from d fitness / d (frequency, amplitude, phase, offset), shape (4, channels)."""
        return self.matrix[: 4 * self.channel_count].T @ np.asarray(grad, dtype=np.float64).reshape(-1)


def field_names(feedback: bool, warp: bool) -> tuple[str, ...]:
    """The CPG fields a gait layout stacks, in order (:class:`GaitLayout`)."""
    return (("frequency", "amplitude", "phase", "offset") + (("feedback", "leg_phase") if feedback else ())
            + (("warp", "warp_phase") if warp else ()))


class _Builder:
    """Accumulates genome entries and their columns of the layout matrix."""

    def __init__(self, channel_count: int, names: tuple[str, ...]) -> None:
        self.c = channel_count
        self.field = {name: i for i, name in enumerate(names)}
        self.columns: list[NDArray[np.float64]] = []
        self.names: list[str] = []
        self.bias = np.zeros(len(names) * channel_count)

    def entry(self, name: str, targets: list[tuple[int, int]], scale: float) -> None:
        """A genome entry that adds ``scale`` × x to each (field, channel) target (field 0-3: f, a, p, o; the
        others' indices in ``self.field``)."""
        column = np.zeros(self.bias.shape[0])
        for fld, channel in targets:
            column[fld * self.c + channel] += scale
        self.columns.append(column)
        self.names.append(name)

    def stroke(self, name: str, channels: list[int], *, amplitude: float | None, warped: bool = False) -> None:
        """Amplitude (unless ``None``: fixed at 1), phase and offset entries shared by ``channels``; a ``warped``
        stroke's phase moves its warp centre too, so the warp stays at one point of the leg's stride."""
        if amplitude is not None:
            self.entry(f"{name} amplitude", [(1, j) for j in channels], amplitude)
        else:
            self.bias[[self.c + j for j in channels]] = 1.0
        phase_fields = (2, self.field["warp_phase"]) if warped else (2,)
        self.entry(f"{name} phase", [(k, j) for j in channels for k in phase_fields], 2.0 * math.pi)
        self.entry(f"{name} offset", [(3, j) for j in channels], 2.0)
        self.bias[[3 * self.c + j for j in channels]] = -1.0


def gait_layout(spec: CreatureSpec, config: GaitConfig | None = None) -> GaitLayout:
    """The gait genome layout of a legged creature (``ValueError`` for one without legs)."""
    config = config or GaitConfig()
    legs = require_legs(spec, advice="the gait controller drives legs: use opcodes, trees or cpg")
    claw_channel0 = spec.channel_count - len(spec.claws)
    feedback, warp = config.contact_feedback, config.stance_warp
    b = _Builder(spec.channel_count, field_names(feedback, warp))
    b.entry("frequency", [(0, j) for j in range(spec.channel_count)], config.max_frequency - config.min_frequency)
    b.bias[: spec.channel_count] = config.min_frequency
    channels_of = [list(leg.muscles) + [claw_channel0 + k for k in leg.claws] for leg in legs]
    pairs = mirror_pairs(legs) if config.symmetric else []
    paired = {i for pair in pairs for i in pair}
    # A leg's phase moves its channels' phases and, with feedback, its leg phase (fields 2 and 5) alike.
    phase_fields = (2, b.field["leg_phase"]) if feedback else (2,)
    for p, (left, right) in enumerate(pairs):
        b.entry(f"pair {p} phase", [(k, j) for j in channels_of[left] + channels_of[right] for k in phase_fields],
                2.0 * math.pi)
        for k in phase_fields:
            b.bias[[k * b.c + j for j in channels_of[right]]] += math.pi  # half a stride after the left
    for i, channels in enumerate(channels_of):
        if i not in paired:
            b.entry(f"leg {i} phase", [(k, j) for j in channels for k in phase_fields], 2.0 * math.pi)
    for r in range(max(len(leg.muscles) for leg in legs)):
        b.stroke(f"role {r}", [leg.muscles[r] for leg in legs if r < len(leg.muscles)],
                 amplitude=config.max_amplitude, warped=warp)
    for r in range(max(len(leg.claws) for leg in legs)):
        b.stroke(f"claw role {r}", [claw_channel0 + leg.claws[r] for leg in legs if r < len(leg.claws)],
                 amplitude=None, warped=warp)
    in_legs = {j for channels in channels_of for j in channels}
    for j in range(spec.channel_count):
        if j not in in_legs:
            b.stroke(f"channel {j}", [j], amplitude=None if j >= claw_channel0 else config.max_amplitude)
    feet: tuple[int, ...] = ()
    if feedback:
        leg_channels = sorted(in_legs)
        b.entry("feedback gain", [(b.field["feedback"], j) for j in leg_channels], config.max_feedback)
        b.entry("lift-off phase", [(b.field["leg_phase"], j) for j in leg_channels], 2.0 * math.pi)
        foot_of = {j: leg.foot for leg, channels in zip(legs, channels_of, strict=True) for j in channels}
        feet = tuple(foot_of.get(j, -1) for j in range(spec.channel_count))
    if warp:  # one strength for every leg's channels, centred at one point of each leg's stride
        leg_channels = sorted(in_legs)
        b.entry("stance share", [(b.field["warp"], j) for j in leg_channels], config.max_warp)
        b.entry("stance centre", [(b.field["warp_phase"], j) for j in leg_channels], 2.0 * math.pi)
    return GaitLayout(legs, tuple(b.names), np.stack(b.columns, axis=1), b.bias, feet,
                      config.feedback_limit if feedback else 0.0, warp)
