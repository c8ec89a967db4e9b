"""A creature's motion set: walk, run, turn left, turn right and jump, evolved and exported together.

:func:`motion_set` evolves (or reuses the runs of) one run directory per motion under ``out/runs/``, then
writes what a game developer takes home: one ``.glb`` whose named animations are the clips (the looping
ones cut to one seamless cycle, as ``crawlies export --loop`` cuts them), one MP4 and one gait diagram per
clip, and ``summary.md`` with every clip's gait metrics against the natural-walk targets.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

#: Each motion's task: the natural-gait tasks keep the loop term, so their clips cycle seamlessly.
MOTION_TASKS: dict[str, dict[str, Any]] = {
    "walk": {"name": "natural-walk", "loop_weight": 40.0},
    "run": {"name": "run", "loop_weight": 40.0},
    "turn-left": {"name": "turn-left", "loop_weight": 40.0},
    "turn-right": {"name": "turn-right", "loop_weight": 40.0},
    "jump": {"name": "jump"},
}
MOTIONS = tuple(MOTION_TASKS)
#: Motions whose clip is one loop cycle (a jump is exported whole).
LOOPING = ("walk", "run", "turn-left", "turn-right")


@dataclass(frozen=True)
class MotionClipResult:
    """One motion's outcome: its run directory, fitness, and the files written for it."""

    motion: str
    run_dir: Path
    fitness: float
    video: Path
    diagram: Path | None
    gait: dict | None
    looped: bool
    loop_error: float | None


@dataclass(frozen=True)
class MotionSetResult:
    """The motion set's files: the ``.glb`` with every clip, the summary page and each clip's result."""

    glb: Path
    summary: Path
    clips: tuple[MotionClipResult, ...]


def default_optimizer(controller: str) -> str:
    """The optimizer natural gaits are evolved with by default: CMA-ES for a controller whose genome is a vector
    (``cpg``, ``gait``; see benchmarks/gait/cmaes), the GA for the others."""
    from crawlies.optim.problem import VECTOR_CONTROLLERS

    return "cmaes" if controller in VECTOR_CONTROLLERS else "ga"


#: How ``crawlies motions`` evolves natural gaits beyond the defaults, as config sections: CMA-ES restarts (IPOP)
#: a search whose best has not risen by 0.05 m in 30 generations. Without it CMA-ES settled on a shuffle on two
#: of quadruped-3d's three benchmark seeds (fitness −9.6 and −9.25 m; with it +2.0 and +2.9 m, slip 0.16 and
#: 0.12: benchmarks/gait/warp/README.md). The gait controller's stance warp stays an option (``[gait]
#: stance_warp``): it made hexapod-3d step but did not help quadruped-3d at this budget.
GAIT_SECTIONS = {"cmaes": {"stagnation": 30, "stagnation_tolerance": 0.05}}
#: Runs shorter than this get no restarts: a restarted search needs generations to converge again (the demo's 80
#: generations ended at −20.2 m with a restart after generation 36, against +0.9 m without).
RESTART_MIN_GENERATIONS = 200


def gait_sections(optimizer: str, generations: int) -> dict[str, dict[str, object]]:
    """The config sections ``crawlies motions`` evolves natural gaits with, for ``optimizer`` over ``generations``
    (``evolve(sections=...)``): those of :data:`GAIT_SECTIONS` that apply."""
    if generations < RESTART_MIN_GENERATIONS:
        return {}
    return {name: dict(table) for name, table in GAIT_SECTIONS.items() if name == optimizer}


def parse_motions(text: str | Sequence[str]) -> tuple[str, ...]:
    """``"walk,jump"`` (or a sequence) as motion names, checked; ``ValueError`` naming the allowed ones."""
    names = [m for m in (text.split(",") if isinstance(text, str) else text) if m]
    unknown = [m for m in names if m not in MOTION_TASKS]
    if unknown or not names or len(set(names)) != len(names):
        raise ValueError(f"motions: expected distinct names among {','.join(MOTIONS)}, got {','.join(names) or '-'}")
    return tuple(names)


def motion_set(
    creature: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    motions: Sequence[str] = MOTIONS,
    controller: str = "gait",
    optimizer: str | None = None,
    population: int | None = None,
    generations: int | None = None,
    seed: int = 0,
    seconds: float | None = None,
    device: str | None = None,
    size: tuple[int, int] = (640, 480),
    on_motion: Callable[[str, int, int], None] | None = None,
    callbacks: Sequence[Callable] = (),
) -> MotionSetResult:
    """Evolve (or reuse) one run per motion of ``creature`` into ``out/runs/<motion>`` and export the set.

    A run directory already there is resumed (so a finished one is only re-read, and an interrupted one
    continues); ``on_motion(name, index, count)`` is called as each motion starts. ``seconds`` is each
    evaluation's duration (default 10 s); the videos show the evaluated motion. ``optimizer`` defaults to
    :func:`default_optimizer` of the controller.

    Raises:
        ValueError: an unknown motion, or a creature the natural-gait tasks cannot score (no legs; 2D and
            asked to turn), named in one line before anything is evolved.
    """
    from crawlies.creatures.format import load_creature
    from crawlies.creatures.limbs import require_legs

    motions = parse_motions(motions)
    spec = load_creature(creature)
    if any(m != "jump" for m in motions):
        require_legs(spec, advice="crawlies motions evolves natural gaits; use crawlies evolve for this creature")
    if spec.dims == 2 and any(m.startswith("turn") for m in motions):
        raise ValueError(f"motions: creature {spec.name!r} is 2D and cannot turn; leave turn-left and turn-right "
                         "out (--motions walk,run,jump)")
    out = Path(out)
    optimizer = optimizer or default_optimizer(controller)
    results = []
    for k, motion in enumerate(motions):
        if on_motion is not None:
            on_motion(motion, k, len(motions))
        results.append(_motion(creature, out, motion, controller=controller, optimizer=optimizer, population=population,
                               generations=generations, seed=seed, seconds=seconds, device=device, size=size,
                               callbacks=callbacks))
    glb = _export(out, results)
    summary = _summary(out, spec.name, results, glb)
    return MotionSetResult(glb, summary, tuple(r[0] for r in results))


