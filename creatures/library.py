"""Procedural creature families and the built-in library built from them.

Families:
    :func:`chain`: a segmented body lying on the ground (worms, snakes): a ladder (2D) or triangular
    prism (3D) whose cross-sections and face diagonals are bones and whose lengthwise rails are muscles.
    :func:`legged`: a rigid truss body on legs of ``segments`` bones each, every joint held by muscles
    to the body or the joint before (walkers).
    :func:`radial`: a hub with tapering prism arms lying on the ground (starfish).

Conventions: SI units, y up, the ground plane is y = 0. In the rest pose every creature stands on the
ground, its lowest nodes at exactly y = their radius; a 2D creature has z = 0 everywhere. The bones and
the (relaxed) muscles together form an infinitesimally rigid framework, so a creature keeps its shape
under gravity when its muscles are at rest. Stiffness and damping are the builder's defaults.

Built-in creatures are registered in :data:`BUILTIN_CREATURES` by name ``<name>-2d`` / ``<name>-3d``,
each by a short builder function whose docstring's first line is its description. They are shipped as
``creatures/data/<name>.toml`` too; regenerate those (only on purpose) with
``python -m crawlies.creatures --write``. A test fails when files and builders disagree.
"""

from __future__ import annotations

import dataclasses
import inspect
import itertools
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from crawlies.creatures.builder import (
    BONE_STIFFNESS_PER_KG,
    MUSCLE_STIFFNESS_FRACTION,
    CreatureBuilder,
    dot,
    is_strength,
    norm,
)
from crawlies.creatures.spec import CreatureSpec

#: Gravity [m/s²], used to size claw strengths as multiples of body weight.
GRAVITY = 9.81
#: Where :func:`write_library_files` writes the shipped creature files.
DATA_DIR = Path(__file__).with_name("data")


# -- cross-sections: the truss all families are made of --------------------------------------------------
def _add_section(
    b: CreatureBuilder, base: Sequence[float] | np.ndarray, across: Sequence[float] | np.ndarray, *, width: float,
    height: float, mass: float, radius: float,
) -> tuple[tuple[int, ...], np.ndarray]:
    """Add a cross-section braced by bones; return its nodes and their positions [m], shape (k, 3).

    2D: (bottom at ``base``, top ``height`` above). 3D: (left, right) at ``base ∓ across * width / 2``
    and the top ``height`` above ``base``.
    """
    origin = np.asarray(base, dtype=float)
    up = np.array([0.0, height, 0.0])
    if b.dims == 2:
        points = [origin, origin + up]
    else:
        half = np.asarray(across, dtype=float) * (width / 2.0)
        points = [origin - half, origin + half, origin + up]
    section = tuple(b.node(tuple(point.tolist()), mass=mass, radius=radius) for point in points)
    for p, q in itertools.combinations(section, 2):
        b.bone(p, q)
    return section, np.array(points)


def _join_sections(b: CreatureBuilder, prev: Sequence[int], section: Sequence[int], *, parity: int,
                   muscle_rails: bool, muscle_strength: float = 1.0) -> None:
    """Connect two sections: corresponding nodes by rails, each lengthwise face by one diagonal bone.

    Diagonals alternate direction with ``parity`` so that a chain has no built-in twist. With the
    section bones this closes a triangulated (hence rigid) cell; muscle rails then set its shape. A cell
    with bone rails gets both diagonals of each face, for torsional stiffness. ``muscle_strength`` scales
    the rail muscles' default stiffness.
    """
    for p, q in zip(prev, section, strict=True):
        if muscle_rails:
            b.muscle(p, q, strength=muscle_strength)
        else:
            b.bone(p, q)
    m = len(section)
    for f in range(m if m > 2 else 1):
        p, q = f, (f + 1) % m
        if parity % 2:
            p, q = q, p
        b.bone(prev[p], section[q])
        if not muscle_rails:  # an all-bone cell: the second diagonal stiffens it in torsion
            b.bone(prev[q], section[p])


def _section_chain(
    b: CreatureBuilder, xs: Sequence[float], *, y: float, width: float, height: float, mass: float, radius: float,
    muscle_rails: bool, muscle_strength: float = 1.0,
) -> tuple[list[tuple[int, ...]], list[np.ndarray]]:
    """Add joined cross-sections at ``xs`` [m] along x, bottom at height ``y`` [m]; return nodes and positions."""
    sections: list[tuple[int, ...]] = []
    points: list[np.ndarray] = []
    for i, x in enumerate(xs):
        section, section_points = _add_section(b, (x, y, 0.0), (0.0, 0.0, 1.0), width=width, height=height,
                                               mass=mass, radius=radius)
        if sections:
            _join_sections(b, sections[-1], section, parity=i, muscle_rails=muscle_rails,
                           muscle_strength=muscle_strength)
        sections.append(section)
        points.append(section_points)
    return sections, points


