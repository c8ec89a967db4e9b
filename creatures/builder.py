"""The scripting API: describe a creature in a few lines of Python.

Example:
    >>> b = CreatureBuilder(dims=2, name="hopper")
    >>> i = b.node((0.0, 0.3), mass=1.0)
    >>> j = b.node((0.2, 0.3), mass=1.0)
    >>> k = b.node((0.1, 0.05), mass=0.5)
    >>> b.bone(i, j); b.muscle(i, k, stiffness=800.0); b.muscle(j, k, stiffness=800.0)
    >>> spec = b.build()

Defaults for stiffness and damping scale with the masses they connect, so that a creature built with
defaults is stiff yet stable at the default 1 ms time step whatever its size.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from fractions import Fraction

import numpy as np

from crawlies.creatures.spec import AngularSpring, Bone, Claw, CreatureSpec, Muscle, Node, validate_spec

#: Default bone stiffness per kilogram of reduced mass [N/m/kg]: natural frequency ~224 rad/s,
#: a fifth of the explicit-integration limit at dt = 1 ms even with several bones per node.
BONE_STIFFNESS_PER_KG = 5.0e4
#: Default muscle stiffness as a fraction of the bone default [-].
MUSCLE_STIFFNESS_FRACTION = 0.1
#: Default damping ratio of bones and muscles [-].
DAMPING_RATIO = 0.3


def is_strength(value: object) -> bool:
    """Whether ``value`` is a muscle strength multiplier: a finite number > 0 (not a bool)."""
    return not isinstance(value, bool) and isinstance(value, (int, float)) and 0.0 < value < math.inf


def _limit(value):
    """A force or torque cap as a float; anything else is passed on for validation to name."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    return value


def _fma(a: float, b: float, c: float) -> float:
    """``a * b + c`` rounded once (``math.fma`` arrives only with Python 3.13); plain arithmetic for an infinite
    or NaN operand, which a Fraction cannot hold (validate_spec then names the node)."""
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
        return a * b + c
    return float(Fraction(a) * Fraction(b) + Fraction(c))


def dot(u: Iterable[float], v: Iterable[float]) -> float:
    """Sum of ``u[i] * v[i]``, one fused multiply-add after another, each rounded once.

    Creature geometry must not depend on the machine. NumPy's ``dot`` and ``linalg.norm`` of a vector go
    through the BLAS, whose kernel, and so whether it fuses the multiply-adds, depends on the CPU and the
    NumPy build: the shipped creature files were written by one that fused them, and NumPy 2.4.6 on
    another machine differed from them in the last bit of 16 of their 486 rest lengths. This computes the
    fused chain exactly, so every machine gets the files' numbers.
    """
    acc = 0.0
    for a, b in zip(u, v, strict=True):
        acc = _fma(float(a), float(b), acc)
    return acc


def norm(v: Iterable[float]) -> float:
    """Euclidean length of ``v``, the same on every machine (see :func:`dot`)."""
    v = list(v)
    return math.sqrt(dot(v, v))


def _reduced_mass(m1: float, m2: float) -> float:
    # NaN for invalid masses, so validate_spec reports the node instead of a ZeroDivisionError here.
    if not (m1 > 0.0 and m2 > 0.0):
        return math.nan
    return m1 * m2 / (m1 + m2)


def _default_damping(stiffness: float, mass: float) -> float:
    """``DAMPING_RATIO`` of critical damping [N s/m]; NaN (reported by validate_spec) for invalid inputs."""
    product = float(stiffness) * float(mass)
    return 2.0 * DAMPING_RATIO * math.sqrt(product) if product >= 0.0 else math.nan


def _forward(forward: Sequence[float]) -> tuple:
    """The forward axis as a tuple of floats where it can be one; anything else is passed on for validation."""
    try:
        return tuple(float(c) for c in forward)
    except (TypeError, ValueError):
        return tuple(forward) if isinstance(forward, (list, tuple)) else (forward,)


