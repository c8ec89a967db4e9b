"""Fast forward evaluation: one call scores a batch of controllers for one creature and task.

The whole batch runs in one fused kernel launch (no recording, no per-step Python); fitness comes from
accumulators the kernel keeps (peak COM height, actuator work) and the final state.
"""

from __future__ import annotations

import itertools
import logging
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np
import warp as wp

from crawlies.creatures.spec import CreatureSpec
from crawlies.kernels.control import compile_control
from crawlies.kernels.controllers import Program, TreeConfig, perturbed_copies
from crawlies.kernels.model import CompiledModel, compile_model
from crawlies.kernels.options import SimOptions
from crawlies.kernels.physics import sim_params
from crawlies.kernels.rollout import new_state, rollout
from crawlies.kernels.simulate import resolve_device, simulate
from crawlies.kernels.tasks import ROBUST_SEED, Score, Task, score
from crawlies.kernels.unrolled import UnrolledModel, unrolled_suits

log = logging.getLogger(__name__)

#: Forward paths an :class:`Evaluator` can use (see its ``path`` argument).
PATHS = ("auto", "unrolled", "fused", "tiled", "per-step")
#: On CUDA, "auto" runs batches of at least this many worlds on the unrolled kernel (one thread per world,
#: throughput-bound once the GPU is full) and smaller ones on the tiled kernel (a block per world, which
#: hides per-step latency when there are too few worlds to fill the GPU); see benchmarks/sim-gpu.md.
CUDA_UNROLLED_MIN_WORLDS = 8192


@dataclass(frozen=True)
class EvaluationStats:
    rollouts: int
    seconds: float  # wall time of the batch [s]


