"""Where one GA generation's time goes: the evaluation's phases (controller compile, fresh state, kernel,
read-back and scoring) per forward path and CUDA block size, the Evaluator's whole evaluate, and the
wall time per generation of a real ``crawlies.evolve`` run (breeding and checkpoints included).

    python scripts/diag_generation.py [--device cuda] [--populations 256,4096] [--creature quadruped-3d]

Every figure is the best of ``--repeats`` after a first, untimed call of the same size (a run compiles
the model for its batch size once). One line per measurement.
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _timed(fn, repeats: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def phases(spec, n: int, device: str, path: str, block_dim: int, repeats: int, seconds: float,
           split: bool = False) -> dict[str, float]:
    """Best wall time [s] of each phase of one evaluate of ``n`` random op-code genomes."""
    import warp as wp

    from crawlies.kernels.backends.contract import new_state
    from crawlies.kernels.control import compile_control
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.kernels.model import compile_model
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.physics import sim_params
    from crawlies.kernels.tasks import Task, score
    from crawlies.optim.genomes import OpcodeProgram

    rng = np.random.default_rng(0)
    progs = [OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws)) for _ in range(n)]
    task = Task("walk")
    options = task.sim_options(spec, SimOptions())
    params, steps = sim_params(options), options.steps_for(seconds)
    cm = compile_model([spec] * n, device)
    if path == "tiled":
        from crawlies.kernels.backends import tiled

        tm = tiled.prepare(cm, block_dim=block_dim, split=split)

        def run(control, state):
            return tiled.rollout(tm, control, params, state, steps)
    else:
        from crawlies.kernels.backends import unrolled

        um = unrolled.prepare(cm)

        def run(control, state):
            return unrolled.rollout(um, control, params, state, steps, block_dim=block_dim)

    evaluator = Evaluator(spec, task, seconds=seconds, device=device, threads=1)

    def readback(state):  # what Evaluator.evaluate does after the rollout
        return score(task, spec, *evaluator._accumulators(state, n))

    control = compile_control(cm, progs, seconds)
    run(control, new_state(cm))
    wp.synchronize_device(device)
    out = {}
    out["compile_control"], control = _timed(lambda: compile_control(cm, progs, seconds), repeats)
    out["new_state"], _ = _timed(lambda: new_state(cm), repeats)
    wp.synchronize_device(device)

    def kernel():
        st = new_state(cm)
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        run(control, st)
        wp.synchronize_device(device)
        return time.perf_counter() - t0, st

    out["kernel"] = min(kernel()[0] for _ in range(repeats))
    _, st = kernel()
    out["readback_score"], _ = _timed(lambda: readback(st), repeats)
    return out


def evaluator(spec, n: int, device: str, path: str, repeats: int, seconds: float) -> float:
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.kernels.tasks import Task
    from crawlies.optim.genomes import OpcodeProgram

    rng = np.random.default_rng(0)
    progs = [OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws)) for _ in range(n)]
    ev = Evaluator(spec, Task("walk"), seconds=seconds, device=device, path=path)
    ev.evaluate(progs[::-1])
    best = float("inf")
    for _ in range(repeats):
        ev.evaluate(progs)
        best = min(best, ev.last.seconds)
    return best


def run_generations(creature: str, n: int, device: str, generations: int, seconds: float,
                    controller: str = "opcodes", automatic_gc: bool = False,
                    checkpoint_seconds: float | None = None) -> list[float]:
    """Per-generation wall seconds of a real GA run (log.csv is cumulative); ``automatic_gc``: leave Python's
    cyclic collector running through the loop instead of the run's collection between generations;
    ``checkpoint_seconds``: the run's ``[run] checkpoint_seconds`` (``None``: a checkpoint every generation)."""
    import contextlib
    from unittest import mock

    import crawlies.optim.base as base
    from crawlies.evolve import evolve

    @contextlib.contextmanager
    def automatic():
        yield lambda iteration: None

    held = contextlib.nullcontext()
    policy = mock.patch.object(base, "collect_between_iterations", automatic) if automatic_gc else held
    with tempfile.TemporaryDirectory() as tmp, policy:
        config = None
        if checkpoint_seconds is not None:
            config = Path(tmp) / "config.toml"
            config.write_text(f"[run]\ncheckpoint_seconds = {float(checkpoint_seconds)!r}\n")
        evolve(creature, controller=controller, population=n, generations=generations, device=device,
               out=Path(tmp) / "run", seed=0, seconds=seconds, config=config)
        with open(Path(tmp) / "run" / "log.csv") as f:
            wall = [float(r["wall_seconds"]) for r in csv.DictReader(f)]
    return list(np.diff([0.0, *wall]))


