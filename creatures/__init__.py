"""Creature morphologies and their motion: specs, the builder API, the file format, the built-in library, and the
gait analysis of recorded trajectories (NumPy only)."""

from crawlies.creatures.builder import CreatureBuilder
from crawlies.creatures.format import (
    CreatureInfo,
    list_creatures,
    load_creature,
    save_creature,
    spec_from_dict,
    spec_to_dict,
)
from crawlies.creatures.gait import FootReport, GaitReport, gait_report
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
    "FootReport",
    "GaitReport",
    "Muscle",
    "Node",
    "chain",
    "gait_report",
    "legged",
    "list_creatures",
    "load_creature",
    "radial",
    "save_creature",
    "spec_from_dict",
    "spec_to_dict",
    "validate_spec",
]
