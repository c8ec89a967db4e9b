"""Beyond one machine: crawlies on a Ray cluster (optional: ``pip install 'crawlies[distributed]'``).

- :func:`connect` joins a cluster (an address, ``"auto"``, ``"local"``, or Ray's own discovery) and is
  the only place Ray is imported; without Ray it raises :class:`RayNotInstalledError` with the install
  command.
- :func:`ray_executor` runs a comparison's runs as Ray tasks (one CPU, or one GPU each) for
  :func:`crawlies.optim.compare.compare`; results stream back as they finish, a run whose worker or
  node is lost is retried by Ray (resuming from its checkpoint file when it has one), and a retry that
  finds the run's result already written returns it instead of running again.
- :class:`RayIslands` is an :class:`~crawlies.optim.islands.IslandPool` with one Ray actor per island,
  each evaluating on its own device (a GPU Ray assigns it, or CPUs); :func:`island_pool` picks it or
  in-process islands for ``crawlies evolve --islands N [--ray ...]``.

Nothing here schedules, queues or talks over sockets itself: Ray does.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from functools import partial
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from collections.abc import Iterable

    from crawlies.creatures.spec import CreatureSpec
    from crawlies.optim.compare import Executor, RunSpec
    from crawlies.optim.islands import Island, LocalIslands
    from crawlies.optim.problem import ControllerProblem
    from crawlies.runs import EvolveConfig

log = logging.getLogger(__name__)

#: The command that installs Ray for crawlies.
INSTALL_HINT = "pip install 'crawlies[distributed]'"
#: Fractional Ray resources are exact to 1e-4; shares are rounded down to this grid so they always fit.
_RESOURCE_GRID = 10_000


class RayNotInstalledError(ImportError):
    """Ray was asked for but is not installed; the message gives the install command."""


def require_ray():
    """The ``ray`` module, or :class:`RayNotInstalledError` naming the install command."""
    try:
        import ray
    except ImportError as exc:
        raise RayNotInstalledError(f"--ray needs Ray, which is not installed: {INSTALL_HINT}") from exc
    return ray


def check_ray_flag(value: str | bool | None) -> None:
    """For the CLI: a ``--ray`` flag without Ray installed is a one-line user error with the install hint."""
    if value is None or value is False:
        return
    from crawlies.cli import UserError

    try:
        require_ray()
    except RayNotInstalledError as exc:
        raise UserError(str(exc)) from exc


def connect(address: str | bool | None = True):
    """Join a Ray cluster (once per process) and return the ``ray`` module.

    Args:
        address: ``True``/``None``: Ray's discovery (``RAY_ADDRESS``, else the cluster ``ray start``
            started on this machine, else a new local one); ``"auto"``: an existing cluster only;
            ``"local"``: a new local instance; else ``host:port`` or ``ray://host:port``.

    When this process is already connected (e.g. a test started Ray), that connection is used.
    """
    if address is not None and address is not True and not (isinstance(address, str) and address):
        raise ValueError(f"ray: expected an address, 'auto' or 'local', got {address!r}")
    ray = require_ray()
    if ray.is_initialized():
        return ray
    ray.init(address=address if isinstance(address, str) else None, logging_level=logging.WARNING)
    log.info("connected to Ray: %s", ray.cluster_resources())
    return ray


def resource_share(total: float, count: int, *, cap: float | None = None) -> float:
    """``total`` resource units split over ``count`` consumers: whole units when each gets at least one,
    else a fraction on Ray's grid (rounded down, so ``count`` of them fit), at most ``cap``."""
    share = total / count
    share = math.floor(share) if share >= 1 else math.floor(share * _RESOURCE_GRID) / _RESOURCE_GRID
    return share if cap is None else min(cap, share)


# -- comparisons -------------------------------------------------------------------------------------------
#: Ray re-runs a run whose worker process or node died this many times before the compare fails.
RUN_RETRIES = 3


def _execute_on_worker(fn: Callable[[RunSpec], dict], spec: RunSpec) -> dict:
    """A compare run inside a Ray task: on the CPUs Ray granted it, unless a lost attempt already finished it."""
    from dataclasses import replace

    import ray

    from crawlies.optim.compare import read_result

    done = read_result(spec)
    if done is not None and done["status"] == "ok":  # the attempt that wrote it was lost before returning
        return done
    cpus = ray.get_runtime_context().get_assigned_resources().get("CPU", 1.0)
    return fn(replace(spec, threads=max(1, int(cpus))))


def ray_executor(address: str | bool | None = True, *, retries: int = RUN_RETRIES) -> Executor:
    """An :data:`crawlies.optim.compare.Executor` that runs every run as a Ray task.

    Each task asks for one GPU when the runs' device is CUDA — or automatic on a cluster with GPUs —
    else one CPU (its evaluator then uses one thread). Results are yielded as tasks finish.

    Args:
        address: Where the cluster is (see :func:`connect`); connecting happens on the first run.
        retries: Attempts Ray makes after a worker or node dies (exceptions inside a run are not
            retried: the run records them as failed).
    """

    def execute(fn: Callable[[RunSpec], dict], specs: Sequence[RunSpec]) -> Iterable[dict]:
        if not specs:
            return
        ray = connect(address)
        gpu = _wants_gpu({s.device for s in specs}, ray.cluster_resources().get("GPU", 0.0))
        task = ray.remote(_execute_on_worker).options(
            num_cpus=1, num_gpus=1 if gpu else 0, max_retries=retries, retry_exceptions=False
        )
        pending = {task.remote(fn, spec): spec for spec in specs}
        log.info("%d runs submitted to Ray (%s each)", len(pending), "1 GPU" if gpu else "1 CPU")
        try:
            while pending:
                finished, _ = ray.wait(list(pending), num_returns=1)
                for ref in finished:
                    spec = pending.pop(ref)
                    try:
                        doc = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        raise RuntimeError(
                            f"compare: run {spec.label} was lost {retries + 1} times on Ray ({exc}); finished "
                            "runs are kept: run the same compare again to continue"
                        ) from exc
                    yield doc
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    return execute


