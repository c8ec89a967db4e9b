"""Creature morphologies: specs, the builder API, the file format and the built-in library (NumPy only)."""

from crawlies.creatures.builder import CreatureBuilder
from crawlies.creatures.spec import (
    FORMAT_VERSION,
    AngularSpring,
    Bone,
    Claw,
    CreatureFormatError,
    CreatureSpec,
    Muscle,
    Node,
    validate_spec,
)

__all__ = [
    "FORMAT_VERSION",
    "AngularSpring",
    "Bone",
    "Claw",
    "CreatureBuilder",
    "CreatureFormatError",
    "CreatureSpec",
    "Muscle",
    "Node",
    "validate_spec",
]