def alternate(rounds: int, modes: tuple[bool, bool], run) -> dict[bool, list[float]]:
    """Per mode, the per-generation walls (generations 2 on) of ``run(mode)`` over ``rounds`` rounds in this
    process, the two modes' order swapped every round."""
    walls: dict[bool, list[float]] = {m: [] for m in modes}
    for r in range(rounds):
        for mode in modes if r % 2 == 0 else modes[::-1]:
            walls[mode] += run(mode)[2:]
    return walls


def modelled_kernel(seconds: float):
    """A model of a GPU host for the CPU: one evaluator thread, and each evaluation's wait for its rollouts
    (the evaluator's ``on_wait`` hook included) lasts until ``seconds`` after the wait began, sleeping (the GIL
    released) — as if a kernel of that length had just been launched. 0: no change."""
    import contextlib
    from unittest import mock

    from crawlies.kernels.evaluate import Evaluator

    if seconds <= 0:
        return contextlib.nullcontext()
    init = Evaluator.__init__

    def one_thread(self, *a, **k):
        init(self, *a, **{**k, "threads": 1})

    wait = Evaluator._wait

    def modelled_wait(self):
        launched = time.perf_counter()
        wait(self)  # the hook, then the (CPU: already finished) rollouts
        time.sleep(max(0.0, launched + seconds - time.perf_counter()))

    stack = contextlib.ExitStack()
    stack.enter_context(mock.patch.object(Evaluator, "__init__", one_thread))
    stack.enter_context(mock.patch.object(Evaluator, "_wait", modelled_wait))
    return stack


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--creature", default="quadruped-3d")
    parser.add_argument("--populations", default="256,4096")
    parser.add_argument("--block-dims", default="16,64", help="tiled-kernel block sizes to try")
    parser.add_argument("--split-block-dims", default="64,128", help="the same for the tiled kernel's split layout")
    parser.add_argument("--paths", default="tiled,unrolled", help="forward paths to time (the CPU: unrolled only)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--generations", type=int, default=5, help="length of the real GA run (0: skip)")
    parser.add_argument("--controller", default="opcodes",
                        help="controller of the real GA run: opcodes, trees or cpg (the phases time op-codes)")
    parser.add_argument("--checkpoint-seconds", type=float, metavar="S",
                        help="also time the real GA run with [run] checkpoint_seconds = S (checkpoints at most every "
                             "S seconds instead of every generation)")
    parser.add_argument("--writes-ab", type=int, default=0, metavar="ROUNDS",
                        help="also compare the real GA run with its run-directory writes deferred into the next "
                             "generation's kernel and done synchronously (crawlies.runs.WRITE_BEHIND; by default "
                             "deferred on a GPU only), alternating in this process for ROUNDS rounds (median "
                             "per-generation wall, generations 2 on)")
    parser.add_argument("--model-kernel-ms", type=float, default=0.0, metavar="MS",
                        help="CPU: model a GPU host in --writes-ab: one evaluator thread, and each evaluation's "
                             "wait for its rollouts lasts until MS ms after their launch, the GIL released (as a "
                             "GPU kernel of MS ms; use with --seconds 0.001)")
    parser.add_argument("--automatic-gc", action="store_true",
                        help="real GA run: leave Python's cyclic collector automatic (as before it was held)")
    parser.add_argument("--gc-ab", type=int, default=0, metavar="ROUNDS",
                        help="also compare the real GA run with the collector held and automatic, alternating in "
                             "this process for ROUNDS rounds (median per-generation wall, generations 2 on)")
    parser.add_argument("--lineinfo", action="store_true",
                        help="compile CUDA kernels with line information (wp.config.lineinfo), so a profiler such "
                             "as Nsight Compute maps its samples to source lines")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)

    import warp as wp

    import crawlies.kernels.backends.tiled as tiled
    import crawlies.runs as runs
    from crawlies.creatures.format import load_creature

    default_split, default_writes = tiled.SPLIT, runs.WRITE_BEHIND
    if args.lineinfo:
        wp.config.lineinfo = True
    if args.device.startswith("cuda") and not wp.is_cuda_available():
        print("diag_generation: no CUDA device", file=sys.stderr)
        return 2
    wp.init()
    spec = load_creature(args.creature)
    print(f"# {spec.name} on {args.device} ({wp.get_device(args.device).name}), warp {wp.config.version}", flush=True)
    for n in (int(x) for x in args.populations.split(",")):
        _print_phases(args, spec, n)
        _print_evaluates(args, spec, n)
        _print_evolve_runs(args, n)
        tiled.SPLIT = default_split
        if args.writes_ab:
            _print_writes_ab(args, n)
            runs.WRITE_BEHIND = default_writes
        if args.gc_ab:
            _print_gc_ab(args, n)
    return 0