def _wants_gpu(devices: set[str | None], cluster_gpus: float) -> bool:
    if devices == {"cpu"}:
        return False
    cuda = any(d is not None and d.startswith("cuda") for d in devices)
    if cuda and cluster_gpus < 1:
        raise ValueError(f"device: expected a Ray cluster with a GPU for {sorted(map(str, devices))}, got none")
    return cluster_gpus >= 1


# -- islands -------------------------------------------------------------------------------------------------
class _IslandHost:
    """The body of an island actor: builds its island on its worker's device and forwards calls to it."""

    def __init__(self, make_island: Callable[..., Island]) -> None:
        import ray

        device = "cuda:0" if ray.get_gpu_ids() else "cpu"  # Ray narrows CUDA_VISIBLE_DEVICES to its GPU
        cpus = ray.get_runtime_context().get_assigned_resources().get("CPU", 1.0)
        self.island = make_island(device=device, threads=max(1, int(cpus)))

    def call(self, method: str, *args: Any) -> Any:
        return getattr(self.island, method)(*args)


class RayIslands:
    """One Ray actor per island (spread over the cluster's nodes), island ``i`` built on its worker by
    ``make_island(device=..., threads=...)``.

    Args:
        make_island: Builds an island on its worker (picklable: a module-level function or a partial of one).
        count: Islands.
        gpu: Give each island a GPU (a fraction of one when there are more islands than GPUs), else CPUs.
        address: Where the cluster is (see :func:`connect`).
    """

    def __init__(self, make_island: Callable[..., Island], count: int, *, gpu: bool, address: str | bool | None = True):
        self.ray = connect(address)
        resources = self.ray.cluster_resources()
        cpus = resource_share(resources.get("CPU", 0.0), count)
        gpus = resource_share(resources.get("GPU", 0.0), count, cap=1.0) if gpu else 0.0
        if gpu and gpus == 0:
            raise ValueError("device: expected a Ray cluster with a GPU for a CUDA device, got none (use --device cpu)")
        if gpu:
            cpus = min(cpus, 1.0)  # a GPU island needs one core to launch its kernels
        if cpus == 0:
            raise ValueError(f"ray: expected CPUs in the cluster for {count} islands, got {resources.get('CPU', 0)}")
        host = self.ray.remote(_IslandHost).options(num_cpus=cpus, num_gpus=gpus, scheduling_strategy="SPREAD")
        self.actors = [host.remote(make_island) for _ in range(count)]
        log.info("%d island actors, %s CPUs and %s GPUs each", count, cpus, gpus)

    @property
    def count(self) -> int:
        return len(self.actors)

    def call(self, method: str, args: Sequence[tuple] | None = None) -> list:
        args = args if args is not None else [()] * self.count
        refs = [a.call.remote(method, *x) for a, x in zip(self.actors, args, strict=True)]
        try:
            return self.ray.get(refs)
        except self.ray.exceptions.RayActorError as exc:
            raise RuntimeError(
                f"an island's Ray worker died during {method}() ({exc}); the run directory keeps the last "
                "checkpoint: continue with crawlies evolve --resume --out DIR"
            ) from exc

    def close(self) -> None:
        for actor in self.actors:
            self.ray.kill(actor)
        self.actors = []

    def __enter__(self) -> RayIslands:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def make_evolve_island(cfg: EvolveConfig, spec: CreatureSpec, *, device: str, threads: int) -> Island:
    """An island of an evolve run: its own evaluator on ``device`` (``threads`` CPU shards) and a fresh GA."""
    from crawlies.kernels.loop_fitness import make_evaluator

    evaluator = make_evaluator(spec, cfg.task, options=cfg.sim, seconds=cfg.seconds, device=device, threads=threads)
    return _island(cfg, evaluator)


def _island(cfg: EvolveConfig, evaluator) -> Island:
    from crawlies.optim import make_optimizer
    from crawlies.optim.islands import Island
    from crawlies.optim.problem import ControllerProblem

    problem = ControllerProblem(evaluator, cfg.controller, opcodes=cfg.opcodes, trees=cfg.trees, cpg=cfg.cpg)
    return Island(problem, make_optimizer(cfg.optimizer, cfg.optimizer_config))


def island_pool(
    cfg: EvolveConfig, spec: CreatureSpec, problem: ControllerProblem, *, ray: str | bool | None = None
) -> LocalIslands | RayIslands:
    """The islands of an evolve run: in this process sharing ``problem``'s evaluator, or (``ray`` given)
    one Ray actor each, on a GPU when the run's device is CUDA.

    Both are context managers that release their islands.
    """
    from crawlies.optim.islands import LocalIslands

    if cfg.islands is None:
        raise ValueError("islands: expected an island configuration (count >= 2), got none")
    count = cfg.islands.count
    if ray is None or ray is False:
        return LocalIslands([_island(cfg, problem.evaluator) for _ in range(count)])
    gpu = problem.evaluator.device.startswith("cuda")
    return RayIslands(partial(make_evolve_island, cfg, spec), count, gpu=gpu, address=ray)