def _centered(count: int, length: float) -> list[float]:
    """``count`` evenly spaced coordinates spanning ``length`` [m], centred on 0."""
    return [(i - (count - 1) / 2.0) * (length / max(count - 1, 1)) for i in range(count)]


def _require(ok: bool, family: str, fld: str, expected: str, actual: object) -> None:
    if not ok:
        raise ValueError(f"{family}: {fld}: expected {expected}, got {actual!r}")


def _require_strength(family: str, strength: object) -> None:
    _require(is_strength(strength), family, "muscle_strength", "a finite number > 0", strength)


# -- families -------------------------------------------------------------------------------------------
def chain(
    links: int = 8, *, dims: int = 2, link_length: float = 0.08, height: float = 0.06, width: float = 0.06,
    node_mass: float = 0.05, radius: float = 0.02, muscle_strength: float = 1.0, claws: bool = False,
    claw_strength: float = 3.0, name: str | None = None, description: str = "",
) -> CreatureSpec:
    """A segmented body of ``links`` cells lying on the ground along x.

    Cross-sections (2D: bottom–top pairs; 3D: left–right–top triangles) and one diagonal per cell face
    are bones; the lengthwise rails are muscles: contracting one rail bends the body toward it,
    contracting all of them shortens it. Muscle order: per cell, bottom then top rail (2D) or left,
    right, top rail (3D).

    Args:
        links: Number of cells (>= 1); there are ``links + 1`` cross-sections.
        dims: 2 or 3.
        link_length: Cell length [m].
        height: Cross-section height [m].
        width: Cross-section width [m] (3D only).
        node_mass: Mass of every node [kg].
        radius: Contact radius of every node [m].
        muscle_strength: Rail muscle stiffness as a multiple of the builder's default muscle stiffness [-].
        claws: Put a claw on the first and last bottom node (2D) or bottom-left node (3D).
        claw_strength: Grip strength of each claw as a multiple of the creature's weight [-].
        name: Creature name; default ``chain<links>-<dims>d``.
        description: One line for humans.

    Returns:
        The validated spec.
    """
    _require(isinstance(links, int) and links >= 1, "chain", "links", "an integer >= 1", links)
    _require_strength("chain", muscle_strength)
    b = CreatureBuilder(dims=dims, name=name or f"chain{links}-{dims}d", description=description)
    sections, _ = _section_chain(b, _centered(links + 1, links * link_length), y=radius, width=width,
                                 height=height, mass=node_mass, radius=radius, muscle_rails=True,
                                 muscle_strength=muscle_strength)
    if claws:
        node_count = (links + 1) * len(sections[0])
        strength = claw_strength * node_count * node_mass * GRAVITY
        for section in (sections[0], sections[-1]):
            b.claw(section[0], strength)
    return b.build()


