"""Differentiable rollouts: timing, memory, gradient norms, which refinement improves the true 10 s fitness,
and whether the hybrid reaches the GA's final fitness sooner.

    python scripts/bench_diff.py --parts timing,memory        # backward vs forward time; peak RSS, 256 x 10 s
    python scripts/bench_diff.py --parts norms                 # |gradient| vs horizon, smoothing, windows
    python scripts/bench_diff.py --parts refine                # refinement strategies vs a random-direction control
    python scripts/bench_diff.py --parts hybrid --seeds 3      # hybrid vs GA, rollouts to the GA's final fitness
    python scripts/bench_diff.py --smoke --out /tmp/diff.md    # seconds-long sanity run (used by the tests)

Every fitness quoted is the true one: the fused forward kernel over the full horizon (``Evaluator``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np

PARTS = ("timing", "memory", "norms", "refine", "hybrid")


# -- helpers -------------------------------------------------------------------------------------------
def _programs(spec, kind: str, count: int, seed: int):
    from crawlies.optim.genomes import CpgConfig, CpgProgram, OpcodeProgram

    rng = np.random.default_rng(seed)
    if kind == "cpg":
        dim = CpgConfig().dimension(spec.channel_count)
        return [CpgProgram.from_vector(rng.random(dim), spec.channel_count) for _ in range(count)]
    return [OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws)) for _ in range(count)]


def _best(f) -> float:
    return float(np.max(f))


def _best_time(fn, repeats: int) -> float:
    """Shortest wall time [s] of ``repeats`` calls (the machine's noise only ever adds)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


# -- timing --------------------------------------------------------------------------------------------
def bench_timing(creature: str, worlds: list[int], seconds: list[float], device: str, kind: str) -> list[dict]:
    """Best wall times [s], per (worlds, seconds), in one process: the forward ``Evaluator`` (1 CPU thread; the
    tiled kernel on CUDA), the diff path's forward pass (1 thread), and a full gradient (forward with checkpoints
    + recomputation + adjoints) with the hand-written adjoints (``replay``) launched kernel by kernel and
    replaying captured graphs, with Warp's generated adjoints (``replay-generated``), all on 1 CPU thread, and
    the default settings on every core (``threads=None``). ``gradient`` is the device's default (graphs on CUDA,
    launches on the CPU); ``first_call`` is that simulator's first rollout + gradient of the batch size
    (buffers, recorded launches and, with graphs, their capture), which the timed calls then reuse."""
    from crawlies.creatures.library import builtin_creature
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.kernels.gradient.simulator import DiffSimulator, GradientSettings
    from crawlies.kernels.tasks import Task

    spec = builtin_creature(creature)
    rows = []
    for secs in seconds:
        ev = Evaluator(spec, Task("walk"), seconds=secs, device=device, threads=1)
        settings = GradientSettings(temperature=0.02 if kind == "opcodes" else 0.0)

        def sim(secs=secs, settings=settings, **kw):
            return DiffSimulator(spec, Task("walk"), seconds=secs, device=device, settings=settings, **kw)

        default, everywhere = sim(threads=1), sim()
        variants = {"gradient_launches": sim(threads=1, graphs=False), "gradient_graphs": sim(threads=1, graphs=True),
                    "gradient_generated": sim(threads=1, engine="replay-generated"), "gradient_all_cores": everywhere}
        for n in worlds:
            progs = _programs(spec, kind, n, 0)
            ev.evaluate(progs)
            t_fused = _best_time(lambda p=progs, e=ev: e.evaluate(p), 3)
            big = n * secs > 100
            t0 = time.perf_counter()
            default.rollout(progs), default.gradient(progs)
            row = {"controller": kind, "worlds": n, "seconds": secs, "fused": t_fused,
                   "first_call": time.perf_counter() - t0, "segment_steps": default.segment_steps(n)}
            row["diff_forward"] = _best_time(lambda p=progs, d=default: d.rollout(p), 1 if big else 3)
            row["gradient"] = _best_time(lambda p=progs, d=default: d.gradient(p), 1 if big else 2)
            for name, d in variants.items():
                d.gradient(progs)
                row[name] = _best_time(lambda p=progs, d=d: d.gradient(p), 1 if big else 2)
            row["load"] = os.getloadavg()[0]
            rows.append(row)
            t_diff, t_grad = row["diff_forward"], row["gradient"]
            print(f"timing {creature} {kind} {n:>4} x {secs:>4} s: fused {t_fused:.3f} s, diff forward {t_diff:.3f} s, "
                  f"gradient {t_grad:.3f} s (" + ", ".join(f"{k[9:]} {row[k]:.3f} s" for k in variants)
                  + f", first call {row['first_call']:.3f} s); backward {(t_grad - t_diff) / t_diff:.2f}x diff "
                  f"forward, {(t_grad - t_diff) / t_fused:.1f}x fused; load {row['load']:.2f}", flush=True)
    return rows


# -- memory --------------------------------------------------------------------------------------------
def _memory_child(creature: str, worlds: int, seconds: float, checkpoint_steps: int | None, device: str) -> dict:
    """Run in a fresh process: peak RSS of one gradient of ``worlds`` x ``seconds``."""
    from crawlies.creatures.library import builtin_creature
    from crawlies.kernels.gradient.simulator import DiffSimulator, GradientSettings
    from crawlies.kernels.tasks import Task

    spec = builtin_creature(creature)
    progs = _programs(spec, "cpg", worlds, 0)
    DiffSimulator(spec, Task("walk"), seconds=0.01, device=device).gradient(progs[:1])  # compile, load modules
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    sim = DiffSimulator(spec, Task("walk"), seconds=seconds, device=device,
                        settings=GradientSettings(checkpoint_steps=checkpoint_steps))
    t0 = time.perf_counter()
    sim.gradient(progs)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"worlds": worlds, "seconds": seconds, "segment_steps": sim.segment_steps(worlds),
            "baseline_mib": base / 1024, "peak_mib": peak / 1024, "delta_mib": (peak - base) / 1024,
            "wall": time.perf_counter() - t0}


