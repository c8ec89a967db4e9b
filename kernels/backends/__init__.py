"""Forward rollout backends: one contract (:mod:`~crawlies.kernels.backends.contract`), one module each.

=============  ==========================================  ===============================================
backend        layout                                      where
=============  ==========================================  ===============================================
``fused``      one thread per world, all steps, one launch  CPU and CUDA; any population; full recording
``per-step``   one launch per step, one thread per world    CPU and CUDA; the reference and the baseline
``unrolled``   source generated per morphology, values in   CPU; CUDA from large batches (one morphology)
               registers
``tiled``      one block per world, one lane per node       CUDA (block-per-world tiles)
=============  ==========================================  ===============================================

Each module has ``prepare(cm)``, ``rollout(model, control, params, state, steps, *, record=None)``,
``suits(spec)`` and ``RECORDS_FULL``; :class:`~crawlies.kernels.evaluate.Evaluator` chooses one per batch.
A new backend is a new module here and a line in :data:`BACKENDS`. Every backend calls the force laws of
:mod:`crawlies.kernels.physics` and the step's shared pieces of :mod:`crawlies.kernels.step`.
"""

from __future__ import annotations

from types import ModuleType

from crawlies.kernels.backends import fused, per_step, tiled, unrolled

#: Backend name → module.
BACKENDS: dict[str, ModuleType] = {"fused": fused, "per-step": per_step, "unrolled": unrolled, "tiled": tiled}


def backend(name: str) -> ModuleType:
    """The backend module called ``name`` (a key of :data:`BACKENDS`).

    Raises:
        ValueError: an unknown name (the message lists the known ones).
    """
    if name not in BACKENDS:
        raise ValueError(f"backend: expected one of {', '.join(BACKENDS)}, got {name!r}")
    return BACKENDS[name]
