"""The input limits of an evolve run, checked on its resolved configuration before any population exists.

A configuration comes from flags, the Python API, a ``--config`` file or a run directory's ``config.toml``
(``--resume``); all of them meet in :func:`check_run_limits`, so each is refused the same way: one
:class:`~crawlies.creatures.limits.InputLimitError` naming the source, the field and the limit.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from crawlies.creatures.limits import LIMITS, InputLimitError, check_count, check_fields, check_number

if TYPE_CHECKING:
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.runs import EvolveConfig


def check_run_limits(cfg: EvolveConfig, evaluator: Evaluator, *, source: str) -> None:
    """Refuse a run whose sizes are past :data:`~crawlies.creatures.limits.LIMITS` or whose recording (a loop
    term's poses) would not fit in the memory left, before any genome is made or any world simulated.

    Args:
        cfg: The resolved configuration.
        evaluator: Its evaluator (made, nothing allocated per world yet).
        source: Where the configuration came from (a file, ``"evolve"``), for the messages.

    Raises:
        InputLimitError: a count or size past its limit, e.g. ``"evolve: population: 1,000,000,000 is past the
            limit of 1,000,000"``.
        ValueError: the loop term's recorded poses need more memory than is free (with the GiB).
    """
    from crawlies.kernels.loop_fitness import LoopScoringEvaluator

    check_count(cfg.population, name=f"{source}: population", limit=LIMITS.population)
    check_count(cfg.generations, name=f"{source}: generations", limit=LIMITS.generations, minimum=0)
    check_number(cfg.seconds, name=f"{source}: seconds", limit=LIMITS.seconds)
    check_count(evaluator.steps, name=f"{source}: steps (seconds / [sim] dt)", limit=LIMITS.steps)
    islands = cfg.islands.count if cfg.islands is not None else 1  # within its limit: IslandConfig checks it
    check_fields(cfg.optimizer_config, source=f"{source}: [{cfg.optimizer}]")
    for section in ("opcodes", "trees", "run"):
        check_fields(getattr(cfg, section), source=f"{source}: [{section}]")
    batch = cfg.population * (1 + cfg.task.robust_copies)  # worlds of one evaluation
    if batch > LIMITS.population:
        raise InputLimitError(f"{source}: population × (1 + robust_copies): {batch:,} worlds per evaluation is past "
                              f"the limit of {LIMITS.population:,}")
    if cfg.population * islands > LIMITS.population:  # genomes alive at once
        raise InputLimitError(f"{source}: population × [islands] count: {cfg.population * islands:,} individuals is "
                              f"past the limit of {LIMITS.population:,}")
    if isinstance(evaluator, LoopScoringEvaluator):
        evaluator.check_fits(batch)


def check_replay_limits(source: str, *, fps: float, perturb: int, seconds: float) -> None:
    """Refuse a replay of ``source`` (a ``best.json``) past the limits: its recording rate ``fps``, its ``perturb``
    nudged copies and the file's own evaluated ``seconds`` — before any copy is made or any world simulated."""
    check_number(fps, name="replay: fps", limit=LIMITS.fps)
    check_count(perturb, name="replay: perturb", limit=LIMITS.perturb, minimum=0)
    check_number(seconds, name=f"{source}: seconds", limit=LIMITS.seconds)