def bench_memory(creature: str, worlds: int, seconds: float, device: str, *, full: bool) -> list[dict]:
    rows = []
    for steps in (None, *((round(seconds * 1000),) if full else ())):
        cmd = [sys.executable, __file__, "--memory-child",
               json.dumps([creature, worlds, seconds, steps, device])]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1]
        row = json.loads(out)
        row["checkpointed"] = row["segment_steps"] < round(seconds * 1000)
        rows.append(row)
        print(f"memory {creature} {worlds} x {seconds} s, segments of {row['segment_steps']} steps: "
              f"peak RSS +{row['delta_mib']:.0f} MiB ({row['wall']:.1f} s)", flush=True)
    return rows


# -- gradient norms ------------------------------------------------------------------------------------
def bench_norms(creature: str, horizons: list[float], device: str, count: int) -> list[dict]:
    """Median |d fitness / d genome| over ``count`` random genomes per horizon, controller and setting."""
    from crawlies.creatures.library import builtin_creature
    from crawlies.kernels.gradient.simulator import DiffSimulator, GradientSettings
    from crawlies.kernels.tasks import Task

    spec = builtin_creature(creature)
    variants = {
        "exact": GradientSettings(temperature=0.02),
        "exact, smooth contact 3 mm": GradientSettings(temperature=0.02, contact_smoothing=3e-3),
        "window 0.2 s": GradientSettings(temperature=0.02, window_seconds=0.2),
    }
    rows = []
    for kind in ("cpg", "opcodes"):
        progs = _programs(spec, kind, count, 1)
        for name, settings in variants.items():
            for h in horizons:
                sim = DiffSimulator(spec, Task("walk"), seconds=h, device=device,
                                    settings=replace(settings, window_seconds=None if settings.window_seconds is None
                                                     else min(settings.window_seconds, h)))
                res = sim.gradient(progs)
                norms = [np.linalg.norm(g) for g, ok in zip(res.gradients, res.valid, strict=True) if ok]
                rows.append({"controller": kind, "variant": name, "horizon": h,
                             "median_norm": float(np.median(norms)) if norms else float("nan"),
                             "max_norm": float(np.max(norms)) if norms else float("nan"), "valid": len(norms)})
                print(f"norms {kind:8} {name:28} {h:5.1f} s: median |g| {rows[-1]['median_norm']:.3g} "
                      f"(max {rows[-1]['max_norm']:.3g})", flush=True)
    return rows


