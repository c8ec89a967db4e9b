"""The committed optimizer comparison: every optimizer family × 3 creatures × 5 seeds at equal rollout budgets.

    python scripts/run_comparison.py                  # writes benchmarks/comparison/ (resumes if interrupted)
    python scripts/run_comparison.py --smoke --out DIR  # seconds-long sanity run (used by the tests)
    python scripts/run_comparison.py --workers 1 --out DIR

The optimizers are picked from the registry when the script runs: the GA, CMA-ES, eight NLopt
derivative-free algorithms (four local LN_*, four global GN_*), and — when the CPG problem has gradients
from the differentiable rollout — NLopt's LD_* gradient algorithms, ``grad`` and ``hybrid``, each only
if registered. Genomes: op-code programs for the GA and the hybrid (structure is what they search),
the CPG controller's unit-box vector for every continuous optimizer.

Settings (all in :func:`comparison_config`): 1000 rollouts per run (a backward pass counts as one),
3 s evaluations (instead of the default 10 s, so that the whole comparison fits in under an hour on a
2-core CPU; summary.md gives the run wall time it took), GA population 32,
CMA-ES with its default population and IPOP restarts, ``grad`` with 8 starts; NLopt with 4 instances
in lockstep (8 for LD_*, whose backward passes are cheaper per world in larger batches; 2 for
CRS2/ISRES/ESCH with a population of 60, since NLopt's defaults of 10-20 × D points would use up the
budget before the first generation).
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_OUT = REPO / "benchmarks" / "comparison"
CREATURES = ("quadruped-2d", "quadruped-3d", "inchworm-2d")  # 2D, 3D, and one with claws
NLOPT_DERIVATIVE_FREE = ("LN_BOBYQA", "LN_SBPLX", "LN_COBYLA", "LN_NELDERMEAD",
                         "GN_CRS2_LM", "GN_ISRES", "GN_ESCH", "GN_DIRECT_L")
NLOPT_GRADIENT = ("LD_LBFGS", "LD_MMA", "LD_SLSQP")


SETTINGS_NOTES = (
    "Evaluations last 3 s (not the default 10 s) so that the comparison fits in under an hour on the 2-core CPU "
    "(the calls above give the time it took, two runs at a time). GA "
    "population 32 (elitism 2, tournaments of 3); CMA-ES with its default population (4 + 3 ln D) and IPOP restarts; "
    "grad: 8 Adam starts; NLopt: 4 instances in lockstep (8 for LD_*; 2 for CRS2/ISRES/ESCH, with a population of "
    "60), each restarting from a random point when it ends. Wall times are per run, two runs at a time on the 2 "
    "cores, and depend on what else the machine was doing (see the load averages above).",
    "The GA and the hybrid search op-code programs (their home representation: the GA's crossover and mutation "
    "act on the op-code structure), every other optimizer the CPG vector, so GA/hybrid against the rest compares "
    "representation and optimizer together; among the continuous optimizers the genome is the same.",
    "GN_DIRECT_L is deterministic: its 4 instances tile the box along seed-chosen coordinates, so its seeds differ "
    "only in that tiling.",
)


def gradients_available() -> bool:
    """Whether the CPG problem of the comparison can give gradients (the differentiable rollout exists)."""
    try:
        from crawlies.optim.parameter_problem import CpgParameterProblem
    except ImportError:
        return False
    return bool(getattr(CpgParameterProblem, "has_gradient", False))


def pick_optimizers() -> tuple[list[str], list[str]]:
    """(optimizers to compare, notes on what was left out) from what is registered now."""
    from crawlies.optim import OPTIMIZERS

    wanted = ["ga", "cmaes", *(f"nlopt:{a}" for a in NLOPT_DERIVATIVE_FREE)]
    notes = []
    if gradients_available():
        wanted += [f"nlopt:{a}" for a in NLOPT_GRADIENT]
    else:
        notes.append("No differentiable rollout here: NLopt's LD_* algorithms were left out.")
    wanted += ["grad", "hybrid"]
    missing = [o for o in wanted if o not in OPTIMIZERS]
    if missing:
        notes.append(f"Not registered when this ran, so left out: {', '.join(missing)}.")
    return [o for o in wanted if o in OPTIMIZERS], notes


def comparison_config(*, smoke: bool, workers: int):
    from crawlies.optim.compare import CompareConfig

    optimizers, notes = pick_optimizers()
    sections: dict = {"ga": {"population": 32}, "hybrid": {"ga": {"population": 32}}, "grad": {"starts": 8},
                      "nlopt": {"population": 4}}
    for a in NLOPT_GRADIENT:  # a batch of 8 costs little more per backward pass than one of 4
        sections[f"nlopt:{a}"] = {"population": 8}
    for a in ("GN_CRS2_LM", "GN_ISRES", "GN_ESCH"):  # NLopt's default populations (10-20 × D) outlast the budget
        sections[f"nlopt:{a}"] = {"population": 2, "nlopt_population": 60}
    if smoke:
        optimizers = [o for o in optimizers if o in ("ga", "cmaes", "nlopt:LN_BOBYQA", "nlopt:LD_LBFGS")]
        return CompareConfig(optimizers=tuple(optimizers), creatures=("quadruped-2d",), seeds=(0,), budget=40,
                             seconds=0.3, checkpoints=4, workers=1, video=False,
                             sections={"ga": {"population": 8}, "nlopt": {"population": 4}}), notes
    return CompareConfig(optimizers=tuple(optimizers), creatures=CREATURES, tasks=("walk",), seeds=(0, 1, 2, 3, 4),
                         budget=1000, seconds=3.0, checkpoints=20, device="cpu", workers=workers,
                         sections=sections), notes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(DEFAULT_OUT), help=f"output directory (default {DEFAULT_OUT})")
    parser.add_argument("--workers", type=int, default=2, help="runs at once, in separate processes (default 2)")
    parser.add_argument("--smoke", action="store_true", help="a seconds-long run of a tiny matrix")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")

    from crawlies.commands.compare import ProgressLines
    from crawlies.comparison import compare

    config, notes = comparison_config(smoke=args.smoke, workers=args.workers)
    given = list(argv if argv is not None else sys.argv[1:])
    command = shlex.join(["python", "scripts/run_comparison.py", *given])
    if not args.smoke:
        notes = [*notes, *SETTINGS_NOTES]
    started = time.perf_counter()
    result = compare(config, out=args.out, command=command, notes=notes, progress=ProgressLines())
    print(f"{result.ran} runs done, {result.skipped} found finished in {time.perf_counter() - started:.0f} s; "
          f"files in {result.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
