"""crawlies: evolve locomotion for non-humanoid spring-mass creatures."""

from crawlies.creatures import CreatureBuilder, CreatureFormatError, CreatureSpec
from crawlies.creatures.format import list_creatures, load_creature, save_creature
from crawlies.creatures.library import chain, legged, radial
from crawlies.evolve import EvolveResult, ReplayResult, evolve, replay

__version__ = "0.1.0"
__all__ = ["CreatureBuilder", "CreatureFormatError", "CreatureSpec", "__version__"]
__all__ += ["chain", "legged", "list_creatures", "load_creature", "radial", "save_creature"]
__all__ += ["EvolveResult", "ReplayResult", "evolve", "replay"]