def legged(
    legs: int = 4, segments: int = 2, dims: int = 3, *, body_length: float = 0.4, body_width: float = 0.2,
    body_height: float = 0.08, hip_height: float = 0.22, leg_reach: float = 0.0, knee_bend: float = 0.05,
    body_mass: float = 0.2, leg_mass: float = 0.2, radius: float = 0.03, muscle_strength: float = 5.0,
    muscle_max_ratio: float = 1.4, claws: bool = False, claw_strength: float = 3.0, name: str | None = None,
    description: str = "",
) -> CreatureSpec:
    """A rigid truss body standing on ``legs`` legs of ``segments`` bones each.

    The body is a bone-braced chain of cross-sections along x (2D: bottom–top pairs with one leg per
    bottom node; 3D: left–right–top triangles with a leg on each side of every section). A leg is a
    chain of bones from its hip (a bottom body node) down to its foot on the ground, its joints bent
    forward by ``knee_bend`` in the x–y plane. The first joint is held by a swing muscle to the
    neighbouring section's bottom node and a second muscle to the neighbouring section's top node (2D)
    or to the opposite hip (3D, sideways); every later joint by a flexion muscle to the joint two back
    and, in 3D, a sideways muscle to the opposite hip. All joints are thus braced in well-spread
    directions, so the relaxed creature stands (and stands on slippery ground: it needs no friction).

    Args:
        legs: Number of legs: >= 2 for dims = 2, an even number >= 4 for dims = 3.
        segments: Bones per leg (>= 1).
        dims: 2 or 3.
        body_length: Distance between the first and last body section along x [m].
        body_width: Distance between the left and right hips (3D only) [m].
        body_height: Height of the body's top nodes above its hips [m].
        hip_height: Height of the hips above the ground [m].
        leg_reach: Horizontal offset of a foot from its hip [m]: outward (±z) in 3D, forward (+x) in 2D.
        knee_bend: Forward (+x; negative: backward) offset of the leg's middle from the hip–foot line [m];
            non-zero for segments > 1, so the joints are not straight.
        body_mass: Mass of each body node [kg].
        leg_mass: Mass of each leg joint and foot [kg].
        radius: Contact radius of every node [m].
        muscle_strength: Leg muscle stiffness as a multiple of the builder's default muscle stiffness [-].
            The legs carry the body's weight: at 5 (half a default bone's stiffness) a relaxed walker sags
            about 1 cm, and its highest natural frequency stays below 500 rad/s (stable at dt = 1 ms).
        muscle_max_ratio: Fully extended / rest length of the leg muscles [-].
        claws: Put a claw on every foot.
        claw_strength: Grip strength of each claw as a multiple of the creature's weight [-].
        name: Creature name; default ``legged<legs>x<segments>-<dims>d``.
        description: One line for humans.

    Returns:
        The validated spec.
    """
    if dims == 2:
        _require(isinstance(legs, int) and legs >= 2, "legged", "legs", "an integer >= 2 for dims = 2", legs)
    else:
        _require(isinstance(legs, int) and legs >= 4 and legs % 2 == 0, "legged", "legs",
                 "an even integer >= 4 for dims = 3", legs)
    _require(isinstance(segments, int) and segments >= 1, "legged", "segments", "an integer >= 1", segments)
    _require(segments == 1 or knee_bend != 0.0, "legged", "knee_bend", "a non-zero offset for segments > 1",
             knee_bend)
    _require_strength("legged", muscle_strength)

    b = CreatureBuilder(dims=dims, name=name or f"legged{legs}x{segments}-{dims}d", description=description)
    columns = legs if dims == 2 else legs // 2
    sections, points = _section_chain(b, _centered(columns, body_length), y=hip_height, width=body_width,
                                      height=body_height, mass=body_mass, radius=radius, muscle_rails=False)
    leg = _Leg(segments=segments, knee_bend=knee_bend, mass=leg_mass, radius=radius, body_mass=body_mass,
               strength=muscle_strength, max_ratio=muscle_max_ratio)
    feet = []
    for i, section in enumerate(sections):
        neighbour = sections[i + 1] if i + 1 < columns else sections[i - 1]
        for side, hip in enumerate(section[:-1]):
            hip_pos = points[i][side]
            if dims == 2:
                foot_pos = hip_pos + np.array([leg_reach, radius - hip_height, 0.0])
                anchors = (neighbour[0], neighbour[1])
            else:
                outward = -1.0 if side == 0 else 1.0
                foot_pos = hip_pos + np.array([0.0, radius - hip_height, outward * leg_reach])
                anchors = (neighbour[side], section[1 - side])
            feet.append(leg.add(b, hip, hip_pos, foot_pos, anchors=anchors))
    if claws:
        weight = (len(sections) * len(sections[0]) * body_mass + legs * segments * leg_mass) * GRAVITY
        for foot in feet:
            b.claw(foot, claw_strength * weight)
    return b.build()


@dataclasses.dataclass(frozen=True)
class _Leg:
    """How :func:`legged` builds one leg (see there)."""

    segments: int
    knee_bend: float
    mass: float
    radius: float
    body_mass: float
    strength: float
    max_ratio: float

    def add(self, b: CreatureBuilder, hip: int, hip_pos: np.ndarray, foot_pos: np.ndarray, *,
            anchors: tuple[int, int]) -> int:
        """Add the joints from ``hip`` to the foot at ``foot_pos`` [m]; return the foot's node index.

        ``anchors`` are the body nodes of the first joint's muscles: (swing, second); in 3D the second
        (the opposite hip) also takes every later joint's sideways muscle.
        """
        chord = foot_pos - hip_pos
        unit = chord / norm(chord)
        forward = np.array([1.0, 0.0, 0.0])
        bend = forward - dot(forward, unit) * unit
        bend /= norm(bend)
        joints = [hip]
        for k in range(1, self.segments + 1):
            t = k / self.segments
            # The foot is placed exactly (not via sin(pi) ~ 1e-16) so that it touches the ground exactly.
            offset = bend * (self.knee_bend * math.sin(math.pi * t))
            pos = foot_pos if k == self.segments else hip_pos + chord * t + offset
            joint = b.node(tuple(pos.tolist()), mass=self.mass, radius=self.radius)
            b.bone(joints[-1], joint)
            if k == 1:
                self._muscle(b, anchors[0], joint, to_body=True)
                self._muscle(b, anchors[1], joint, to_body=True)
            else:
                self._muscle(b, joints[-2], joint, to_body=k == 2)
                if b.dims == 3:
                    self._muscle(b, anchors[1], joint, to_body=True)
            joints.append(joint)
        return joints[-1]

    def _muscle(self, b: CreatureBuilder, i: int, j: int, *, to_body: bool) -> None:
        """Add a leg muscle ``strength`` times as stiff as the builder's default for these masses."""
        m_i = self.body_mass if to_body else self.mass
        reduced_mass = m_i * self.mass / (m_i + self.mass)
        stiffness = self.strength * MUSCLE_STIFFNESS_FRACTION * BONE_STIFFNESS_PER_KG * reduced_mass
        b.muscle(i, j, stiffness, max_ratio=self.max_ratio)


