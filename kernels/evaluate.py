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
from crawlies.kernels.backends import backend, tiled, unrolled
from crawlies.kernels.backends.contract import Recording, new_state
from crawlies.kernels.control import compile_control
from crawlies.kernels.model import CompiledModel, compile_model
from crawlies.kernels.options import SimOptions
from crawlies.kernels.physics import State, sim_params
from crawlies.kernels.programs import DEVICE_TREE_LIMITS, ControlProgram, TreeLimits
from crawlies.kernels.simulate import resolve_device, simulate
from crawlies.kernels.tasks import ROBUST_SEED, Score, Task, score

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
        tree_limits: Size limits expression trees are compiled against (their interpreter stack too).
        path: The forward rollout path: ``"unrolled"`` (:mod:`~crawlies.kernels.backends.unrolled`), ``"fused"`` (one
            generic thread-per-world kernel), ``"tiled"`` (block per world, CUDA; on the CPU only under
            ``warp.config.enable_cpu_blocks``, for tests), ``"per-step"`` (the reference), or ``"auto"``:
            - CPU: unrolled, or fused beyond :data:`~crawlies.kernels.backends.unrolled.MAX_UNROLLED_ELEMENTS` elements;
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
        tree_limits: TreeLimits = DEVICE_TREE_LIMITS,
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
            path = "unrolled" if unrolled.suits(creature) else "fused"
        cpu_tiled = path == "tiled" and not self.device.startswith("cuda")
        if cpu_tiled and not wp.config.enable_cpu_blocks:
            # Without block emulation Warp's CPU backend runs one thread per block: the tiled kernel's scores
            # would be wrong, not slow.
            raise ValueError("path 'tiled': the block-per-world kernel needs a CUDA device (on the CPU only with "
                             "warp.config.enable_cpu_blocks, as the tests set it); use 'unrolled' or 'fused'")
        self.path = path
        self.tree_limits = tree_limits
        self._models: dict[int, CompiledModel] = {}
        self._prepared: dict[tuple[str, int], object] = {}  # (backend, batch size) -> its prepared model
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
        if count >= CUDA_UNROLLED_MIN_WORLDS and unrolled.suits(self.creature):
            return "unrolled"
        return "tiled" if self.tiled_failure is None and tiled.suits(self.creature) else "fused"

    def _model(self, count: int) -> CompiledModel:
        if count not in self._models:
            self._models[count] = compile_model([self.creature] * count, self.device)
        return self._models[count]

    def _backend_model(self, path: str, count: int):
        """Backend ``path``'s prepared model for batches of ``count`` worlds (built once)."""
        if (path, count) not in self._prepared:
            self._prepared[path, count] = backend(path).prepare(self._model(count))
        return self._prepared[path, count]

    def evaluate(self, programs: Sequence[ControlProgram]) -> Score:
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
            worlds += [p, *p.perturbed_copies(k, self.task.robust_sigma, seed=ROBUST_SEED)]
        scored = self._score(worlds)
        own = np.arange(len(programs)) * (k + 1)
        fitness = np.median(scored.fitness.reshape(len(programs), k + 1), axis=1)
        return replace(scored.rows(own), fitness=fitness)

    def _score(self, programs: list[ControlProgram]) -> Score:
        """Fitness and metrics for each program, one world each."""
        start = time.perf_counter()
        shards = min(self.threads, max(1, len(programs) // 8))
        bounds = np.linspace(0, len(programs), shards + 1).round().astype(int)
        parts = [programs[a:b] for a, b in itertools.pairwise(bounds)]
        for p in parts:  # compile serially; the threads only read the caches
            if self.path_for(len(p)) != "tiled":  # the tiled kernel's lists are built where its failure is caught
                self._backend_model(self.path_for(len(p)), len(p))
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

    def _run(self, programs: list[ControlProgram]):
        cm = self._model(len(programs))
        control = compile_control(cm, programs, self.seconds, tree_limits=self.tree_limits)
        state = self._rollout(cm, control)
        self._wait()
        return self._accumulators(state, len(programs))

    def _rollout(self, cm: CompiledModel, control, record: Recording | None = None) -> State:
        """Launch the batch's rollout on the backend :meth:`path_for` chooses (the fused one where "auto"'s
        tiled kernel failed)."""
        path = self.path_for(cm.world_count)
        if path == "tiled":
            state = self._rollout_tiled(cm, control, record)
            if state is not None:
                return state
            path = "fused"
        model = self._backend_model(path, cm.world_count)
        return backend(path).rollout(model, control, self.params, new_state(cm), self.steps, record=record)

    def _wait(self) -> None:
        """Wait for the launched rollouts, running the :attr:`on_wait` hook first (once per evaluate)."""
        hook, self._wait_hook = self._wait_hook, None
        if hook is not None:
            hook()
        wp.synchronize_device(self.device)

    def _rollout_tiled(self, cm: CompiledModel, control, record: Recording | None) -> State | None:
        """The tiled backend's rollout of ``cm``; ``None`` when "auto"'s first tiled launch of this batch size
        fails (the error is logged and the caller runs the fused kernel, as "auto" does from then on) — a kernel
        that cannot be built for this GPU costs speed, not the run."""
        first = cm.world_count not in self._tiled_ran
        try:
            model = self._backend_model("tiled", cm.world_count)
            state = tiled.rollout(model, control, self.params, new_state(cm), self.steps, record=record)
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

    def replay(self, program: ControlProgram, *, record_every: int = 10):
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