class Evaluator:
    """Scores controllers of one creature on one task; compiled models are cached per batch size.

    Args:
        creature: The morphology every world shares.
        task: What to score.
        options: Physics settings (the task may add terrain).
        seconds: Evaluation duration [s].
        device: Warp device (``None``: CUDA if present).
        tree_config: Size limits expression trees are compiled against (default :class:`TreeConfig`).
        path: The forward rollout path: ``"unrolled"`` (:mod:`~crawlies.kernels.unrolled`), ``"fused"`` (one
            generic thread-per-world kernel), ``"tiled"`` (block per world, CUDA; on the CPU only under
            ``warp.config.enable_cpu_blocks``, for tests), ``"per-step"`` (the reference), or ``"auto"``:
            - CPU: unrolled, or fused beyond :data:`~crawlies.kernels.unrolled.MAX_UNROLLED_ELEMENTS` elements;
            - CUDA: unrolled from :data:`CUDA_UNROLLED_MIN_WORLDS` worlds, else tiled (fused where a block
              cannot hold a lane per node, and from then on if the tiled kernel fails on its first batch).
            On the CPU ``unrolled`` and ``fused`` give bit-identical scores.
        threads: CPU only: shard each batch over this many threads (Warp's CPU backend runs a launch
            on one core; launches release the GIL). ``None``: one per core. Results are identical
            to one thread, since worlds never interact.
    """

    def __init__(
        self,
        creature: CreatureSpec,
        task: Task,
        *,
        options: SimOptions | None = None,
        seconds: float = 10.0,
        device: str | None = None,
        threads: int | None = None,
        path: str = "auto",
        tree_config: TreeConfig | None = None,
    ) -> None:
        self.creature = creature
        self.task = task
        self.options = task.sim_options(creature, options or SimOptions())
        self.seconds = float(seconds)
        self.steps = self.options.steps_for(seconds)
        self.device = resolve_device(device)
        self.params = sim_params(self.options)
        if path not in PATHS:
            raise ValueError(f"path: expected one of {', '.join(PATHS)}, got {path!r}")
        # CUDA "auto" is resolved per batch size (see path_for); on the CPU it is the unrolled kernel unless
        # the morphology is too big to be worth generating and compiling straight-line code for.
        if path == "auto" and not self.device.startswith("cuda"):
            path = "unrolled" if unrolled_suits(creature) else "fused"
        cpu_tiled = path == "tiled" and not self.device.startswith("cuda")
        if cpu_tiled and not wp.config.enable_cpu_blocks:
            # Without block emulation Warp's CPU backend runs one thread per block: the tiled kernel's scores
            # would be wrong, not slow.
            raise ValueError("path 'tiled': the block-per-world kernel needs a CUDA device (on the CPU only with "
                             "warp.config.enable_cpu_blocks, as the tests set it); use 'unrolled' or 'fused'")
        self.path = path
        self.tree_config = tree_config
        self._models: dict[int, CompiledModel] = {}
        self._tiled: dict[int, object] = {}
        self._unrolled: dict[int, UnrolledModel] = {}
        self._tiled_ran: set[int] = set()  # batch sizes the tiled kernel has run
        #: Why "auto" stopped using the tiled kernel (its first launch failed), or ``None``.
        self.tiled_failure: str | None = None
        self.rollouts = 0
        self.last = EvaluationStats(0, 0.0)
        #: Called once per :meth:`evaluate` while the rollouts run: on a GPU between their launch and the wait
        #: for them (the run directory's deferred writes use it, :class:`~crawlies.runs.WriteBehind`); on the
        #: CPU, where a launch runs the rollouts, after them. It must not raise.
        self.on_wait: Callable[[], None] | None = None
        self._wait_hook: Callable[[], None] | None = None
        if threads is None:
            threads = os.cpu_count() or 1
        if not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads: expected an integer >= 1, got {threads!r}")
        # Warp's CPU block emulation is not safe for two tiled launches at once (16 or more worlds over two
        # threads crashed the process), so the CPU tiled path runs unsharded.
        self.threads = 1 if self.device.startswith("cuda") or cpu_tiled else threads
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None

    def path_for(self, count: int) -> str:
        """The forward path a batch of ``count`` worlds runs on."""
        if self.path != "auto":
            return self.path
        from crawlies.kernels.tiled import tiled_suits

        if count >= CUDA_UNROLLED_MIN_WORLDS and unrolled_suits(self.creature):
            return "unrolled"
        return "tiled" if self.tiled_failure is None and tiled_suits(self.creature) else "fused"

    def _model(self, count: int) -> CompiledModel:
        if count not in self._models:
            self._models[count] = cm = compile_model([self.creature] * count, self.device)
            if self.path_for(count) == "unrolled":
                from crawlies.kernels.unrolled import build_unrolled

                self._unrolled[count] = build_unrolled(cm)
        return self._models[count]

    def evaluate(self, programs: Sequence[Program]) -> Score:
        """Fitness and metrics for each program: one world each, or with a robust task
        (``task.robust_copies`` > 0) the median fitness of the program and its nudged copies."""
        if len(programs) == 0:
            raise ValueError("evaluate: expected at least one program, got none")
        programs = list(programs)
        k = self.task.robust_copies
        if not k:
            return self._score(programs)
        worlds = []
        for p in programs:
            worlds += [p, *perturbed_copies(p, k, self.task.robust_sigma, seed=ROBUST_SEED)]
        scored = self._score(worlds)
        own = np.arange(len(programs)) * (k + 1)
        fitness = np.median(scored.fitness.reshape(len(programs), k + 1), axis=1)
        return replace(scored.rows(own), fitness=fitness)

    def _score(self, programs: list[Program]) -> Score:
        """Fitness and metrics for each program, one world each."""
        start = time.perf_counter()
        shards = min(self.threads, max(1, len(programs) // 8))
        bounds = np.linspace(0, len(programs), shards + 1).round().astype(int)
        parts = [programs[a:b] for a, b in itertools.pairwise(bounds)]
        for p in parts:
            self._model(len(p))  # compile serially; the threads only read the cache
        if self._pool is None or shards == 1:
            self._wait_hook = self.on_wait  # called by the first _run between its launch and its wait
            results = [self._run(p) for p in parts]
        else:
            self._wait_hook = None  # the shards' threads never run it (nor one left by a batch that raised)
            results = list(self._pool.map(self._run, parts))
            if self.on_wait is not None:
                self.on_wait()
        final_com, com_max_y, work, failed = (np.concatenate(x) for x in zip(*results, strict=True))
        out = score(self.task, self.creature, final_com, com_max_y, work, failed)
        self.rollouts += len(programs)
        self.last = EvaluationStats(len(programs), time.perf_counter() - start)
        return out

    def _run(self, programs: list[Program]):
        cm = self._model(len(programs))
        control = compile_control(cm, programs, self.seconds, tree_config=self.tree_config)
        path = self.path_for(len(programs))
        state = self._rollout_tiled(cm, control) if path == "tiled" else None  # None: fall back to fused
        if path == "unrolled":
            from crawlies.kernels.unrolled import rollout_unrolled

            state = rollout_unrolled(self._unrolled[len(programs)], control, self.params, new_state(cm), self.steps)
        elif state is None:
            state = rollout(cm, control, self.params, self.steps, fused=path != "per-step").state
        self._wait()
        return self._accumulators(state, len(programs))

    def _wait(self) -> None:
        """Wait for the launched rollouts, running the :attr:`on_wait` hook first (once per evaluate)."""
        hook, self._wait_hook = self._wait_hook, None
        if hook is not None:
            hook()
        wp.synchronize_device(self.device)

    def _rollout_tiled(self, cm: CompiledModel, control, **kwargs):
        """The tiled kernel's rollout of ``cm`` (``kwargs`` go to ``rollout_tiled``); ``None`` when "auto"'s
        first tiled launch of this batch size fails (the error is logged and the caller runs the fused kernel,
        as "auto" does from then on) — a kernel that cannot be built for this GPU costs speed, not the run."""
        from crawlies.kernels.tiled import rollout_tiled

        first = cm.world_count not in self._tiled_ran
        try:
            state = rollout_tiled(self._tiled_model(cm), control, self.params, new_state(cm), self.steps, **kwargs)
            if first:
                wp.synchronize_device(self.device)  # a launch error surfaces here, not in a later call
        except Exception as e:
            if self.path != "auto" or not first:
                raise
            self.tiled_failure = f"{type(e).__name__}: {e}"
            log.warning("the tiled kernel failed on %s (%s); evaluating on the fused kernel instead",
                        self.device, self.tiled_failure)
            return None
        self._tiled_ran.add(cm.world_count)
        return state

    def _tiled_model(self, cm: CompiledModel):
        """The tiled kernel's incidence lists for this batch size's model (built once)."""
        from crawlies.kernels.tiled import build_incidence

        if cm.world_count not in self._tiled:
            self._tiled[cm.world_count] = build_incidence(cm)
        return self._tiled[cm.world_count]

    def _accumulators(self, state, count: int):
        """(final COM, peak COM height, work, failed) per world from a rollout's final state."""
        q = state.node_q.numpy().astype(np.float64).reshape(count, self.creature.node_count, 3)
        m = self.creature.masses
        final_com = (q * m[None, :, None]).sum(axis=1) / m.sum()
        return (
            final_com,
            state.world_com_max_y.numpy().astype(np.float64),
            state.world_work.numpy().astype(np.float64),
            state.world_failed.numpy() != 0,
        )

    def replay(self, program: Program, *, record_every: int = 10):
        """Re-simulate one program with recording; returns (trajectory, score) — the score matches evaluate."""
        traj = simulate(
            self.creature,
            controls=[program],
            seconds=self.seconds,
            options=self.options,
            device=self.device,
            record_every=record_every,
        )[0]
        return traj, self.evaluate([program])