def radial(
    arms: int = 5, segments: int = 2, *, hub_radius: float = 0.1, hub_height: float = 0.08, arm_length: float = 0.3,
    arm_width: float = 0.08, arm_height: float = 0.05, taper: float = 0.5, node_mass: float = 0.05,
    radius: float = 0.02, muscle_strength: float = 1.0, name: str | None = None, description: str = "",
) -> CreatureSpec:
    """A 3D hub with ``arms`` tapering arms lying on the ground, radiating in the x–z plane.

    The hub is a bone-braced wheel on the ground (centre, rim of ``arms`` nodes) under an apex. Arm k
    grows outward from the rim edge between rim nodes k and k+1 as a chain of ``segments`` triangular
    sections (left, right on the ground; top above), built like :func:`chain`: section bones and face
    diagonals are bones, the three rails muscles (so an arm bends up, down and sideways).

    Args:
        arms: Number of arms (>= 3).
        segments: Sections per arm (>= 1).
        hub_radius: Radius of the hub's rim [m].
        hub_height: Height of the apex above the rim [m].
        arm_length: Length of an arm from the rim edge to its tip section [m].
        arm_width, arm_height: Size of an arm's cross-section at the hub [m].
        taper: Fraction by which the cross-section shrinks from hub to tip [-], in [0, 1).
        node_mass: Mass of every node [kg].
        radius: Contact radius of every node [m].
        muscle_strength: Arm muscle stiffness as a multiple of the builder's default muscle stiffness [-].
        name: Creature name; default ``radial<arms>x<segments>-3d``.
        description: One line for humans.

    Returns:
        The validated spec.
    """
    _require(isinstance(arms, int) and arms >= 3, "radial", "arms", "an integer >= 3", arms)
    _require(isinstance(segments, int) and segments >= 1, "radial", "segments", "an integer >= 1", segments)
    _require(0.0 <= taper < 1.0, "radial", "taper", "a fraction in [0, 1)", taper)
    _require_strength("radial", muscle_strength)
    b = CreatureBuilder(dims=3, name=name or f"radial{arms}x{segments}-3d", description=description)
    centre = b.node((0.0, radius, 0.0), mass=node_mass, radius=radius)
    apex = b.node((0.0, radius + hub_height, 0.0), mass=node_mass, radius=radius)
    angles = [2.0 * math.pi * k / arms for k in range(arms)]
    rim = [b.node((hub_radius * math.cos(a), radius, hub_radius * math.sin(a)), mass=node_mass, radius=radius)
           for a in angles]
    b.bone(centre, apex)
    for k in range(arms):
        b.bone(centre, rim[k])
        b.bone(apex, rim[k])
        b.bone(rim[k], rim[(k + 1) % arms])
    half_angle = math.pi / arms
    for k in range(arms):
        phi = angles[k] + half_angle
        outward = np.array([math.cos(phi), 0.0, math.sin(phi)])
        across = np.array([-math.sin(phi), 0.0, math.cos(phi)])  # from rim node k toward rim node k + 1
        prev: tuple[int, ...] = (rim[k], rim[(k + 1) % arms], apex)
        for s in range(1, segments + 1):
            shrink = 1.0 - taper * s / segments
            base = outward * (hub_radius * math.cos(half_angle) + arm_length * s / segments)
            base[1] = radius
            section, _ = _add_section(b, base, across, width=arm_width * shrink, height=arm_height * shrink,
                                      mass=node_mass, radius=radius)
            _join_sections(b, prev, section, parity=s, muscle_rails=True, muscle_strength=muscle_strength)
            prev = section
    return b.build()


