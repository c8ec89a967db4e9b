"""How far do hand-designed periodic gaits take a limbless 3D creature (snake-3d, starfish-3d)?

A diagnostic for the op-code benchmark: when evolved controllers fall short of a target on such a body, is
that the optimizer or the body? This script scores a grid of gaits written by hand as periodic (CPG)
controllers, all in one batched evaluation of the walk task, and prints the best. Every section of the body
has three rail muscles (two on the ground, one on top): the two ground rails sweep in antiphase (sideways
bending), the top rail lifts with a lag behind the sweep; sweep, lift and lag together give lateral
undulation, vertical waves and sidewinding on a chain, rowing strokes on the arms of a radial body.

- chain (snake-3d): the phase advances by a fixed step per cell (0.5-2 waves along the body, either way);
- radial (starfish-3d): the phase advances with each arm's angle around the hub (m = -2 ... 2 turns per
  revolution); "mirror" flips the arms on the -z side so the stroke is symmetric about the walk axis.

    python scripts/probe_wave_gaits.py                          # snake-3d, walk, CPU
    python scripts/probe_wave_gaits.py --creature starfish-3d --top 20

The body plan is read from the muscles: the chain builder's rails (muscle 3k + r joining node 3k + r to
3k + r + 3), or consecutive rail triples grouped into arms by their angle around the hub; anything else is
a one-line error.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from dataclasses import dataclass

import numpy as np

import crawlies
from crawlies.optim.genomes import CpgProgram

FREQUENCIES = (0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0)  # [Hz]; the CPG controller's default range is 0.5-3
PHASE_PER_CELL = tuple(np.pi / 5 * k for k in (-2.0, -1.0, -0.5, 0.5, 1.0, 2.0))  # chain waves [rad per cell]
TURNS = (-2, -1, 0, 1, 2)  # radial waves [turns of phase per revolution around the hub]
LAGS = tuple(np.pi / 2 * k for k in range(4))  # the lift's lag behind the sweep [rad]
SWEEP_AMPLITUDES = (0.5, 1.0)
LIFT_AMPLITUDES = (0.0, 0.5, 1.0)


@dataclass(frozen=True)
class BodyPlan:
    """The rail triples of a limbless 3D body: ``position[j]`` of triple j (muscles 3j, 3j + 1, 3j + 2) is
    its arm's angle around the hub [rad] for a radial body, its cell index for a chain."""

    kind: str  # "chain" or "radial"
    position: tuple[float, ...]

    @property
    def triples(self) -> int:
        return len(self.position)


def body_plan(spec) -> BodyPlan:
    """The creature's :class:`BodyPlan`; ``ValueError`` when its muscles are neither chain rails nor arms."""
    if spec.dims != 3 or len(spec.muscles) % 3 or spec.claws or not spec.muscles:
        raise ValueError(f"{spec.name}: expected a 3D chain or radial creature (three rail muscles per section, "
                         "no claws)")
    triples = len(spec.muscles) // 3
    if all((m.a, m.b) == (k, k + 3) for k, m in enumerate(spec.muscles)):
        return BodyPlan("chain", tuple(float(k) for k in range(triples)))
    nodes = np.array([n.position for n in spec.nodes])
    mid = np.array([(nodes[m.a] + nodes[m.b]) / 2 for m in spec.muscles]).reshape(triples, 3, 3).mean(axis=1)
    angle = np.arctan2(mid[:, 2], mid[:, 0])
    arms = [[0]]
    for j in range(1, triples):  # consecutive triples within 20 degrees of each other form one arm
        if abs(np.angle(np.exp(1j * (angle[j] - angle[arms[-1][0]])))) < np.radians(20):
            arms[-1].append(j)
        else:
            arms.append([j])
    if len(arms) < 3 or len({len(a) for a in arms}) != 1:
        raise ValueError(f"{spec.name}: expected a 3D chain (rail k joining nodes k and k + 3) or radial body "
                         f"(equal arms of rail triples), found {len(arms)} groups of triples")
    return BodyPlan("radial", tuple(float(angle[arm[0]]) for arm in arms for _ in arm))


def grid(plan: BodyPlan, frequencies) -> list[tuple]:
    """(frequency, wave, mode, lag, sweep, lift) of every gait tried on ``plan``."""
    waves, modes = (PHASE_PER_CELL, ("travel",)) if plan.kind == "chain" else (TURNS, ("uniform", "mirror"))
    return list(itertools.product(frequencies, waves, modes, LAGS, SWEEP_AMPLITUDES, LIFT_AMPLITUDES))


def gait(plan: BodyPlan, frequency: float, wave: float, mode: str, lag: float, sweep: float,
         lift: float) -> CpgProgram:
    """The two ground rails of each section sweep in antiphase at the section's phase; the top one lifts ``lag``
    behind. The phase is ``wave`` × cell index (chain) or ``wave`` × arm angle (radial, + pi on the -z side
    when ``mode`` is "mirror")."""
    amplitude, phase = [], []
    for x in plan.position:
        theta = wave * x
        if mode == "mirror" and np.sin(x) < -1e-9:  # an arm on the walk axis (x, z = 0) is not mirrored
            theta += np.pi
        amplitude += [sweep, sweep, lift]
        phase += [theta, theta + np.pi, theta + lag]
    n = 3 * plan.triples
    return CpgProgram((frequency,) * n, tuple(amplitude), tuple(float(p) for p in phase), (0.0,) * n)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--creature", default="snake-3d", help="built-in name or file (default snake-3d)")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or auto (default cpu)")
    parser.add_argument("--seconds", type=float, default=10.0, help="evaluation length [s] (default 10)")
    parser.add_argument("--top", type=int, default=10, help="rows to print (default 10)")
    parser.add_argument("--frequencies", type=lambda v: tuple(float(x) for x in v.split(",")), default=FREQUENCIES,
                        help="comma-separated gait frequencies [Hz] (default %(default)s)")
    args = parser.parse_args(argv)
    try:
        spec = crawlies.load_creature(args.creature)
        plan = body_plan(spec)
    except (KeyError, ValueError, OSError) as e:
        print(f"probe_wave_gaits: {e}", file=sys.stderr)
        return 2
    if not args.frequencies or min(args.frequencies) <= 0 or args.top < 1 or args.seconds <= 0:
        print("probe_wave_gaits: expected positive --frequencies, --seconds and --top", file=sys.stderr)
        return 2
    gaits = grid(plan, args.frequencies)
    programs = [gait(plan, *g) for g in gaits]
    ev = crawlies.Evaluator(spec, crawlies.Task("walk"), device=args.device, seconds=args.seconds)
    t0 = time.perf_counter()
    score = ev.evaluate(programs)
    wall = time.perf_counter() - t0
    print(f"{spec.name} ({plan.kind}): {len(programs)} hand-designed gaits, walk {args.seconds:g} s, "
          f"device {args.device}, {wall:.1f} s")
    wave = "phase per cell [rad]" if plan.kind == "chain" else "turns per revolution"
    print(f"| frequency [Hz] | {wave} | mode | lift lag [rad] | sweep | lift | walk [m] | body lengths |")
    print("|---:|---:|---|---:|---:|---:|---:|---:|")
    for i in np.argsort(-score.fitness, kind="stable")[: args.top]:
        f, w, mode, lag, sweep, lift = gaits[i]
        print(f"| {f:g} | {w:+.3f} | {mode} | {lag:.3f} | {sweep:g} | {lift:g} | {score.fitness[i]:.3f} "
              f"| {score.body_lengths[i]:.2f} |")
    print(f"median walk {np.median(score.fitness):.3f} m, failed worlds {int(np.sum(score.failed))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
