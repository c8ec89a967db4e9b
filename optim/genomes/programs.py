"""Any controller program: the union of the families, their file form (a format version and a ``kind``), and
the robustness nudges of a program whatever its family."""

from __future__ import annotations

import numpy as np

from crawlies.optim.genomes.common import (
    CONTROLLER_FORMAT_VERSION,
    FEEDBACK_FORMAT_VERSION,
    PERTURB_SEED,
    READABLE_CONTROLLER_FORMAT_VERSIONS,
    check_sigma,
)
from crawlies.optim.genomes.cpg import CpgProgram
from crawlies.optim.genomes.opcodes import OpcodeProgram
from crawlies.optim.genomes.trees import TreeProgram

#: The controllers a run may evolve. ``gait`` (the gait-structured genome of :mod:`crawlies.optim.genomes.gait`)
#: decodes to a CPG program, so the device runs it as ``cpg``.
CONTROLLER_KINDS = ("opcodes", "trees", "cpg", "gait")

Program = OpcodeProgram | TreeProgram | CpgProgram


def perturb_program(program: Program, rng: np.random.Generator, sigma: float) -> Program:
    """A copy of ``program`` with every continuous parameter nudged by relative noise of ``sigma``.

    The robustness probe of :func:`crawlies.replay`: a gait whose distance changes a lot under a nudge of,
    say, 1e-6 rides on chaotic contact dynamics rather than on a pattern. Op-codes: magnitude and duration
    × (1 + N(0, sigma²)), the magnitude clipped to [0, 1]; trees: each constant × (1 + N(0, sigma²)); CPG:
    frequency, amplitude × (1 + N(0, sigma²)), phase and offset + N(0, sigma²). The structure (op kinds,
    targets, tree shapes) is kept. ``sigma`` 0 returns an equal program.
    """
    check_sigma(sigma)
    return program.perturbed(rng, sigma)


def perturbed_copies(program: Program, copies: int, sigma: float, *, seed: int = PERTURB_SEED) -> list[Program]:
    """``copies`` nudged copies of ``program`` (:func:`perturb_program`, one generator seeded ``seed``): the
    robustness probe's batch (:data:`PERTURB_SEED`), or a robust task's
    (:data:`~crawlies.kernels.tasks.ROBUST_SEED`). The same as ``program.perturbed_copies``."""
    return list(program.perturbed_copies(copies, sigma, seed=seed))


def program_to_dict(program: Program) -> dict:
    """JSON-ready form with a format version (:data:`FEEDBACK_FORMAT_VERSION` for a CPG with contact feedback,
    which an older reader must refuse rather than run open-loop)."""
    version = FEEDBACK_FORMAT_VERSION if getattr(program, "has_feedback", False) else CONTROLLER_FORMAT_VERSION
    return {"format_version": version, **program.to_dict()}


def program_from_dict(d: dict, *, source: str = "<dict>") -> Program:
    """Inverse of :func:`program_to_dict`; raises ``ValueError`` naming ``source`` when malformed."""
    if not isinstance(d, dict):
        raise ValueError(f"{source}: controller: expected a table, got {type(d).__name__}")
    version = d.get("format_version")
    if isinstance(version, bool) or version not in READABLE_CONTROLLER_FORMAT_VERSIONS:
        raise ValueError(
            f"{source}: controller.format_version: expected one of {READABLE_CONTROLLER_FORMAT_VERSIONS}, "
            f"got {version!r}"
        )
    kind = d.get("kind")
    try:
        if kind == "opcodes":
            return OpcodeProgram.from_dict(d, format_version=version)
        if kind == "trees":
            return TreeProgram.from_dict(d)
        if kind == "cpg":
            return CpgProgram.from_dict(d)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{source}: controller ({kind}): {exc}") from exc
    raise ValueError(f"{source}: controller.kind: expected one of {CONTROLLER_KINDS}, got {kind!r}")
