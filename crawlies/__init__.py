"""crawlies: evolve locomotion for non-humanoid spring-mass creatures."""

from crawlies.creatures import CreatureBuilder, CreatureFormatError, CreatureSpec

__version__ = "0.1.0"
__all__ = ["CreatureBuilder", "CreatureFormatError", "CreatureSpec", "__version__"]
