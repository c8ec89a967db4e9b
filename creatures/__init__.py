"""Creature morphologies: specs, the builder API, the file format and the built-in library (NumPy only)."""

from crawlies.creatures.builder import CreatureBuilder
from crawlies.creatures.format import (
    CreatureInfo,
    list_creatures,
    load_creature,
    save_creature,
    spec_from_dict,
    spec_to_dict,
)
from crawlies.creatures.library import BUILTIN_CREATURES, chain, legged, radial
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
    "BUILTIN_CREATURES",
    "FORMAT_VERSION",
    "AngularSpring",
    "Bone",
    "Claw",
    "CreatureBuilder",
    "CreatureFormatError",
    "CreatureInfo",
    "CreatureSpec",
    "Muscle",
    "Node",
    "chain",
    "legged",
    "list_creatures",
    "load_creature",
    "radial",
    "save_creature",
    "spec_from_dict",
    "spec_to_dict",
    "validate_spec",
]