class CreatureBuilder:
    """Accumulates nodes and elements and builds a validated :class:`CreatureSpec`.

    Args:
        dims: 2 (x–y plane) or 3.
        name: Creature name.
        description: One line for humans.
        forward: The body's forward axis at rest (default +x); see :class:`CreatureSpec`.
    """

    def __init__(self, dims: int = 3, name: str = "creature", *, description: str = "",
                 forward: Sequence[float] = (1.0, 0.0, 0.0)) -> None:
        if dims not in (2, 3):
            raise ValueError(f"CreatureBuilder: dims: expected 2 or 3, got {dims!r}")
        self.dims = dims
        self.name = name
        self.description = description
        self.forward = forward
        self._nodes: list[Node] = []
        self._bones: list[Bone] = []
        self._muscles: list[Muscle] = []
        self._angular: list[AngularSpring] = []
        self._claws: list[Claw] = []

    # -- elements -------------------------------------------------------------------------------------
    def node(
        self,
        position: Sequence[float],
        *,
        mass: float = 1.0,
        radius: float = 0.05,
        friction: float = 0.8,
        name: str | None = None,
    ) -> int:
        """Add a point mass at ``position`` [m] ((x, y) or (x, y, z)); return its index."""
        pos = tuple(float(c) for c in position)
        if len(pos) == 2:
            pos = (*pos, 0.0)
        if len(pos) != 3:
            raise ValueError(f"node {len(self._nodes)}: position: expected 2 or 3 coordinates, got {position!r}")
        self._nodes.append(Node(pos, float(mass), float(radius), float(friction), name))
        return len(self._nodes) - 1

    def bone(self, i: int, j: int, stiffness: float | None = None, rest_length: float | None = None,
             *, damping: float | None = None) -> int:
        """Add a stiff link between nodes i and j; return its bone index."""
        k, c, length = self._spring_defaults(i, j, stiffness, damping, rest_length, 1.0)
        self._bones.append(Bone(i, j, length, k, c))
        return len(self._bones) - 1

    def muscle(
        self,
        i: int,
        j: int,
        stiffness: float | None = None,
        damping: float | None = None,
        rest_length: float | None = None,
        min_ratio: float = 0.6,
        max_ratio: float = 1.4,
        *,
        time_constant: float = 0.05,
        name: str | None = None,
        max_force: float = math.inf,
        strength: float = 1.0,
    ) -> int:
        """Add an actuated spring between nodes i and j; return its muscle index (= its channel).

        ``max_force`` [N] caps the magnitude of the muscle's force (see :class:`Muscle`). Without an explicit
        ``stiffness``, the muscle is ``strength`` times as stiff as the default for these masses (the
        default damping stays the same fraction of critical).
        """
        if not is_strength(strength):
            raise ValueError(f"{self.name}: muscle {i}-{j}: strength: expected a finite number > 0, got {strength!r}")
        k, c, length = self._spring_defaults(i, j, stiffness, damping, rest_length,
                                             MUSCLE_STIFFNESS_FRACTION * float(strength))
        ratios = float(min_ratio), float(max_ratio)
        self._muscles.append(Muscle(i, j, length, k, c, *ratios, float(time_constant), name, _limit(max_force)))
        return len(self._muscles) - 1

    def angular_spring(
        self,
        i: int,
        j: int,
        k: int,
        stiffness: float | None = None,
        target: float | None = None,
        actuated: bool = False,
        *,
        damping: float | None = None,
        range: float = 0.6,  # the physical name, though it shadows the builtin
        max_torque: float = math.inf,
    ) -> int:
        """Add a torsional spring on the angle at node j between j→i and j→k; return its index.

        ``target=None`` uses the rest-pose angle. Default stiffness gives the joint a linear stiffness
        at its shorter arm of a tenth of a default bone's. ``max_torque`` [N m] caps the magnitude of its
        torque (see :class:`AngularSpring`).
        """
        self._check_index(i, j, k)
        rest = np.array([n.position for n in self._nodes])
        if target is None:
            target = rest_angle(rest[i], rest[j], rest[k], self.dims)
        arm = min(norm(rest[i] - rest[j]), norm(rest[k] - rest[j]))
        m = _reduced_mass(self._nodes[i].mass, self._nodes[k].mass)
        if stiffness is None:
            stiffness = 0.1 * BONE_STIFFNESS_PER_KG * m * arm * arm
        if damping is None:
            damping = _default_damping(stiffness, m * arm * arm)
        self._angular.append(
            AngularSpring(
                i, j, k, float(target), float(stiffness), float(damping), bool(actuated), float(range),
                _limit(max_torque),
            )
        )
        return len(self._angular) - 1

    def claw(self, i: int, strength: float, *, stiffness: float | None = None, damping: float | None = None) -> int:
        """Let node i grip the ground with up to ``strength`` [N]; return the claw index."""
        self._check_index(i)
        m = self._nodes[i].mass
        if stiffness is None:
            stiffness = BONE_STIFFNESS_PER_KG * 0.2 * m
        if damping is None:
            damping = _default_damping(stiffness, m)
        self._claws.append(Claw(i, float(strength), float(stiffness), float(damping)))
        return len(self._claws) - 1

    # -- building -------------------------------------------------------------------------------------
    def build(self, *, source: str | None = None) -> CreatureSpec:
        """Return the validated spec; raises :class:`CreatureFormatError` naming the bad element.

        Args:
            source: What errors name as the origin (a file path when loading); default ``builder '<name>'``.
        """
        spec = CreatureSpec(
            name=self.name,
            dims=self.dims,
            nodes=tuple(self._nodes),
            bones=tuple(self._bones),
            muscles=tuple(self._muscles),
            angular_springs=tuple(self._angular),
            claws=tuple(self._claws),
            description=self.description,
            forward=_forward(self.forward),
        )
        return validate_spec(spec, source=source or f"builder {self.name!r}")

    # -- helpers --------------------------------------------------------------------------------------
    def _check_index(self, *indices: int) -> None:
        for i in indices:
            if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < len(self._nodes):
                raise ValueError(f"{self.name}: node index {i!r} out of range [0, {len(self._nodes) - 1}]")

    def _spring_defaults(self, i, j, stiffness, damping, rest_length, fraction):
        self._check_index(i, j)
        if rest_length is None:
            length = norm(np.array(self._nodes[i].position) - np.array(self._nodes[j].position))
        else:  # a file's springs give theirs: no arrays to build, which shows on large bodies
            length = float(rest_length)
        m = _reduced_mass(self._nodes[i].mass, self._nodes[j].mass)
        k = fraction * BONE_STIFFNESS_PER_KG * m if stiffness is None else float(stiffness)
        c = _default_damping(k, m) if damping is None else float(damping)
        return k, c, length


def rest_angle(pa: np.ndarray, pb: np.ndarray, pc: np.ndarray, dims: int) -> float:
    """Angle at ``pb`` between pb→pa and pb→pc [rad], with the simulator's convention (see AngularSpring)."""
    u, v = np.asarray(pa, float) - pb, np.asarray(pc, float) - pb
    norms = norm(u) * norm(v)
    if not norms > 0.0:
        return math.nan  # coincident nodes: validate_spec names them
    if dims == 2:
        ang = math.atan2(u[0] * v[1] - u[1] * v[0], u[0] * v[0] + u[1] * v[1])
        return ang % (2.0 * math.pi)
    cos = dot(u, v) / norms
    return math.acos(max(-1.0, min(1.0, cos)))
