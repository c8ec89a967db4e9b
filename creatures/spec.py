"""Frozen creature specifications: the morphology of one spring-mass creature, in SI units, y up.

A spec is pure data. It is produced by :class:`~crawlies.creatures.builder.CreatureBuilder` or by
:func:`~crawlies.creatures.format.load_creature`, validated by :func:`validate_spec`, and compiled by
``crawlies.kernels`` into device arrays.

Actuation channels: every controller writes one command per *channel*. The channels of a creature are,
in this order, its muscles, its actuated angular springs, then its claws. Muscle and angular channels
take a command in [-1, 1]; claw channels are closed when their command is > 0.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import NoReturn

import numpy as np

FORMAT_VERSION = 1

#: The characters a creature or element name may use: ASCII letters, digits, ``_``, ``.`` and ``-``, starting
#: with a letter or digit, at most 64 long. Names are shared data that end up in file names, captions, glTF node
#: names and log lines, so they are kept to a set that is inert in every one of them (no path separators, no
#: quotes, no control or non-ASCII characters).
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
NAME_RULE = "a name of 1-64 ASCII letters, digits, '_', '.' or '-', starting with a letter or digit"


class CreatureFormatError(ValueError):
    """A creature (file or builder input) is malformed; the message names source, element and field."""


@dataclass(frozen=True)
class Node:
    """A point mass.

    Attributes:
        position: Rest position [m], (x, y, z); z is 0 for a 2D creature.
        mass: Mass [kg].
        radius: Contact radius [m]: the node touches the ground when y - radius < ground height.
        friction: Coulomb friction coefficient with the ground [-].
        name: Optional unique name.
    """

    position: tuple[float, float, float]
    mass: float = 1.0
    radius: float = 0.05
    friction: float = 0.8
    name: str | None = None


@dataclass(frozen=True)
class Bone:
    """A stiff, length-preserving link between nodes ``a`` and ``b``.

    Attributes:
        a, b: Node indices.
        rest_length: Natural length [m].
        stiffness: Axial stiffness [N/m].
        damping: Axial damping [N s/m].
    """

    a: int
    b: int
    rest_length: float
    stiffness: float
    damping: float


@dataclass(frozen=True)
class Muscle:
    """A spring whose natural length the controller commands within [min_ratio, max_ratio] × rest_length.

    A command u in [-1, 1] sets the target natural length: u = -1 → ``min_ratio`` (contracted),
    u = 0 → rest, u = +1 → ``max_ratio`` (extended). The natural length follows the target with a
    first-order lag of time constant ``time_constant``.

    Attributes:
        a, b: Node indices.
        rest_length: Natural length at zero command [m].
        stiffness: Axial stiffness [N/m].
        damping: Axial damping [N s/m].
        min_ratio: Fully contracted natural length / rest_length [-].
        max_ratio: Fully extended natural length / rest_length [-].
        time_constant: Activation time constant [s].
        name: Optional unique name.
        max_force: Largest tension or push the muscle exerts [N]: the spring's force (elastic plus damping)
            is capped at this magnitude, so a stretched muscle pulls no harder than it can. ``inf``
            (the default) leaves the spring law unlimited.
    """

    a: int
    b: int
    rest_length: float
    stiffness: float
    damping: float
    min_ratio: float = 0.6
    max_ratio: float = 1.4
    time_constant: float = 0.05
    name: str | None = None
    max_force: float = math.inf

    @property
    def isometric_force(self) -> float:
        """The pull of the fully contracted muscle held at its rest length [N]: stiffness × (1 − min_ratio) ×
        rest_length, its strength's natural scale (see :meth:`CreatureSpec.with_muscle_caps`)."""
        return self.stiffness * (1.0 - self.min_ratio) * self.rest_length


@dataclass(frozen=True)
class AngularSpring:
    """A torsional spring on the angle at node ``b`` between links b→a and b→c.

    In 2D the angle is signed, measured counter-clockwise from b→a to b→c in [0, 2π); in 3D it is the
    unsigned angle in [0, π]. An actuated spring's target angle is ``target + u * range`` for a
    command u in [-1, 1].

    Attributes:
        a, b, c: Node indices; ``b`` is the vertex.
        target: Target angle [rad].
        stiffness: Torsional stiffness [N m/rad].
        damping: Torsional damping [N m s/rad].
        actuated: Whether a controller channel drives the target.
        range: Maximum target offset of an actuated spring [rad].
        max_torque: Largest torque the spring exerts [N m]: its torque (elastic plus damping) is capped
            at this magnitude. ``inf`` (the default) leaves it unlimited.
    """

    a: int
    b: int
    c: int
    target: float
    stiffness: float
    damping: float
    actuated: bool = False
    range: float = 0.6
    max_torque: float = math.inf


