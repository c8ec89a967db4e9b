"""Model: a population of creatures flattened into struct-of-arrays on one device.

Every element family (nodes, springs, angular springs, claws, channels) is stored flat over all
worlds; ``world_*_start`` (shape (world_count + 1,)) gives each world's slice, so worlds may differ in
morphology and one launch covers them all. Element indices (e.g. ``spring_a``) are global node
indices. Bones and muscles are both *springs*; a muscle is a spring with a channel.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import warp as wp

from crawlies.creatures.spec import CreatureSpec


@wp.struct
class Model:
    """Read-only device arrays of a population (see module docstring for the layout)."""

    world_node_start: wp.array(dtype=wp.int32)
    world_spring_start: wp.array(dtype=wp.int32)
    world_angular_start: wp.array(dtype=wp.int32)
    world_claw_start: wp.array(dtype=wp.int32)
    world_channel_start: wp.array(dtype=wp.int32)
    world_dims: wp.array(dtype=wp.int32)
    world_mass: wp.array(dtype=wp.float32)  # total mass [kg]
    world_head_node: wp.array(dtype=wp.int32)  # global node with the largest rest x (tilt sensor)
    world_tail_node: wp.array(dtype=wp.int32)  # global node with the smallest rest x
    world_rest_com: wp.array(dtype=wp.vec3)  # rest-pose centre of mass [m]
    world_rest_tilt: wp.array(dtype=wp.float32)  # rest-pose tilt [rad]

    node_rest: wp.array(dtype=wp.vec3)  # rest position [m]
    node_mass: wp.array(dtype=wp.float32)  # [kg]
    node_radius: wp.array(dtype=wp.float32)  # [m]
    node_friction: wp.array(dtype=wp.float32)  # [-]

    spring_a: wp.array(dtype=wp.int32)
    spring_b: wp.array(dtype=wp.int32)
    spring_rest_length: wp.array(dtype=wp.float32)  # [m]
    spring_stiffness: wp.array(dtype=wp.float32)  # [N/m]
    spring_damping: wp.array(dtype=wp.float32)  # [N s/m]
    spring_channel: wp.array(dtype=wp.int32)  # local channel of a muscle, -1 for a bone
    spring_min_ratio: wp.array(dtype=wp.float32)  # [-]
    spring_max_ratio: wp.array(dtype=wp.float32)  # [-]
    spring_time_constant: wp.array(dtype=wp.float32)  # [s]
    spring_max_force: wp.array(dtype=wp.float32)  # [N], inf: no cap (every bone)

    angular_a: wp.array(dtype=wp.int32)
    angular_b: wp.array(dtype=wp.int32)  # vertex
    angular_c: wp.array(dtype=wp.int32)
    angular_target: wp.array(dtype=wp.float32)  # [rad]
    angular_stiffness: wp.array(dtype=wp.float32)  # [N m/rad]
    angular_damping: wp.array(dtype=wp.float32)  # [N m s/rad]
    angular_range: wp.array(dtype=wp.float32)  # [rad]
    angular_channel: wp.array(dtype=wp.int32)  # local channel, -1 if passive
    angular_max_torque: wp.array(dtype=wp.float32)  # [N m], inf: no cap

    claw_node: wp.array(dtype=wp.int32)
    claw_strength: wp.array(dtype=wp.float32)  # [N]
    claw_stiffness: wp.array(dtype=wp.float32)  # [N/m]
    claw_damping: wp.array(dtype=wp.float32)  # [N s/m]
    claw_channel: wp.array(dtype=wp.int32)  # local channel

    channel_kind: wp.array(dtype=wp.int32)  # 0 muscle, 1 actuated angular spring, 2 claw
    channel_element: wp.array(dtype=wp.int32)  # global spring / angular spring / claw index


@dataclass
class CompiledModel:
    """A :class:`Model` plus the host-side facts launchers need."""

    model: Model
    specs: tuple[CreatureSpec, ...]
    device: str
    world_count: int
    node_count: int
    spring_count: int
    angular_count: int
    claw_count: int
    channel_count: int
    starts: dict[str, np.ndarray]  # host copies of the world_*_start arrays

    def world_slice(self, family: str, w: int) -> slice:
        s = self.starts[family]
        return slice(int(s[w]), int(s[w + 1]))


def _spec_arrays(spec: CreatureSpec) -> dict[str, np.ndarray]:
    """Per-creature element arrays with local indices (cached per distinct spec by compile_model)."""
    rest = spec.rest_positions
    n_muscle = len(spec.muscles)
    springs = [(s.a, s.b, s.rest_length, s.stiffness, s.damping, -1, 1.0, 1.0, 1.0, np.inf) for s in spec.bones]
    springs += [
        (m.a, m.b, m.rest_length, m.stiffness, m.damping, k, m.min_ratio, m.max_ratio, m.time_constant, m.max_force)
        for k, m in enumerate(spec.muscles)
    ]
    channel = n_muscle
    angular = []
    for s in spec.angular_springs:
        ch = -1
        if s.actuated:
            ch, channel = channel, channel + 1
        angular.append((s.a, s.b, s.c, s.target, s.stiffness, s.damping, s.range, ch, s.max_torque))
    claws = [(c.node, c.strength, c.stiffness, c.damping, spec.actuator_count + k) for k, c in enumerate(spec.claws)]
    sp = np.array(springs, dtype=np.float64).reshape(-1, 10)
    an = np.array(angular, dtype=np.float64).reshape(-1, 9)
    cl = np.array(claws, dtype=np.float64).reshape(-1, 5)
    head, tail = int(np.argmax(rest[:, 0])), int(np.argmin(rest[:, 0]))
    d = rest[head] - rest[tail]
    return {
        "node_rest": rest,
        "node_mass": spec.masses,
        "node_radius": np.array([n.radius for n in spec.nodes]),
        "node_friction": np.array([n.friction for n in spec.nodes]),
        "spring": sp,
        "angular": an,
        "claw": cl,
        "head": np.array(head),
        "tail": np.array(tail),
        "rest_com": spec.rest_com,
        "rest_tilt": np.array(np.arctan2(d[1], np.hypot(d[0], d[2])) if head != tail else 0.0),
    }


def compile_model(creatures: CreatureSpec | Sequence[CreatureSpec], device: str) -> CompiledModel:
    """Flatten one spec per world into a :class:`Model` on ``device``."""
    specs = (creatures,) if isinstance(creatures, CreatureSpec) else tuple(creatures)
    if not specs:
        raise ValueError("compile_model: expected at least one creature, got none")
    for k, s in enumerate(specs):
        if not isinstance(s, CreatureSpec):
            raise TypeError(f"compile_model: creature {k}: expected a CreatureSpec, got {type(s).__name__}")
    cache: dict[int, dict[str, np.ndarray]] = {}
    per_world = []
    for s in specs:
        if id(s) not in cache:
            cache[id(s)] = _spec_arrays(s)
        per_world.append(cache[id(s)])

    counts = {
        "node": np.array([len(s.nodes) for s in specs]),
        "spring": np.array([s.spring_count for s in specs]),
        "angular": np.array([len(s.angular_springs) for s in specs]),
        "claw": np.array([len(s.claws) for s in specs]),
        "channel": np.array([s.channel_count for s in specs]),
    }
    starts = {k: np.concatenate([[0], np.cumsum(v)]).astype(np.int32) for k, v in counts.items()}
    node_offset = starts["node"][:-1]

    def cat(key: str, cols: slice | int | None = None, *, offset: bool = False) -> np.ndarray:
        parts = []
        for w, a in enumerate(per_world):
            x = a[key] if cols is None else a[key][:, cols]
            parts.append(x + node_offset[w] if offset else x)
        return np.concatenate(parts) if parts else np.zeros(0)

    def f32(x):
        return wp.array(np.ascontiguousarray(x, dtype=np.float32), dtype=wp.float32, device=device)

    def i32(x):
        return wp.array(np.ascontiguousarray(x, dtype=np.int32), dtype=wp.int32, device=device)

    def v3(x):
        return wp.array(np.ascontiguousarray(x, dtype=np.float32).reshape(-1, 3), dtype=wp.vec3, device=device)

    m = Model()
    m.world_node_start = i32(starts["node"])
    m.world_spring_start = i32(starts["spring"])
    m.world_angular_start = i32(starts["angular"])
    m.world_claw_start = i32(starts["claw"])
    m.world_channel_start = i32(starts["channel"])
    m.world_dims = i32([s.dims for s in specs])
    m.world_mass = f32([s.total_mass for s in specs])
    m.world_head_node = i32([a["head"] + node_offset[w] for w, a in enumerate(per_world)])
    m.world_tail_node = i32([a["tail"] + node_offset[w] for w, a in enumerate(per_world)])
    m.world_rest_com = v3(np.stack([a["rest_com"] for a in per_world]))
    m.world_rest_tilt = f32([a["rest_tilt"] for a in per_world])
    m.node_rest = v3(cat("node_rest"))
    m.node_mass = f32(cat("node_mass"))
    m.node_radius = f32(cat("node_radius"))
    m.node_friction = f32(cat("node_friction"))
    def family(key: str) -> tuple[np.ndarray, np.ndarray]:
        """One element family's table over all worlds and each row's world node offset."""
        parts = [a[key] for a in per_world]
        offsets = np.concatenate([np.full(len(t), node_offset[w]) for w, t in enumerate(parts)])
        return np.concatenate(parts), offsets

    spring, spring_off = family("spring")
    m.spring_a = i32(spring[:, 0] + spring_off)
    m.spring_b = i32(spring[:, 1] + spring_off)
    m.spring_rest_length = f32(spring[:, 2])
    m.spring_stiffness = f32(spring[:, 3])
    m.spring_damping = f32(spring[:, 4])
    m.spring_channel = i32(spring[:, 5])
    m.spring_min_ratio = f32(spring[:, 6])
    m.spring_max_ratio = f32(spring[:, 7])
    m.spring_time_constant = f32(spring[:, 8])
    m.spring_max_force = f32(spring[:, 9])
    an, an_off = family("angular")
    m.angular_a = i32(an[:, 0] + an_off)
    m.angular_b = i32(an[:, 1] + an_off)
    m.angular_c = i32(an[:, 2] + an_off)
    m.angular_target = f32(an[:, 3])
    m.angular_stiffness = f32(an[:, 4])
    m.angular_damping = f32(an[:, 5])
    m.angular_range = f32(an[:, 6])
    m.angular_channel = i32(an[:, 7])
    m.angular_max_torque = f32(an[:, 8])
    cl, cl_off = family("claw")
    m.claw_node = i32(cl[:, 0] + cl_off)
    m.claw_strength = f32(cl[:, 1])
    m.claw_stiffness = f32(cl[:, 2])
    m.claw_damping = f32(cl[:, 3])
    m.claw_channel = i32(cl[:, 4])
    kind, element = [], []
    for w, s in enumerate(specs):
        nb = len(s.bones)
        kind += [0] * len(s.muscles)
        element += [int(starts["spring"][w]) + nb + k for k in range(len(s.muscles))]
        act = [k for k, a in enumerate(s.angular_springs) if a.actuated]
        kind += [1] * len(act)
        element += [int(starts["angular"][w]) + k for k in act]
        kind += [2] * len(s.claws)
        element += [int(starts["claw"][w]) + k for k in range(len(s.claws))]
    m.channel_kind = i32(kind)
    m.channel_element = i32(element)
    return CompiledModel(
        model=m,
        specs=specs,
        device=str(device),
        world_count=len(specs),
        node_count=int(starts["node"][-1]),
        spring_count=int(starts["spring"][-1]),
        angular_count=int(starts["angular"][-1]),
        claw_count=int(starts["claw"][-1]),
        channel_count=int(starts["channel"][-1]),
        starts=starts,
    )
