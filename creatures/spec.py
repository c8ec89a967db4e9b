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
        forward: The body's forward axis at rest, a horizontal unit vector (x, 0, z); ±x for a 2D creature.
            What the gait analysis and the natural-gait tasks call forward (a crab's may be sideways, +z).
    """

    name: str
    dims: int
    nodes: tuple[Node, ...]
    bones: tuple[Bone, ...] = ()
    muscles: tuple[Muscle, ...] = ()
    angular_springs: tuple[AngularSpring, ...] = ()
    claws: tuple[Claw, ...] = ()
    description: str = ""
    forward: tuple[float, float, float] = (1.0, 0.0, 0.0)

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


#: The range a field's value must lie in. Far beyond any real creature, yet narrow enough that the float32 kernels
#: stay finite: a mass of 1e-300 is 0 in float32 (the kernel divides by it), a damping of 1e200 is inf, a radius of
#: 1e30 m buries the node that deep, and every such file fails at its first step. Within them a force (stiffness ×
#: stretch, damping × speed) or an acceleration (force × dt / mass) stays far below float32's 3.4e38.
@dataclass(frozen=True)
class FieldRange:
    """``low < value <= high`` (``low <= value`` with ``low_inclusive``), in ``unit``."""

    low: float
    high: float
    unit: str = ""
    low_inclusive: bool = False

    def text(self) -> str:
        """The range as a phrase, e.g. ``"in (0, 1e+15] N/m"``."""
        unit = f" {self.unit}" if self.unit else ""
        return f"in {'[' if self.low_inclusive else '('}{self.low:g}, {self.high:g}]{unit}"


#: Allowed ranges per element kind and field; every node coordinate lies in ``COORDINATE_RANGE``.
FIELD_RANGES: dict[str, dict[str, FieldRange]] = {
    "node": {"mass": FieldRange(1e-9, 1e9, "kg", True), "radius": FieldRange(0.0, 1e3, "m"),
             "friction": FieldRange(0.0, 1e3, "", True)},
    "spring": {"rest_length": FieldRange(0.0, 1e6, "m"), "stiffness": FieldRange(0.0, 1e15, "N/m"),
               "damping": FieldRange(0.0, 1e15, "N s/m", True), "min_ratio": FieldRange(0.0, 1.0),
               "max_ratio": FieldRange(1.0, 1e3, "", True), "time_constant": FieldRange(0.0, 1e6, "s")},
    "angular_spring": {"target": FieldRange(-1e3, 1e3, "rad", True), "stiffness": FieldRange(0.0, 1e15, "N m/rad"),
                       "damping": FieldRange(0.0, 1e15, "N m s/rad", True), "range": FieldRange(0.0, 1e3, "rad", True)},
    "claw": {"strength": FieldRange(0.0, 1e15, "N"), "stiffness": FieldRange(0.0, 1e15, "N/m"),
             "damping": FieldRange(0.0, 1e15, "N s/m", True)},
}
COORDINATE_RANGE = FieldRange(-1e6, 1e6, "m", True)
#: Why, in messages about a value outside its range.
RANGE_REASON = "beyond it a value is not physical, or overflows the float32 simulator"
#: Nodes nearer than this [m] count as coincident: every spring direction between them is undefined.
COINCIDENT_DISTANCE = 1e-6


def _finite(value: float) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


class _Checker:
    """The checks of :func:`validate_spec`, each raising :class:`CreatureFormatError` on the first problem."""

    def __init__(self, source: str, node_count: int) -> None:
        self.source, self.node_count = source, node_count
        self.names: dict[str, str] = {}

    def fail(self, element: str, fld: str, expected: str, actual: object) -> NoReturn:
        raise CreatureFormatError(f"{self.source}: {element}: field '{fld}': expected {expected}, got {actual!r}")

    def within(self, element: str, kind: str, fld: str, value: object) -> None:
        """A finite number in ``FIELD_RANGES[kind][fld]``; the sign is checked before the range."""
        span = FIELD_RANGES[kind][fld]
        if not _finite(value):  # type: ignore[arg-type]
            self.fail(element, fld, "a finite number", value)
        number = float(value)  # type: ignore[arg-type]
        if span.low == 0.0 and (number < 0.0 or (number == 0.0 and not span.low_inclusive)):
            self.fail(element, fld, "a number >= 0" if span.low_inclusive else "a positive number", value)
        if number > span.high or number < span.low or (number == span.low and not span.low_inclusive):
            self.fail(element, fld, f"a value {span.text()} ({RANGE_REASON})", value)

    def cap(self, element: str, fld: str, value: object) -> None:
        """A force or torque cap: positive, and ``inf`` for none."""
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value) or value <= 0:
            self.fail(element, fld, "a positive number (inf for no limit)", value)

    def index(self, element: str, fld: str, value: object) -> None:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value < self.node_count:
            self.fail(element, fld, f"a node index in [0, {self.node_count - 1}]", value)

    def name(self, element: str, name: str | None) -> None:
        if name is None:
            return
        if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
            self.fail(element, "name", NAME_RULE, name)
        if name in self.names:
            self.fail(element, "name", f"a unique name (already used by {self.names[name]})", name)
        self.names[name] = element


def _check_forward(spec: CreatureSpec, check) -> None:
    """The forward axis: three finite numbers, horizontal (y = 0), of unit length; along ±x in 2D."""
    f = spec.forward
    rule = "[1, 0, 0] or [-1, 0, 0] for a 2D creature" if spec.dims == 2 else "a horizontal unit vector [x, 0, z]"
    ok = (isinstance(f, tuple) and len(f) == 3 and all(isinstance(c, float) and math.isfinite(c) for c in f)
          and f[1] == 0.0 and abs(math.hypot(f[0], f[2]) - 1.0) <= 1e-9 and (spec.dims == 3 or f[2] == 0.0))
    if not ok:
        check.fail("creature", "forward", rule, f)


def validate_spec(spec: CreatureSpec, *, source: str = "<builder>") -> CreatureSpec:
    """Check a spec's invariants; raise :class:`CreatureFormatError` naming source, element and field.

    Every value must lie in its :data:`FIELD_RANGES` entry. The cost grows as n log n in the element count (the
    coincident-node check sorts the nodes into a grid).

    Returns the spec unchanged so it can be used inline.
    """
    check = _Checker(source, len(spec.nodes))
    if spec.dims not in (2, 3):
        check.fail("creature", "dims", "2 or 3", spec.dims)
    if not isinstance(spec.name, str) or not NAME_PATTERN.fullmatch(spec.name):
        check.fail("creature", "name", NAME_RULE, spec.name)
    if check.node_count < 1:
        check.fail("creature", "nodes", "at least one node", check.node_count)
    _check_forward(spec, check)
    _check_nodes(spec, check)
    edges = _check_springs(spec, check)
    edges.extend(_check_angular_springs(spec, check))
    _check_claws(spec, check)
    _check_connected(spec, edges, check.fail)
    return spec


def _check_nodes(spec: CreatureSpec, check: _Checker) -> None:
    for k, node in enumerate(spec.nodes):
        el = f"node {k}" + (f" ({node.name!r})" if node.name else "")
        pos = node.position
        if len(pos) != 3 or not all(_finite(c) for c in pos):
            check.fail(el, "position", "three finite numbers", pos)
        if not all(COORDINATE_RANGE.low <= c <= COORDINATE_RANGE.high for c in pos):
            check.fail(el, "position", f"coordinates {COORDINATE_RANGE.text()} ({RANGE_REASON})", pos)
        if spec.dims == 2 and pos[2] != 0.0:
            check.fail(el, "position", "z == 0 for a 2D creature", pos[2])
        for fld in ("mass", "radius", "friction"):
            check.within(el, "node", fld, getattr(node, fld))
        check.name(el, node.name)
    pair = coincident_pair(spec.rest_positions, COINCIDENT_DISTANCE)
    if pair is not None:
        first, other = pair
        check.fail(f"node {other}", "position", f"a position distinct from node {first}",
                   tuple(spec.nodes[other].position))


def _check_springs(spec: CreatureSpec, check: _Checker) -> list[tuple[int, int]]:
    edges: list[tuple[int, int]] = []
    springs: tuple[tuple[str, Sequence[Bone | Muscle]], ...] = (("bone", spec.bones), ("muscle", spec.muscles))
    for kind, items in springs:
        for k, spring in enumerate(items):
            name = getattr(spring, "name", None)
            el = f"{kind} {k}" + (f" ({name!r})" if name else "")
            check.index(el, "a", spring.a)
            check.index(el, "b", spring.b)
            if spring.a == spring.b:
                check.fail(el, "b", f"a node other than a={spring.a}", spring.b)
            for fld in ("rest_length", "stiffness", "damping"):
                check.within(el, "spring", fld, getattr(spring, fld))
            edges.append((spring.a, spring.b))
            if kind == "muscle":
                _check_muscle(el, spring, check)
    return edges


def _check_muscle(el: str, muscle: Bone | Muscle, check: _Checker) -> None:
    if not isinstance(muscle, Muscle):
        check.fail(el, "type", "a Muscle", type(muscle).__name__)
    for fld in ("min_ratio", "max_ratio"):
        if not _finite(getattr(muscle, fld)) or not getattr(muscle, fld) > 0:
            check.fail(el, fld, "a positive number", getattr(muscle, fld))
    if muscle.min_ratio > 1.0:
        check.fail(el, "min_ratio", "a ratio <= 1 (contracted natural length / rest_length)", muscle.min_ratio)
    if muscle.max_ratio < 1.0:
        check.fail(el, "max_ratio", "a ratio >= 1 (extended natural length / rest_length)", muscle.max_ratio)
    for fld in ("min_ratio", "max_ratio", "time_constant"):
        check.within(el, "spring", fld, getattr(muscle, fld))
    check.cap(el, "max_force", muscle.max_force)
    check.name(el, muscle.name)


def _check_angular_springs(spec: CreatureSpec, check: _Checker) -> list[tuple[int, int]]:
    edges: list[tuple[int, int]] = []
    for k, s in enumerate(spec.angular_springs):
        el = f"angular_spring {k}"
        for fld in ("a", "b", "c"):
            check.index(el, fld, getattr(s, fld))
        if len({s.a, s.b, s.c}) != 3:
            check.fail(el, "a/b/c", "three distinct nodes", (s.a, s.b, s.c))
        if not _finite(s.target):
            check.fail(el, "target", "a finite angle in radians", s.target)
        for fld in ("target", "stiffness", "damping", "range"):
            check.within(el, "angular_spring", fld, getattr(s, fld))
        check.cap(el, "max_torque", s.max_torque)
        edges.extend([(s.a, s.b), (s.b, s.c)])
    return edges


def _check_claws(spec: CreatureSpec, check: _Checker) -> None:
    claw_nodes: set[int] = set()
    for k, c in enumerate(spec.claws):
        el = f"claw {k}"
        check.index(el, "node", c.node)
        if c.node in claw_nodes:
            check.fail(el, "node", "a node without another claw", c.node)
        claw_nodes.add(c.node)
        for fld in ("strength", "stiffness", "damping"):
            check.within(el, "claw", fld, getattr(c, fld))


def coincident_pair(points: np.ndarray, distance: float) -> tuple[int, int] | None:
    """A pair ``(i, j)``, ``i < j``, of points nearer than ``distance``, or ``None``; O(n log n).

    The points are sorted into a grid of cells ``distance`` wide, so a near pair lies in one cell or two adjacent
    ones, and each point is compared with the points of its own and half of its neighbouring cells (the other half
    see it from theirs). The pair named is the first by ``i``, then ``j``, whenever no cell holds more than
    ``2**dims`` points (more points than that in one cell always include a near pair, and only the first of them
    by index are compared).

    Args:
        points: Positions [m], shape (n, dims), every coordinate finite and within :data:`COORDINATE_RANGE`.
        distance: The distance below which two points coincide [m].
    """
    import itertools

    n, dims = points.shape
    cells = np.floor(points / distance).astype(np.int64)
    key, tables = _cell_keys(cells)
    order = np.lexsort((np.arange(n), key))  # by cell, then by index
    sorted_key = key[order]
    best: tuple[int, int] | None = None
    for offset in itertools.product((-1, 0, 1), repeat=dims):
        if offset < (0,) * dims:  # one of each pair ±offset: the other finds the same pairs from the far cell
            continue
        query = key if not any(offset) else _cell_keys(cells + np.array(offset), tables)[0]
        lo = np.searchsorted(sorted_key, query, "left")
        hi = np.minimum(np.searchsorted(sorted_key, query, "right"), lo + 2**dims + 1)
        counts = np.where(query >= 0, hi - lo, 0)
        i = np.repeat(np.arange(n), counts)
        j = order[np.repeat(lo - np.cumsum(counts) + counts, counts) + np.arange(counts.sum())]
        i, j = np.minimum(i, j)[i != j], np.maximum(i, j)[i != j]
        near = np.einsum("ij,ij->i", points[i] - points[j], points[i] - points[j]) < distance * distance
        if near.any():
            pick = np.lexsort((j[near], i[near]))[0]
            found = (int(i[near][pick]), int(j[near][pick]))
            best = found if best is None else min(best, found)
    return best


def _cell_keys(cells: np.ndarray, tables: list[np.ndarray] | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
    """(one int64 key per row of ``cells``, the tables that define the keys).

    Without ``tables``, they are built from ``cells``: rows are numbered axis by axis (the first axis' coordinate
    ranked among the rows', then the pair (key so far, next coordinate's rank) ranked among the rows' pairs), so
    every key stays below the row count whatever the coordinates. With the tables of other rows, a row none of
    those has gets the key -1.
    """
    build = tables is None
    tables = [] if tables is None else tables
    key = np.zeros(len(cells), dtype=np.int64)
    missing = np.zeros(len(cells), dtype=bool)
    for axis in range(cells.shape[1]):
        if build:
            tables.append(np.unique(cells[:, axis]))
        values = tables[2 * axis]
        rank = np.minimum(np.searchsorted(values, cells[:, axis]), len(values) - 1)
        missing |= values[rank] != cells[:, axis]
        combined = key * len(values) + rank
        if build:
            tables.append(np.unique(combined))
        joint = tables[2 * axis + 1]
        key = np.minimum(np.searchsorted(joint, combined), len(joint) - 1)
        missing |= joint[key] != combined
    return np.where(missing, -1, key), tables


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