@dataclass(frozen=True)
class Claw:
    """A node that grips the ground when closed and touching it.

    Attributes:
        node: Node index.
        strength: Largest grip force [N] before the grip slips.
        stiffness: Anchor spring stiffness [N/m] holding the node to its grip point.
        damping: Anchor damping [N s/m].
    """

    node: int
    strength: float
    stiffness: float
    damping: float


@dataclass(frozen=True)
class CreatureSpec:
    """One creature's morphology.

    Attributes:
        name: Creature name, e.g. ``"quadruped-3d"``.
        dims: 2 (lives in the x–y plane) or 3.
        nodes, bones, muscles, angular_springs, claws: The elements.
        description: One line for humans.
    """

    name: str
    dims: int
    nodes: tuple[Node, ...]
    bones: tuple[Bone, ...] = ()
    muscles: tuple[Muscle, ...] = ()
    angular_springs: tuple[AngularSpring, ...] = ()
    claws: tuple[Claw, ...] = ()
    description: str = ""

    @property
    def node_count(self) -> int:
        return len(self.nodes)

    @property
    def spring_count(self) -> int:
        """Bones plus muscles (the linear springs the simulator integrates)."""
        return len(self.bones) + len(self.muscles)

    @property
    def actuator_count(self) -> int:
        """Channels taking a command in [-1, 1]: muscles, then actuated angular springs."""
        return len(self.muscles) + sum(1 for s in self.angular_springs if s.actuated)

    @property
    def channel_count(self) -> int:
        """All controller channels: actuators, then claws."""
        return self.actuator_count + len(self.claws)

    @property
    def rest_positions(self) -> np.ndarray:
        """Rest positions [m], shape (node_count, 3)."""
        return np.array([n.position for n in self.nodes], dtype=np.float64).reshape(-1, 3)

    @property
    def masses(self) -> np.ndarray:
        """Node masses [kg], shape (node_count,)."""
        return np.array([n.mass for n in self.nodes], dtype=np.float64)

    @property
    def total_mass(self) -> float:
        return float(self.masses.sum())

    @property
    def body_length(self) -> float:
        """Horizontal extent of the rest pose [m]: the unit of distances reported in body lengths."""
        p = self.rest_positions
        extent = p.max(axis=0) - p.min(axis=0)
        return float(max(extent[0], extent[2], 1e-3))

    def with_muscle_caps(self, fraction: float) -> CreatureSpec:
        """This creature with every muscle's ``max_force`` set to ``fraction`` × its
        :attr:`~Muscle.isometric_force` (``inf``: no caps).

        Raises:
            CreatureFormatError: ``fraction`` is not a positive number.
        """
        if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not fraction > 0:
            raise CreatureFormatError(f"with_muscle_caps: fraction: expected a positive number, got {fraction!r}")
        muscles = tuple(replace(m, max_force=float(fraction) * m.isometric_force) for m in self.muscles)
        return validate_spec(replace(self, muscles=muscles), source=self.name)

    @property
    def rest_com(self) -> np.ndarray:
        """Centre of mass of the rest pose [m], shape (3,)."""
        m = self.masses
        return (self.rest_positions * m[:, None]).sum(axis=0) / m.sum()


