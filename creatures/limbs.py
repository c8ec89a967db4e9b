"""A creature's legs, read from its body graph: which nodes, muscles and claws make up each limb.

A **leg** is a chain of bones that hangs from the body and ends in a foot on the ground: starting at a
node that touches the ground at rest and has one bone (the foot), it climbs through nodes with exactly
two bones (knees) and stops at the first node with more (the hip, part of the body), rising all the way.
A chain of at least one knee counts; a body node that merely lies on the ground (a worm's belly, a
starfish's arm) does not. The leg's muscles are those attached to its foot or knees; its claws those on
them.

Legs are ordered as the body graph lists their feet, and their muscles in spec order, so legs built by
the same code (:func:`crawlies.creatures.library.legged`) list corresponding muscles in the same order:
the *k*-th muscle of every leg plays the same role. That is what the gait controller shares between legs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crawlies.creatures.spec import CreatureSpec

#: A node whose lowest point is within this distance of the ground at rest is on the ground [m].
GROUND_TOLERANCE = 1e-3


@dataclass(frozen=True)
class Leg:
    """One leg of a creature.

    Attributes:
        foot: Node index of the foot.
        nodes: The leg's nodes from the foot up to the highest knee (the hip is not included).
        hip: The body node the leg hangs from.
        muscles: Indices into ``spec.muscles`` of the muscles attached to the leg's nodes, in spec order.
        claws: Indices into ``spec.claws`` of the claws on the leg's nodes.
        side: -1 for a leg on the −z side of the body's mid-plane, +1 on the +z side, 0 in 2D or on it.
        station: The hip's rest position along x [m] (front legs have the larger value).
    """

    foot: int
    nodes: tuple[int, ...]
    hip: int
    muscles: tuple[int, ...]
    claws: tuple[int, ...]
    side: int
    station: float


def _bone_neighbours(spec: CreatureSpec) -> list[set[int]]:
    neighbours: list[set[int]] = [set() for _ in range(spec.node_count)]
    for bone in spec.bones:
        neighbours[bone.a].add(bone.b)
        neighbours[bone.b].add(bone.a)
    return neighbours


def _climb(foot: int, neighbours: list[set[int]]) -> tuple[list[int], int] | None:
    """(chain from the foot up through its knees, hip) or None when ``foot`` does not start a leg."""
    chain, previous = [foot], None
    current = foot
    while True:
        onward = [n for n in neighbours[current] if n != previous]
        if len(onward) != 1:
            return None
        previous, current = current, onward[0]
        if current in chain:
            return None
        if len(neighbours[current]) != 2:
            return (chain, current) if len(chain) >= 2 else None
        chain.append(current)


def find_legs(spec: CreatureSpec) -> tuple[Leg, ...]:
    """Every leg of ``spec`` (possibly none), in the order of their feet's node indices."""
    rest = spec.rest_positions
    neighbours = _bone_neighbours(spec)
    mid_z = float(spec.rest_com[2])
    legs = []
    for foot, node in enumerate(spec.nodes):
        if rest[foot, 1] - node.radius > GROUND_TOLERANCE or len(neighbours[foot]) != 1:
            continue
        climbed = _climb(foot, neighbours)
        if climbed is None:
            continue
        chain, hip = climbed
        heights = rest[[*chain, hip], 1]
        if not np.all(np.diff(heights) > 0):  # a leg rises from its foot to its hip
            continue
        members = set(chain)
        muscles = tuple(j for j, m in enumerate(spec.muscles) if m.a in members or m.b in members)
        claws = tuple(k for k, c in enumerate(spec.claws) if c.node in members)
        dz = float(rest[hip, 2]) - mid_z
        side = 0 if spec.dims == 2 or abs(dz) < 1e-9 else (1 if dz > 0 else -1)
        legs.append(Leg(foot, tuple(chain), hip, muscles, claws, side, float(rest[hip, 0])))
    return tuple(legs)


def require_legs(spec: CreatureSpec, *, advice: str) -> tuple[Leg, ...]:
    """:func:`find_legs`, or a one-line ``ValueError`` naming the creature and ending in ``advice``."""
    legs = find_legs(spec)
    if not legs:
        raise ValueError(f"creature {spec.name!r} has no legs (a leg is a chain of bones from the body down to a "
                         f"foot on the ground); {advice}")
    return legs


def mirror_pairs(legs: tuple[Leg, ...]) -> list[tuple[int, int]]:
    """(left, right) index pairs of legs at the same station on opposite sides (3D bodies)."""
    pairs = []
    for i, a in enumerate(legs):
        if a.side != -1:
            continue
        match = [j for j, b in enumerate(legs) if b.side == 1 and np.isclose(b.station, a.station, atol=1e-6)]
        if match:
            pairs.append((i, match[0]))
    return pairs