# -- refinement strategies -----------------------------------------------------------------------------
def _elites(ev, kind: str, count: int, seed: int, population: int, generations: int):
    """The ``count`` best distinct genomes of a short GA run (realistic refinement starts)."""
    from crawlies.optim import ControllerProblem, GAConfig, GeneticAlgorithm, run

    problem = ControllerProblem(ev, kind)
    ga = GeneticAlgorithm(GAConfig(population=population, generations=generations))
    run(problem, ga, seed=seed)
    order = np.argsort(-ga.fitness, kind="stable")[:count]
    return [ga.population[int(i)] for i in order], ga.fitness[order]


class _RandomDirections:
    """Control: the same step rule fed random unit directions instead of gradients (no backward pass)."""

    def __init__(self, problem, seed: int) -> None:
        self.problem, self.rng = problem, np.random.default_rng(seed)

    def __getattr__(self, name):
        return getattr(self.problem, name)

    def evaluate(self, x):
        return self.problem.evaluate(x)

    def gradient(self, x, rows=None):
        return self.rng.normal(size=np.shape(x))

    @property
    def rollouts(self):
        return self.problem.rollouts


def _refine_once(problem, starts, steps: int, lr: float, method: str = "adam", normalize: bool = True):
    from crawlies.optim.gradient import GradientConfig, GradientOptimizer

    config = GradientConfig(starts=starts, iterations=steps, learning_rate=lr, method=method, normalize=normalize,
                            min_learning_rate=0.0)
    opt = GradientOptimizer(config)
    real = problem.problem if isinstance(problem, _RandomDirections) else problem
    opt.setup(real, seed=0)
    x = opt.ask()
    f0 = real.evaluate(x)
    opt.tell(x, f0, grad=problem.gradient(x))
    accepted = 0
    for _ in range(steps):
        x = opt.ask()
        f = real.evaluate(x)
        need = opt.rule.accepts(f)
        accepted += int(need.sum())
        g = np.zeros_like(x)
        if need.any():
            g[need] = problem.gradient(x[need], rows=np.flatnonzero(need))
        opt.tell(x, f, grad=g)
    return f0, opt.rule.best_f.copy(), accepted


def bench_refine(creatures: list[str], kinds: list[str], device: str, *, seconds: float, starts: int, steps: int,
                 ga: tuple[int, int], seed: int) -> list[dict]:
    from crawlies.creatures.library import builtin_creature
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.kernels.gradient.simulator import GradientSettings
    from crawlies.kernels.tasks import Task
    from crawlies.optim.parameter_problem import CpgParameterProblem, OpcodeParameterProblem

    strategies = {
        "exact, raw ascent": (GradientSettings(), {"method": "ascent", "normalize": False, "lr": 0.05}),
        "exact, normalised": (GradientSettings(), {}),
        "window 0.05 s": (GradientSettings(window_seconds=0.05), {}),
        "window 0.2 s": (GradientSettings(window_seconds=0.2), {}),
        "window 1 s": (GradientSettings(window_seconds=1.0), {}),
        "window 0.2 s + contact 3 mm": (GradientSettings(window_seconds=0.2, contact_smoothing=3e-3), {}),
        "exact + contact 3 mm": (GradientSettings(contact_smoothing=3e-3), {}),
        "random directions (control)": (GradientSettings(window_seconds=0.2), {"random": True}),
    }
    rows = []
    for creature in creatures:
        spec = builtin_creature(creature)
        ev = Evaluator(spec, Task("walk"), seconds=seconds, device=device)
        for kind in kinds:
            elites, _ = _elites(ev, kind, starts, seed, *ga)
            for name, (settings, opts) in strategies.items():
                for tau in ((0.01, 0.05) if kind == "opcodes" and name == "window 0.2 s" else (0.02,)):
                    s = replace(settings, temperature=tau if kind == "opcodes" else 0.0)
                    if kind == "opcodes":
                        problem = OpcodeParameterProblem(ev, elites, settings=s)
                    else:
                        problem = CpgParameterProblem(ev, settings=s, initial=np.stack(elites))
                    target = _RandomDirections(problem, seed) if opts.get("random") else problem
                    t0 = time.perf_counter()
                    f0, f1, accepted = _refine_once(target, starts, steps, opts.get("lr", 0.05),
                                                    opts.get("method", "adam"), opts.get("normalize", True))
                    label = name + (f", τ {tau} s" if kind == "opcodes" and name == "window 0.2 s" else "")
                    gain = f1 - f0
                    rows.append({"creature": creature, "controller": kind, "strategy": label,
                                 "start_best": _best(f0), "end_best": _best(f1), "mean_gain": float(np.mean(gain)),
                                 "improved": int(np.sum(gain > 0)), "starts": starts, "accepted": accepted,
                                 "rollouts": problem.rollouts, "wall": time.perf_counter() - t0})
                    r = rows[-1]
                    print(f"refine {creature} {kind:7} {label:32} best {r['start_best']:.4f} -> {r['end_best']:.4f}  "
                          f"mean gain {r['mean_gain']:+.4f}  improved {r['improved']}/{starts}  "
                          f"accepted {accepted}/{starts * steps}  rollouts {r['rollouts']}  ({r['wall']:.0f} s)",
                          flush=True)
    return rows