def _motion(creature, out: Path, motion: str, *, controller, optimizer, population, generations, seed, seconds, device,
            size, callbacks):
    """Evolve or resume one motion's run; replay it, cut its loop, render it, measure it."""
    from crawlies.commands.export import load_gait
    from crawlies.creatures.loop import find_loop
    from crawlies.evolve import evolve
    from crawlies.render import render_trajectory
    from crawlies.run_config import TOP_LEVEL_DEFAULTS

    run_dir = out / "runs" / motion
    if (run_dir / "config.toml").exists():
        result = evolve(out=run_dir, resume=True, generations=generations, device=device, callbacks=callbacks)
    else:
        result = evolve(creature, task=MOTION_TASKS[motion], controller=controller, optimizer=optimizer,
                        sections=gait_sections(optimizer, generations or TOP_LEVEL_DEFAULTS["generations"]),
                        population=population,
                        generations=generations, seed=seed, seconds=seconds, device=device, out=run_dir,
                        callbacks=callbacks)
    traj, period = load_gait(str(run_dir), device=device, loop=motion in LOOPING)
    window = None
    if motion in LOOPING:
        window = find_loop(traj, controller_period=period)
        if not window.periodic:
            log.warning("%s: no periodic window (%s): exporting the whole clip", motion, window.reason)
            window = None
    evaluated, diagram, report = _measure(out, motion, run_dir, device)
    video = render_trajectory(evaluated, out / f"{motion}.mp4", fps=30, size=size,
                              caption=f"{evaluated.creature.name}: {motion}")
    clip = MotionClipResult(motion, run_dir, result.fitness, video, diagram, report, window is not None,
                            None if window is None else window.loop_error)
    return clip, traj, window


def _measure(out: Path, motion: str, run_dir: Path, device: str | None):
    """(the evaluated motion's trajectory, its gait diagram, its gait report as a dict); no diagram and no
    report without feet on the ground."""
    from crawlies.commands.gait import plot_gait_diagram
    from crawlies.creatures.atomic import atomic_output
    from crawlies.creatures.gait import ANALYSIS_FPS
    from crawlies.replays import replay

    replayed = replay(run_dir / "best.json", device=device, record=True, fps=ANALYSIS_FPS)
    traj = replayed.recorded()
    try:
        report = replayed.gait_report()
    except ValueError as exc:  # no foot touches the ground: nothing to measure
        log.warning("%s: no gait to measure: %s", motion, exc)
        return traj, None, None
    path = out / f"{motion}-gait.png"
    with atomic_output(path) as tmp:
        plot_gait_diagram(report, tmp)
    return traj, path, report.to_dict()


def _export(out: Path, results) -> Path:
    """Every clip as a named animation of one ``.glb``."""
    from crawlies.render.gltf_export import MotionClip, build_motion_set, write_gltf

    clips = [MotionClip(clip.motion, traj, window) for clip, traj, window in results]
    gltf = build_motion_set(clips)  # checks that every clip has its creature
    return write_gltf(gltf, out / f"{gltf.scenes[0].name}-motions.glb")


def _summary(out: Path, name: str, results, glb: Path) -> Path:
    """summary.md (one row per clip) and summary.json (each clip's gait metrics)."""
    from crawlies.creatures.atomic import atomic_output

    def num(value, spec: str) -> str:
        return "–" if value is None else format(value, spec)

    lines = [f"# {name}: motion set", "", f"Animations in [{glb.name}]({glb.name}), one per row:", "",
             "| motion | fitness | body lengths | heading° | yaw° | slip | tilt° | foot down | gait | clip | video |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for clip, _, _ in results:
        g = clip.gait or {}
        cut = f"loop, error {100 * clip.loop_error:.2f} % BL" if clip.looped else "whole"
        lines.append(f"| {clip.motion} | {clip.fitness:.3f} | {num(g.get('body_lengths'), '.2f')} | "
                     f"{num(g.get('heading_error_deg'), '.0f')} | {num(g.get('net_yaw_deg'), '+.0f')} | "
                     f"{num(g.get('stance_slip'), '.2f')} | {num(g.get('tilt_mean_deg'), '.0f')} | "
                     f"{num(None if not g else 100 * g['foot_down_share'], '.0f')} % | {g.get('gait', '–')} | {cut} | "
                     f"[{clip.video.name}]({clip.video.name}) |")
    path = out / "summary.md"
    with atomic_output(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with atomic_output(out / "summary.json") as tmp:
        tmp.write_text(json.dumps([{"motion": c.motion, "fitness": c.fitness, "run_dir": str(c.run_dir),
                                    "looped": c.looped, "loop_error": c.loop_error, "gait": c.gait}
                                   for c, _, _ in results], indent=1), encoding="utf-8")
    return path