def _finite(value: float) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def validate_spec(spec: CreatureSpec, *, source: str = "<builder>") -> CreatureSpec:
    """Check a spec's invariants; raise :class:`CreatureFormatError` naming source, element and field.

    Returns the spec unchanged so it can be used inline.
    """

    def fail(element: str, fld: str, expected: str, actual: object) -> NoReturn:
        raise CreatureFormatError(f"{source}: {element}: field '{fld}': expected {expected}, got {actual!r}")

    if spec.dims not in (2, 3):
        fail("creature", "dims", "2 or 3", spec.dims)
    if not isinstance(spec.name, str) or not NAME_PATTERN.fullmatch(spec.name):
        fail("creature", "name", NAME_RULE, spec.name)
    n = len(spec.nodes)
    if n < 1:
        fail("creature", "nodes", "at least one node", n)

    names: dict[str, str] = {}

    def check_name(element: str, name: str | None) -> None:
        if name is None:
            return
        if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
            fail(element, "name", NAME_RULE, name)
        if name in names:
            fail(element, "name", f"a unique name (already used by {names[name]})", name)
        names[name] = element

    def positive(element: str, fld: str, value: object, *, allow_zero: bool = False) -> None:
        if not _finite(value):  # type: ignore[arg-type]
            fail(element, fld, "a finite number", value)
        if value < 0 or (value == 0 and not allow_zero):  # type: ignore[operator]
            fail(element, fld, "a number >= 0" if allow_zero else "a positive number", value)

    def limit(element: str, fld: str, value: object) -> None:
        """A force or torque cap: positive, and ``inf`` for none."""
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value) or value <= 0:
            fail(element, fld, "a positive number (inf for no limit)", value)

    def index(element: str, fld: str, value: object) -> None:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value < n:
            fail(element, fld, f"a node index in [0, {n - 1}]", value)

    for k, node in enumerate(spec.nodes):
        el = f"node {k}" + (f" ({node.name!r})" if node.name else "")
        pos = node.position
        if len(pos) != 3 or not all(_finite(c) for c in pos):
            fail(el, "position", "three finite numbers", pos)
        if spec.dims == 2 and pos[2] != 0.0:
            fail(el, "position", "z == 0 for a 2D creature", pos[2])
        positive(el, "mass", node.mass)
        positive(el, "radius", node.radius)
        positive(el, "friction", node.friction, allow_zero=True)
        check_name(el, node.name)

    rest = spec.rest_positions
    # Coincident nodes make every spring direction between them undefined.
    for k in range(n):
        d = np.linalg.norm(rest[k + 1 :] - rest[k], axis=1)
        close = np.nonzero(d < 1e-6)[0]
        if close.size:
            other = k + 1 + int(close[0])
            fail(f"node {other}", "position", f"a position distinct from node {k}", tuple(rest[other].tolist()))

    edges: list[tuple[int, int]] = []
    springs: tuple[tuple[str, Sequence[Bone | Muscle]], ...] = (("bone", spec.bones), ("muscle", spec.muscles))
    for kind, items in springs:
        for k, spring in enumerate(items):
            name = getattr(spring, "name", None)
            el = f"{kind} {k}" + (f" ({name!r})" if name else "")
            index(el, "a", spring.a)
            index(el, "b", spring.b)
            if spring.a == spring.b:
                fail(el, "b", f"a node other than a={spring.a}", spring.b)
            positive(el, "rest_length", spring.rest_length)
            positive(el, "stiffness", spring.stiffness)
            positive(el, "damping", spring.damping, allow_zero=True)
            edges.append((spring.a, spring.b))
            if kind == "muscle":
                if not isinstance(spring, Muscle):
                    fail(el, "type", "a Muscle", type(spring).__name__)
                positive(el, "min_ratio", spring.min_ratio)
                positive(el, "max_ratio", spring.max_ratio)
                if spring.min_ratio > 1.0:
                    fail(el, "min_ratio", "a ratio <= 1 (contracted natural length / rest_length)", spring.min_ratio)
                if spring.max_ratio < 1.0:
                    fail(el, "max_ratio", "a ratio >= 1 (extended natural length / rest_length)", spring.max_ratio)
                positive(el, "time_constant", spring.time_constant)
                limit(el, "max_force", spring.max_force)
                check_name(el, spring.name)

    for k, s in enumerate(spec.angular_springs):
        el = f"angular_spring {k}"
        for fld in ("a", "b", "c"):
            index(el, fld, getattr(s, fld))
        if len({s.a, s.b, s.c}) != 3:
            fail(el, "a/b/c", "three distinct nodes", (s.a, s.b, s.c))
        if not _finite(s.target):
            fail(el, "target", "a finite angle in radians", s.target)
        positive(el, "stiffness", s.stiffness)
        positive(el, "damping", s.damping, allow_zero=True)
        positive(el, "range", s.range, allow_zero=True)
        limit(el, "max_torque", s.max_torque)
        edges.extend([(s.a, s.b), (s.b, s.c)])

    claw_nodes: set[int] = set()
    for k, c in enumerate(spec.claws):
        el = f"claw {k}"
        index(el, "node", c.node)
        if c.node in claw_nodes:
            fail(el, "node", "a node without another claw", c.node)
        claw_nodes.add(c.node)
        positive(el, "strength", c.strength)
        positive(el, "stiffness", c.stiffness)
        positive(el, "damping", c.damping, allow_zero=True)

    _check_connected(spec, edges, fail)
    return spec


def _check_connected(spec: CreatureSpec, edges: list[tuple[int, int]], fail) -> None:
    n = len(spec.nodes)
    parent = list(range(n))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in edges:
        parent[find(a)] = find(b)
    roots = {find(i) for i in range(n)}
    if len(roots) > 1:
        lonely = next(i for i in range(n) if find(i) != find(0))
        fail(f"node {lonely}", "connectivity", "a body connected through bones, muscles or angular springs",
             f"{len(roots)} separate parts")
