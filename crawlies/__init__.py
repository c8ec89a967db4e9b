"""crawlies: evolve locomotion for non-humanoid spring-mass creatures."""

from crawlies.creatures import CreatureBuilder, CreatureFormatError, CreatureSpec
from crawlies.creatures.format import list_creatures, load_creature, save_creature
from crawlies.creatures.library import chain, legged, radial
from crawlies.evolve import EvolveResult, RunStart, check_config, evolve
from crawlies.replays import ReplayResult, replay

__version__ = "0.1.0"

#: Public names that need Warp, imported on first use so that ``import crawlies`` stays fast.
_LAZY = {
    "simulate": "crawlies.kernels.simulate",
    "SimOptions": "crawlies.kernels.options",
    "Terrain": "crawlies.kernels.options",
    "step_stability": "crawlies.kernels.stability",
    "Task": "crawlies.kernels.tasks",
    "Evaluator": "crawlies.kernels.evaluate",
    "Trajectory": "crawlies.creatures.trajectory",
    "gait_report": "crawlies.creatures.gait",
    "compare": "crawlies.comparison",
    "CompareConfig": "crawlies.optim.compare",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'crawlies' has no attribute {name!r}")

__all__ = ["CreatureBuilder", "CreatureFormatError", "CreatureSpec", "__version__"]
__all__ += ["chain", "legged", "list_creatures", "load_creature", "radial", "save_creature"]
__all__ += ["EvolveResult", "ReplayResult", "RunStart", "check_config", "evolve", "replay"]
__all__ += list(_LAZY)