def _gpu_paths(args: argparse.Namespace) -> tuple[bool, list[str]]:
    """(on a GPU, the ``--paths`` to time: the CPU has the unrolled path only)."""
    gpu = args.device.startswith("cuda")
    return gpu, args.paths.split(",") if gpu else ["unrolled"]


def _print_phases(args: argparse.Namespace, spec, n: int) -> None:
    """One line per forward path and block size: each phase of one evaluate of ``n`` worlds."""
    _, paths = _gpu_paths(args)
    tiled_on = "tiled" in paths
    configs = [("tiled", int(b), False) for b in args.block_dims.split(",") if b] if tiled_on else []
    configs += [("tiled", int(b), True) for b in args.split_block_dims.split(",") if b] if tiled_on else []
    configs += [("unrolled", 64, False)] if "unrolled" in paths else []
    for path, bd, split in configs:
        ph = phases(spec, n, args.device, path, bd, args.repeats, args.seconds, split)
        total = sum(ph.values())
        parts = "  ".join(f"{k} {v * 1e3:8.2f} ms" for k, v in ph.items())
        label = path + ("-split" if split else "")
        print(f"phases n={n:6d} {label:12s} bd={bd:3d}  {parts}  sum {total * 1e3:8.2f} ms", flush=True)


def _print_evaluates(args: argparse.Namespace, spec, n: int) -> None:
    """One line per Evaluator path (and, on a GPU, tiled layout): its whole evaluate of ``n`` worlds. Leaves
    ``tiled.SPLIT`` set; the caller restores it."""
    import crawlies.kernels.backends.tiled as tiled

    gpu, paths = _gpu_paths(args)
    layouts = (False, True) if gpu else (False,)
    for path in ("auto", *paths) if gpu else ("auto",):
        for split in (None, *layouts) if path != "unrolled" and gpu else (False,):
            tiled.SPLIT = split
            t = evaluator(spec, n, args.device, path, args.repeats, args.seconds)
            label = path + {None: " (auto layout)", True: " (tiled split)", False: ""}[split]
            print(f"evaluate n={n:6d} path={label:21s} {t * 1e3:8.2f} ms", flush=True)


def _print_evolve_runs(args: argparse.Namespace, n: int) -> None:
    """One line per tiled layout and checkpoint policy: the per-generation walls of a real GA run (none when
    ``--generations`` is 0). Leaves ``tiled.SPLIT`` set; the caller restores it."""
    import crawlies.kernels.backends.tiled as tiled

    gpu, _ = _gpu_paths(args)
    layouts = (False, True) if gpu else (False,)
    checkpoint_policies = [None] if args.checkpoint_seconds is None else [None, args.checkpoint_seconds]
    for split in layouts if args.generations else ():
        tiled.SPLIT = split
        for every in checkpoint_policies:
            per = run_generations(args.creature, n, args.device, args.generations, args.seconds,
                                  args.controller, args.automatic_gc, every)
            layout = f" tiled split={split!s:5s}" if gpu else ""
            policy = f" checkpoint_seconds={every:g}" if every is not None else ""
            print(f"evolve n={n:6d} {args.controller}{layout}{policy} per-generation wall [ms]: "
                  + " ".join(f"{x * 1e3:.1f}" for x in per), flush=True)


def _print_writes_ab(args: argparse.Namespace, n: int) -> None:
    """The real GA run with its run-directory writes deferred and synchronous, alternated (``--writes-ab``).
    Leaves ``runs.WRITE_BEHIND`` set; the caller restores it."""
    import crawlies.runs as runs

    def writes(deferred: bool) -> list[float]:
        runs.WRITE_BEHIND = deferred
        return run_generations(args.creature, n, args.device, args.generations, args.seconds, args.controller)

    with modelled_kernel(args.model_kernel_ms / 1e3):
        by_mode = alternate(args.writes_ab, (True, False), writes)
    model = f" (modelled {args.model_kernel_ms:g} ms kernel)" if args.model_kernel_ms else ""
    print(f"writes n={n:6d} {args.controller}{model} median per-generation wall over {len(by_mode[True])} "
          f"generations: deferred {np.median(by_mode[True]) * 1e3:.1f} ms, "
          f"synchronous {np.median(by_mode[False]) * 1e3:.1f} ms", flush=True)


def _print_gc_ab(args: argparse.Namespace, n: int) -> None:
    """The real GA run with the cyclic collector held and automatic, alternated (``--gc-ab``)."""
    walls = alternate(args.gc_ab, (False, True), lambda automatic_gc: run_generations(
        args.creature, n, args.device, args.generations, args.seconds, args.controller, automatic_gc))
    print(f"gc n={n:6d} {args.controller} median per-generation wall over {len(walls[False])} generations: "
          f"held {np.median(walls[False]) * 1e3:.1f} ms, automatic {np.median(walls[True]) * 1e3:.1f} ms",
          flush=True)


if __name__ == "__main__":
    sys.exit(main())
