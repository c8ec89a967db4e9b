"""A run's ``best.json``: the document :func:`crawlies.evolve` writes (:func:`best_document`) and
:func:`replay`, which re-simulates it.

Heavy modules (Warp, the kernels) load inside the functions, so ``import crawlies`` stays fast.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from crawlies.run_limits import check_replay_limits
from crawlies.runs import BEST_FORMAT_VERSION, read_best_file

if TYPE_CHECKING:
    from crawlies.creatures.spec import CreatureSpec
    from crawlies.creatures.trajectory import Trajectory
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.tasks import Score, Task
    from crawlies.optim.genomes import Program
    from crawlies.optim.problem import ControllerProblem
    from crawlies.runs import EvolveConfig

log = logging.getLogger(__name__)


def best_document(
    cfg: EvolveConfig, spec: CreatureSpec, problem: ControllerProblem, genome, fitness: float, metrics: Mapping
) -> dict[str, Any]:
    """The ``best.json`` content: the genome and everything needed to replay it (no wall times, so
    resumed and uninterrupted runs write identical files)."""
    from crawlies.creatures.format import spec_to_dict
    from crawlies.optim.genomes import program_to_dict
    from crawlies.optim.versions import version_fields

    doc: dict[str, Any] = {
        "format_version": BEST_FORMAT_VERSION,
        "kind": "crawlies-best",
        **version_fields(),
        "fitness": fitness,
        "score": {k: (bool(v) if k == "failed" else v) for k, v in metrics.items()},
        "controller": cfg.controller,
        "genome": program_to_dict(problem.decode(genome)),
    }
    if problem.genome_kind == "vector":
        doc["genome_vector"] = problem.genome_to_json(genome)
    doc.update(
        {
            "task": cfg.task.to_dict(),
            "creature": spec_to_dict(spec),
            "sim": cfg.sim.to_dict(),
            "seconds": cfg.seconds,
            "seed": cfg.seed,
            "device": problem.evaluator.device,
            "optimizer": cfg.optimizer,
        }
    )
    return doc


#: The packages a replay's numbers depend on (of those every ``best.json`` records, :mod:`crawlies.optim.versions`):
#: crawlies' model, Warp's compiled kernels, and NumPy (the gait tasks' body-frame fit is an SVD from the LAPACK
#: NumPy's wheel bundles, whose last bits change between NumPy releases). The optimizers' packages shaped the run,
#: not its replay.
REPLAY_PACKAGES = ("crawlies", "warp", "numpy")


@dataclass(frozen=True)
class ReplayResult:
    """What :func:`replay` returns.

    Attributes:
        path: The ``best.json`` replayed.
        fitness: Fitness of the re-simulation.
        logged_fitness: Fitness recorded in the file.
        score: The full score of the re-simulation (arrays of one world).
        program: The replayed controller.
        creature: The creature.
        trajectory: The recorded trajectory (when ``out`` or ``record`` asked for it), else ``None``.
        trajectory_path: Where the trajectory was saved, if anywhere.
        device: The device it was re-simulated on.
        perturbed: With ``perturb``: the score of the nudged copies, else ``None``.
        sigma: The nudge's relative size.
        version_drift: What the file was written with that differs from here, e.g. ``("warp 1.19.0 (here
            1.20.1)",)``; empty when the versions agree (or the file does not record them): only then is a
            replay on the CPU expected to be exact.
    """

    path: Path
    fitness: float
    logged_fitness: float
    score: Score
    program: Program
    creature: CreatureSpec
    trajectory: Trajectory | None = None
    trajectory_path: Path | None = None
    device: str = "cpu"
    perturbed: Score | None = None
    sigma: float = 0.0
    version_drift: tuple[str, ...] = ()

    @property
    def matches(self) -> bool:
        """Whether the re-simulation reproduced the logged fitness exactly."""
        return self.fitness == self.logged_fitness

    def recorded(self) -> Trajectory:
        """:attr:`trajectory`; raises ``ValueError`` when none was recorded (replay without ``record`` or ``out``)."""
        if self.trajectory is None:
            raise ValueError(f"{self.path}: replay recorded no trajectory (pass record=True or out=...)")
        return self.trajectory

    def gait_report(self, **kwargs: Any):
        """:func:`crawlies.creatures.gait.gait_report` of the recorded trajectory, with the replay's positive work,
        its controller's period and, for a legged creature, its legs' feet (the feet the natural-gait tasks
        score); ``kwargs`` go to it (``forward``, ``settle``, ...)."""
        from crawlies.creatures.gait import gait_report
        from crawlies.creatures.limbs import find_legs
        from crawlies.kernels.tasks import controller_period

        kwargs.setdefault("feet", [leg.foot for leg in find_legs(self.creature)] or None)
        kwargs.setdefault("work", float(self.score.work[0]))
        kwargs.setdefault("controller_period", controller_period(self.program))
        return gait_report(self.recorded(), **kwargs)


def replay(
    path: str | os.PathLike[str],
    *,
    out: str | os.PathLike[str] | None = None,
    device: str | None = None,
    record: bool = False,
    fps: float = 100.0,
    perturb: int = 0,
    sigma: float = 1e-6,
) -> ReplayResult:
    """Re-simulate the genome of a ``best.json`` (on its recorded device unless ``device`` is given).

    Args:
        path: A ``best.json`` written by :func:`crawlies.evolve` (or its run directory).
        out: Save the recorded trajectory here (``.npz``).
        device: Warp device (default: the one the run used).
        record: Return the trajectory even without ``out``.
        fps: Recorded frames per second of the trajectory.
        perturb: Also score this many copies of the genome with every continuous parameter nudged by
            relative noise ``sigma`` (:func:`~crawlies.optim.genomes.perturbed_copies`, seeded, one
            batch): how robust the gait is. The result's ``perturbed`` holds their score.
        sigma: The nudge's relative size.

    Raises:
        ValueError: the file is malformed (the message names it and the field).
    """
    from crawlies.kernels.loop_fitness import make_evaluator
    from crawlies.optim.genomes import check_sigma, perturbed_copies
    from crawlies.optim.versions import drift_from_here

    path = Path(path)
    if path.is_dir():
        path = path / "best.json"
    source = str(path)
    doc = _read_best(path)
    best = _BestRun.parse(doc, source)
    if not (isinstance(fps, (int, float)) and fps > 0):
        raise ValueError(f"fps: expected a positive frame rate, got {fps!r}")
    if not (isinstance(perturb, int) and perturb >= 0):
        raise ValueError(f"perturb: expected a number of copies >= 0, got {perturb!r}")
    check_replay_limits(source, fps=fps, perturb=perturb, seconds=best.seconds)
    check_sigma(sigma)  # checked even without perturb: a bad --sigma is an error, not ignored
    evaluator = make_evaluator(best.creature, best.task, options=best.options, seconds=best.seconds,
                               device=_available(device or best.device))
    trajectory, saved = None, None
    if out is not None or record:
        trajectory, score = evaluator.replay(best.program, record_every=max(1, round(1.0 / (fps * best.options.dt))))
        trajectory = replace(trajectory, metadata={"source": source, "task": best.task.label,
                                                   "fitness": float(score.fitness[0])})
        if out is not None:
            saved = trajectory.save(out)
    else:
        score = evaluator.evaluate([best.program])
    fitness = float(score.fitness[0])
    drift = tuple(drift_from_here(doc, packages=REPLAY_PACKAGES))
    if fitness != best.fitness and not math.isnan(best.fitness):
        log.warning("%s: replayed fitness %r differs from the logged %r", source, fitness, best.fitness)
    perturbed = None
    if perturb:
        perturbed = evaluator.evaluate(perturbed_copies(best.program, perturb, sigma))
    return ReplayResult(path, fitness, best.fitness, score, best.program, best.creature, trajectory, saved,
                        evaluator.device, perturbed, sigma, drift)


def _read_best(path: Path) -> dict[str, Any]:
    """The document of a ``best.json``, checked for its kind and format version."""
    source = str(path)
    try:
        doc = read_best_file(path)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{source}: invalid JSON: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("kind") != "crawlies-best":
        raise ValueError(f"{source}: expected a crawlies best.json (kind 'crawlies-best')")
    if doc.get("format_version") != BEST_FORMAT_VERSION:
        raise ValueError(
            f"{source}: format_version: expected {BEST_FORMAT_VERSION}, got {doc.get('format_version')!r}"
        )
    return doc


@dataclass(frozen=True)
class _BestRun:
    """What a ``best.json`` says to re-simulate: creature, controller, task, physics, duration [s], the logged
    fitness and the device the run used (``None``: not recorded)."""

    creature: CreatureSpec
    program: Program
    task: Task
    options: SimOptions
    seconds: float
    fitness: float
    device: str | None

    @classmethod
    def parse(cls, doc: Mapping[str, Any], source: str) -> _BestRun:
        """Raises ``ValueError`` naming ``source`` and the field when one is missing or malformed."""
        from crawlies.creatures.format import spec_from_dict
        from crawlies.kernels.options import SimOptions
        from crawlies.kernels.tasks import Task
        from crawlies.optim.genomes import program_from_dict

        try:
            run = cls(
                creature=spec_from_dict(doc["creature"], source=f"{source}: creature"),
                program=program_from_dict(doc["genome"], source=f"{source}: genome"),
                task=Task.from_dict(doc["task"]),
                options=SimOptions.from_dict(doc["sim"]),
                seconds=float(doc["seconds"]),
                fitness=float(doc["fitness"]),
                device=doc.get("device"),
            )
        except KeyError as exc:
            raise ValueError(f"{source}: missing field {exc}") from exc
        feet = getattr(run.program, "foot", ())
        if feet and max(feet) >= run.creature.node_count:
            raise ValueError(f"{source}: genome.foot: expected node indices of the creature (below "
                             f"{run.creature.node_count}) or -1, got {max(feet)}")
        return run


def _available(device: str | None) -> str | None:
    from crawlies.kernels.simulate import resolve_device

    if device is None:
        return None
    try:
        return resolve_device(device)
    except ValueError:
        log.warning("device %r is not available here; replaying on the default device", device)
        return None
