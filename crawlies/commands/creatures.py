"""``crawlies creatures list | show NAME | validate FILE``."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("creatures", help="list, inspect and validate creatures",
                       description="List the built-in creatures, show one, or validate a creature file.")
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    actions.add_parser("list", help="list built-in creatures").set_defaults(func=_list)
    show = actions.add_parser("show", help="print a creature's elements and sizes")
    show.add_argument("name", help="built-in name or creature file (.toml/.json)")
    show.set_defaults(func=_show)
    val = actions.add_parser(
        "validate", help="validate a creature file; exit 0 when valid and stable at the time step",
        description="Check a creature file's format and elements, estimate whether the explicit time step "
                    "keeps it stable (a linear-stability estimate at rest, every node on the ground and every "
                    "claw gripping), and check that its rest pose is near rest. Exit 0 when all hold; 1 when the "
                    "file is valid but the step too large, the estimate cannot be trusted (a value or setting the "
                    "float32 simulation cannot hold), or the rest pose far from rest (it would fail at once); 2 "
                    "when the file is invalid.")
    val.add_argument("file", help="creature file (.toml/.json)")
    val.add_argument("--dt", type=float, default=None, metavar="S",
                     help="time step to check [s] (default: the simulator's, 0.001)")
    val.set_defaults(func=_validate)


def _list(args) -> int:
    from crawlies.creatures.format import list_creatures, load_creature

    entries = list_creatures()
    width = max(len(e.name) for e in entries)
    print(f"{'name':<{width}}  dims  nodes  springs  muscles  claws  description")
    for e in entries:
        s = load_creature(e.name)
        print(f"{e.name:<{width}}  {s.dims:>4}  {s.node_count:>5}  {s.spring_count:>7}  {len(s.muscles):>7}  "
              f"{len(s.claws):>5}  {e.description}")
    return 0


def describe(spec) -> str:
    """A short human-readable summary of a spec, with its stable time step (and a rest pose far from rest)."""
    from crawlies.kernels.stability import rest_pose_problem, step_stability

    rest = spec.rest_positions
    size = rest.max(axis=0) - rest.min(axis=0)
    lines = [
        f"{spec.name} ({spec.dims}D): {spec.description}",
        f"  nodes {spec.node_count}, bones {len(spec.bones)}, muscles {len(spec.muscles)}, "
        f"angular springs {len(spec.angular_springs)} ({sum(a.actuated for a in spec.angular_springs)} actuated), "
        f"claws {len(spec.claws)}",
        f"  controller channels {spec.channel_count} (actuators {spec.actuator_count}, claws {len(spec.claws)})",
        f"  mass {spec.total_mass:.3g} kg, size {size[0]:.3g} × {size[1]:.3g} × {size[2]:.3g} m, "
        f"body length {spec.body_length:.3g} m",
    ]
    for kind, unit, caps, total in (
        ("muscle force", "N", [m.max_force for m in spec.muscles], len(spec.muscles)),
        ("angular torque", "N m", [a.max_torque for a in spec.angular_springs], len(spec.angular_springs)),
    ):
        finite = [c for c in caps if c != float("inf")]
        if finite:
            span = f"{min(finite):.3g}" if min(finite) == max(finite) else f"{min(finite):.3g}–{max(finite):.3g}"
            lines.append(f"  {kind} caps: {len(finite)} of {total}, {span} {unit}")
    lines.append(f"  time step: {step_stability(spec).message()}")
    problem = rest_pose_problem(spec)
    if problem:
        lines.append(f"  rest pose: {problem}")
    return "\n".join(lines)


def _show(args) -> int:
    from crawlies.creatures.format import load_creature

    print(describe(load_creature(args.name)))
    return 0


def _validate(args) -> int:
    import sys

    from crawlies.cli import UserError
    from crawlies.creatures.format import load_creature
    from crawlies.kernels.options import SimOptions
    from crawlies.kernels.stability import rest_pose_problem, step_stability

    try:
        options = SimOptions() if args.dt is None else SimOptions(dt=args.dt)
    except ValueError as exc:
        raise UserError(f"--dt: {exc}") from None
    spec = load_creature(args.file)
    print(f"{args.file}: valid ({spec.name}, {spec.dims}D, {spec.node_count} nodes, {spec.spring_count} springs)")
    est = step_stability(spec, options)
    if not est.trusted:
        print(f"{args.file}: untrusted: {est.message()}", file=sys.stderr)
        return 1
    if not est.stable:
        print(f"{args.file}: unstable: {est.message()}", file=sys.stderr)
        return 1
    problem = rest_pose_problem(spec, options)
    if problem:
        print(f"{args.file}: not at rest: {problem}", file=sys.stderr)
        return 1
    print(f"  time step: {est.message()}")
    return 0