# -- the built-in library -------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class BuiltinCreature:
    """A registered built-in creature.

    Attributes:
        name: Its name, ``<name>-2d`` or ``<name>-3d``.
        description: One line for humans (its builder function's docstring).
        factory: The builder function.
    """

    name: str
    description: str
    factory: Callable[[], CreatureSpec]

    def build(self) -> CreatureSpec:
        """Return the validated spec, carrying this entry's name and description."""
        return dataclasses.replace(self.factory(), name=self.name, description=self.description)


#: The built-in creatures by name, in registration order.
BUILTIN_CREATURES: dict[str, BuiltinCreature] = {}


def _builtin(factory: Callable[[], CreatureSpec]) -> Callable[[], CreatureSpec]:
    """Register ``factory`` under its function name with ``_`` → ``-`` (``worm_2d`` → ``worm-2d``)."""
    name = factory.__name__.replace("_", "-")
    doc = inspect.getdoc(factory)
    if not doc:
        raise TypeError(f"built-in creature {name!r}: its factory needs a docstring (the description)")
    BUILTIN_CREATURES[name] = BuiltinCreature(name, doc.splitlines()[0], factory)
    return factory


@_builtin
def worm_2d() -> CreatureSpec:
    """A 2D ladder worm of 8 cells that crawls by waves of contraction along its two muscle rails."""
    return chain(links=8, dims=2)


@_builtin
def inchworm_2d() -> CreatureSpec:
    """A short 2D ladder worm with a claw at each end: grip the rear, arch and reach, grip the front."""
    return chain(links=5, dims=2, link_length=0.06, height=0.04, claws=True, claw_strength=3.0)


@_builtin
def snake_3d() -> CreatureSpec:
    """A 3D snake of 10 triangular cells whose three muscle rails bend it sideways, up and down."""
    return chain(links=10, dims=3, link_length=0.08, height=0.05, width=0.06)


@_builtin
def quadruped_2d() -> CreatureSpec:
    """A 2D walker: a braced body on four two-segment legs with swing, brace and knee muscles."""
    return legged(legs=4, segments=2, dims=2, body_length=0.45, body_height=0.08, hip_height=0.2, knee_bend=0.04)


@_builtin
def biped_2d() -> CreatureSpec:
    """A 2D biped: a boxy torso on two long legs with forward-bent knees, wide enough apart to stand."""
    return legged(legs=2, segments=2, dims=2, body_length=0.24, body_height=0.14, hip_height=0.24, knee_bend=0.05)


@_builtin
def jumper_2d() -> CreatureSpec:
    """A crouching 2D hopper: two deeply folded legs whose knee extensors stretch to 1.8 times rest length."""
    return legged(legs=2, segments=2, dims=2, body_length=0.2, body_height=0.06, hip_height=0.15, knee_bend=-0.08,
                  leg_mass=0.1, muscle_max_ratio=1.8)


@_builtin
def quadruped_3d() -> CreatureSpec:
    """A 3D four-legged walker: a triangular-prism body on four two-segment legs."""
    return legged(legs=4, segments=2, dims=3, body_length=0.4, body_width=0.2, body_height=0.08, hip_height=0.22,
                  leg_reach=0.04, knee_bend=0.05)


@_builtin
def hexapod_3d() -> CreatureSpec:
    """A 3D six-legged walker with a long, low body."""
    return legged(legs=6, segments=2, dims=3, body_length=0.5, body_width=0.16, body_height=0.06, hip_height=0.18,
                  leg_reach=0.06, knee_bend=0.05)


@_builtin
def crab_3d() -> CreatureSpec:
    """A 3D crab: a wide, short body on six splayed legs, each foot with a claw."""
    return legged(legs=6, segments=2, dims=3, body_length=0.24, body_width=0.26, body_height=0.08, hip_height=0.16,
                  leg_reach=0.04, knee_bend=0.05, muscle_strength=6.0, claws=True, claw_strength=3.0)


@_builtin
def starfish_3d() -> CreatureSpec:
    """A 3D starfish: a hub with five tapering muscular arms lying flat on the ground."""
    return radial(arms=5, segments=2)


def builtin_creature(name: str) -> CreatureSpec:
    """Return the built-in creature ``name``; raises ``KeyError`` listing the names when unknown."""
    if name not in BUILTIN_CREATURES:
        raise KeyError(f"built-in creature {name!r}: expected one of {sorted(BUILTIN_CREATURES)}")
    return BUILTIN_CREATURES[name].build()