# -- hybrid vs GA --------------------------------------------------------------------------------------
def bench_hybrid(creatures: list[str], device: str, *, seconds: float, population: int, generations: int,
                 seeds: int, hybrid_kwargs: dict) -> list[dict]:
    from crawlies.creatures.library import builtin_creature
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.kernels.gradient.simulator import GradientSettings
    from crawlies.kernels.tasks import Task
    from crawlies.optim import ControllerProblem, GAConfig, GeneticAlgorithm, HybridConfig, HybridOptimizer, run

    rows = []
    ga_config = GAConfig(population=population, generations=generations)
    for creature in creatures:
        ev = Evaluator(builtin_creature(creature), Task("walk"), seconds=seconds, device=device)
        for seed in range(seeds):
            t0 = time.perf_counter()
            ga = run(ControllerProblem(ev, "opcodes"), GeneticAlgorithm(ga_config), seed=seed)
            t_ga = time.perf_counter() - t0
            config = HybridConfig(ga=ga_config, gradient=GradientSettings(**hybrid_kwargs.get("gradient", {})),
                                  **{k: v for k, v in hybrid_kwargs.items() if k != "gradient"})
            opt = HybridOptimizer(config)
            t0 = time.perf_counter()
            hy = run(ControllerProblem(ev, "opcodes"), opt, seed=seed, budget_rollouts=ga.rollouts)
            t_hy = time.perf_counter() - t0
            reach = next((r.rollouts for r in hy.trace if r.best >= ga.best_fitness), None)
            ga_at_quarter = max((r.best for r in ga.trace if r.rollouts <= ga.rollouts // 4), default=float("nan"))
            hy_at_quarter = max((r.best for r in hy.trace if r.rollouts <= ga.rollouts // 4), default=float("nan"))
            rows.append({"creature": creature, "seed": seed, "ga_best": ga.best_fitness, "ga_rollouts": ga.rollouts,
                         "hybrid_best": hy.best_fitness, "hybrid_rollouts": hy.rollouts,
                         "rollouts_to_ga_best": reach, "ga_at_25pct": ga_at_quarter, "hybrid_at_25pct": hy_at_quarter,
                         "refinements": opt.refinements, "improved": opt.improved, "ga_wall": t_ga,
                         "hybrid_wall": t_hy})
            frac = "never" if reach is None else f"{reach / ga.rollouts:.0%}"
            print(f"hybrid {creature} seed {seed}: GA {ga.best_fitness:.4f} in {ga.rollouts}; hybrid "
                  f"{hy.best_fitness:.4f}; reaches GA's final at {frac} of its rollouts; at 25 %: GA "
                  f"{ga_at_quarter:.4f} vs hybrid {hy_at_quarter:.4f} ({t_ga:.0f} s / {t_hy:.0f} s)", flush=True)
    return rows


# -- report --------------------------------------------------------------------------------------------
def _table(rows: list[dict], columns: list[str]) -> str:
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return "—" if v is None else str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(fmt(r.get(c)) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def write_report(path: str, results: dict, args) -> None:
    head = (f"\n## {datetime.date.today()} — `{' '.join(sys.argv[1:])}`\n\n"
            f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, device {args.device}\n")
    parts = [head]
    cols = {
        "timing": ["controller", "worlds", "seconds", "segment_steps", "fused", "diff_forward", "gradient",
                   "gradient_launches", "gradient_graphs", "gradient_generated", "gradient_all_cores", "first_call",
                   "load"],
        "memory": ["worlds", "seconds", "segment_steps", "checkpointed", "delta_mib", "wall"],
        "norms": ["controller", "variant", "horizon", "median_norm", "max_norm", "valid"],
        "refine": ["creature", "controller", "strategy", "start_best", "end_best", "mean_gain", "improved", "accepted",
                   "rollouts"],
        "hybrid": ["creature", "seed", "ga_best", "ga_rollouts", "hybrid_best", "rollouts_to_ga_best", "ga_at_25pct",
                   "hybrid_at_25pct", "refinements", "improved"],
    }
    for part, rows in results.items():
        if part == "timing":
            for r in rows:
                backward, generated = r["gradient"] - r["diff_forward"], r["gradient_generated"] - r["diff_forward"]
                r["backward / diff forward"] = backward / r["diff_forward"]
                r["generated backward / diff forward"] = generated / r["diff_forward"]
                r["backward / fused"] = backward / r["fused"]
            parts.append(f"### {part} (wall seconds; backward = gradient − diff forward; load = 1-min load average)\n\n"
                         + _table(rows, [*cols[part], "backward / diff forward", "generated backward / diff forward",
                                         "backward / fused"]) + "\n")
        else:
            parts.append(f"### {part}\n\n" + _table(rows, cols[part]) + "\n")
    with open(path, "a", encoding="utf-8") as f:
        f.write("\n".join(parts))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--memory-child"]:
        print(json.dumps(_memory_child(*json.loads(argv[1]))))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--parts", default="timing,memory,norms,refine,hybrid", help=f"comma-separated of {PARTS}")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--creature", default="quadruped-2d", help="timing / memory / norms creature")
    parser.add_argument("--creatures", default="worm-2d,quadruped-2d,biped-2d", help="refine / hybrid creatures")
    parser.add_argument("--seconds", type=float, default=10.0, help="horizon of refine / hybrid / memory [s]")
    parser.add_argument("--seeds", type=int, default=2, help="hybrid: seeds per creature")
    parser.add_argument("--full-memory", action="store_true", help="memory: also the non-checkpointed run")
    parser.add_argument("--refine-every", type=int, default=5, help="hybrid: refine after every K generations")
    parser.add_argument("--refine-count", type=int, default=4, help="hybrid: elites refined each time")
    parser.add_argument("--refine-steps", type=int, default=5, help="hybrid: gradient steps per refinement")
    parser.add_argument("--window", type=float, default=1.0, help="hybrid: truncation window [s] (0: exact)")
    parser.add_argument("--smoke", action="store_true", help="tiny sizes, for tests")
    parser.add_argument("--out", default=None, help="append Markdown tables to this file")
    args = parser.parse_args(argv)
    from crawlies.kernels.simulate import resolve_device

    args.device = resolve_device(args.device)
    parts = [p for p in args.parts.split(",") if p]
    unknown = set(parts) - set(PARTS)
    if unknown:
        parser.error(f"--parts: unknown {sorted(unknown)}; expected some of {PARTS}")
    smoke = args.smoke
    creatures = ["biped-2d"] if smoke else args.creatures.split(",")
    secs = 0.1 if smoke else args.seconds
    results = {}
    if "timing" in parts:
        results["timing"] = []
        for kind in ("cpg", "opcodes"):
            results["timing"] += bench_timing(args.creature, [2] if smoke else [1, 16, 256], [0.05] if smoke else
                                              [1.0, 10.0], args.device, kind)
    if "memory" in parts:
        results["memory"] = bench_memory(args.creature, 4 if smoke else 256, 0.05 if smoke else args.seconds,
                                         args.device, full=args.full_memory or smoke)
    if "norms" in parts:
        results["norms"] = bench_norms(args.creature, [0.05] if smoke else [0.1, 0.3, 1.0, 3.0, 10.0], args.device,
                                       2 if smoke else 8)
    if "refine" in parts:
        results["refine"] = bench_refine(creatures, ["opcodes", "cpg"], args.device, seconds=secs,
                                         starts=2 if smoke else 8, steps=1 if smoke else 12,
                                         ga=(4, 1) if smoke else (32, 5), seed=0)
    if "hybrid" in parts:
        window = 0.05 if smoke else (args.window or None)
        kwargs = {"refine_every": 2 if smoke else args.refine_every, "refine_count": 2 if smoke else args.refine_count,
                  "refine_steps": 1 if smoke else args.refine_steps,
                  "gradient": {"temperature": 0.02, "window_seconds": window}}
        results["hybrid"] = bench_hybrid(creatures, args.device, seconds=secs, population=4 if smoke else 64,
                                         generations=2 if smoke else 30, seeds=1 if smoke else args.seeds,
                                         hybrid_kwargs=kwargs)
    if args.out:
        write_report(args.out, results, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
