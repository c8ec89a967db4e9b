"""crawlies.optim: problems, the batched ask/tell optimizer protocol, the run loop, and the optimizers."""

from crawlies.optim import nlopt_opt
from crawlies.optim.base import (
    IterationRecord,
    Optimizer,
    Progress,
    Result,
    RunCheckpoint,
    Status,
    make_rng,
    run,
)
from crawlies.optim.cmaes_opt import CMAES, CMAESConfig
from crawlies.optim.ga import GAConfig, GeneticAlgorithm
from crawlies.optim.gradient import GradientConfig, GradientOptimizer
from crawlies.optim.hybrid import HybridConfig, HybridOptimizer
from crawlies.optim.problem import ControllerProblem, FunctionProblem, Problem

#: Optimizer name -> (config class, optimizer class); ``make_optimizer`` builds from these.
OPTIMIZERS = {
    "ga": (GAConfig, GeneticAlgorithm),
    "cmaes": (CMAESConfig, CMAES),
    "grad": (GradientConfig, GradientOptimizer),
    "hybrid": (HybridConfig, HybridOptimizer),
    **nlopt_opt.registry_entries(),
}


def make_optimizer(name: str, config=None) -> Optimizer:
    """An optimizer by registry name (see :data:`OPTIMIZERS`), with its config (``None``: defaults)."""
    if name not in OPTIMIZERS:
        raise ValueError(f"optimizer: expected one of {sorted(OPTIMIZERS)}, got {name!r}")
    config_class, optimizer_class = OPTIMIZERS[name]
    if config is not None and not isinstance(config, config_class):
        raise TypeError(f"optimizer {name!r}: config: expected {config_class.__name__}, got {type(config).__name__}")
    return optimizer_class(config)


def check_controller(optimizer: str, controller: str) -> None:
    """``ValueError`` unless ``optimizer`` can evolve ``controller``'s genomes (CMA-ES, NLopt and the gradient
    optimizer need the CPG's continuous vector, the hybrid op-codes or CPG), naming the pairings that fit."""
    from crawlies.optim.genomes import CONTROLLER_KINDS
    from crawlies.optim.problem import genome_kind_of

    def fits(name: str, kind: str) -> bool:
        return genome_kind_of(kind) in OPTIMIZERS[name][1].genome_kinds

    if not fits(optimizer, controller):
        ok = [c for c in CONTROLLER_KINDS if fits(optimizer, c)]
        others = sorted(n for n in OPTIMIZERS if fits(n, controller))
        raise ValueError(f"optimizer {optimizer!r} evolves {' or '.join(ok)} controllers, got controller "
                         f"{controller!r} (for {controller!r}: optimizer {' or '.join(others)})")


__all__ = [
    "OPTIMIZERS",
    "ControllerProblem",
    "FunctionProblem",
    "GAConfig",
    "GeneticAlgorithm",
    "IterationRecord",
    "Optimizer",
    "Problem",
    "Progress",
    "Result",
    "RunCheckpoint",
    "Status",
    "check_controller",
    "make_optimizer",
    "make_rng",
    "run",
]
