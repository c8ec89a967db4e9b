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
    specs = _validated_specs(creatures)
    per_world = _per_world_arrays(specs)
    starts = _world_starts(specs)
    up = _Upload(str(device))
    m = Model()
    _set_world_fields(m, specs, per_world, starts, up)
    _set_node_fields(m, per_world, up)
    _set_element_fields(m, per_world, starts["node"][:-1], up)
    _set_channel_fields(m, specs, starts, up)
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


def _validated_specs(creatures: CreatureSpec | Sequence[CreatureSpec]) -> tuple[CreatureSpec, ...]:
    """``creatures`` as a non-empty tuple of specs, one per world.

    Raises:
        ValueError: no creature.
        TypeError: an element that is not a :class:`CreatureSpec` (named by its index).
    """
    specs = (creatures,) if isinstance(creatures, CreatureSpec) else tuple(creatures)
    if not specs:
        raise ValueError("compile_model: expected at least one creature, got none")
    for k, s in enumerate(specs):
        if not isinstance(s, CreatureSpec):
            raise TypeError(f"compile_model: creature {k}: expected a CreatureSpec, got {type(s).__name__}")
    return specs


def _per_world_arrays(specs: Sequence[CreatureSpec]) -> list[dict[str, np.ndarray]]:
    """Each world's :func:`_spec_arrays`, computed once per distinct spec object (a population usually
    repeats one spec for every world)."""
    cache: dict[int, dict[str, np.ndarray]] = {}
    for s in specs:
        if id(s) not in cache:
            cache[id(s)] = _spec_arrays(s)
    return [cache[id(s)] for s in specs]


def _world_starts(specs: Sequence[CreatureSpec]) -> dict[str, np.ndarray]:
    """Per family, each world's first element, shape (world_count + 1,) int32 (the last entry: the total)."""
    counts = {
        "node": np.array([len(s.nodes) for s in specs]),
        "spring": np.array([s.spring_count for s in specs]),
        "angular": np.array([len(s.angular_springs) for s in specs]),
        "claw": np.array([len(s.claws) for s in specs]),
        "channel": np.array([s.channel_count for s in specs]),
    }
    return {k: np.concatenate([[0], np.cumsum(v)]).astype(np.int32) for k, v in counts.items()}


@dataclass(frozen=True)
class _Upload:
    """Host arrays to contiguous device arrays of one dtype on ``device``."""

    device: str

    def f32(self, x) -> wp.array:
        return wp.array(np.ascontiguousarray(x, dtype=np.float32), dtype=wp.float32, device=self.device)

    def i32(self, x) -> wp.array:
        return wp.array(np.ascontiguousarray(x, dtype=np.int32), dtype=wp.int32, device=self.device)

    def v3(self, x) -> wp.array:
        """Rows of 3 floats (any shape with 3 × n entries) as vec3s."""
        return wp.array(np.ascontiguousarray(x, dtype=np.float32).reshape(-1, 3), dtype=wp.vec3, device=self.device)


def _set_world_fields(m: Model, specs: Sequence[CreatureSpec], per_world: list[dict[str, np.ndarray]],
                      starts: dict[str, np.ndarray], up: _Upload) -> None:
    """The ``world_*`` fields: slice starts, dims, mass and the rest-pose sensor references."""
    node_offset = starts["node"][:-1]
    m.world_node_start = up.i32(starts["node"])
    m.world_spring_start = up.i32(starts["spring"])
    m.world_angular_start = up.i32(starts["angular"])
    m.world_claw_start = up.i32(starts["claw"])
    m.world_channel_start = up.i32(starts["channel"])
    m.world_dims = up.i32([s.dims for s in specs])
    m.world_mass = up.f32([s.total_mass for s in specs])
    m.world_head_node = up.i32([a["head"] + node_offset[w] for w, a in enumerate(per_world)])
    m.world_tail_node = up.i32([a["tail"] + node_offset[w] for w, a in enumerate(per_world)])
    m.world_rest_com = up.v3(np.stack([a["rest_com"] for a in per_world]))
    m.world_rest_tilt = up.f32([a["rest_tilt"] for a in per_world])


def _set_node_fields(m: Model, per_world: list[dict[str, np.ndarray]], up: _Upload) -> None:
    """The ``node_*`` fields, every world's nodes in world order."""
    m.node_rest = up.v3(np.concatenate([a["node_rest"] for a in per_world]))
    m.node_mass = up.f32(np.concatenate([a["node_mass"] for a in per_world]))
    m.node_radius = up.f32(np.concatenate([a["node_radius"] for a in per_world]))
    m.node_friction = up.f32(np.concatenate([a["node_friction"] for a in per_world]))


def _family(per_world: list[dict[str, np.ndarray]], key: str, node_offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One element family's table over all worlds and each row's world node offset (local node → global)."""
    parts = [a[key] for a in per_world]
    offsets = np.concatenate([np.full(len(t), node_offset[w]) for w, t in enumerate(parts)])
    return np.concatenate(parts), offsets


def _set_element_fields(m: Model, per_world: list[dict[str, np.ndarray]], node_offset: np.ndarray,
                        up: _Upload) -> None:
    """The ``spring_*``, ``angular_*`` and ``claw_*`` fields, node indices made global (columns as in
    :func:`_spec_arrays`)."""
    spring, spring_off = _family(per_world, "spring", node_offset)
    m.spring_a = up.i32(spring[:, 0] + spring_off)
    m.spring_b = up.i32(spring[:, 1] + spring_off)
    m.spring_rest_length = up.f32(spring[:, 2])
    m.spring_stiffness = up.f32(spring[:, 3])
    m.spring_damping = up.f32(spring[:, 4])
    m.spring_channel = up.i32(spring[:, 5])
    m.spring_min_ratio = up.f32(spring[:, 6])
    m.spring_max_ratio = up.f32(spring[:, 7])
    m.spring_time_constant = up.f32(spring[:, 8])
    m.spring_max_force = up.f32(spring[:, 9])
    an, an_off = _family(per_world, "angular", node_offset)
    m.angular_a = up.i32(an[:, 0] + an_off)
    m.angular_b = up.i32(an[:, 1] + an_off)
    m.angular_c = up.i32(an[:, 2] + an_off)
    m.angular_target = up.f32(an[:, 3])
    m.angular_stiffness = up.f32(an[:, 4])
    m.angular_damping = up.f32(an[:, 5])
    m.angular_range = up.f32(an[:, 6])
    m.angular_channel = up.i32(an[:, 7])
    m.angular_max_torque = up.f32(an[:, 8])
    cl, cl_off = _family(per_world, "claw", node_offset)
    m.claw_node = up.i32(cl[:, 0] + cl_off)
    m.claw_strength = up.f32(cl[:, 1])
    m.claw_stiffness = up.f32(cl[:, 2])
    m.claw_damping = up.f32(cl[:, 3])
    m.claw_channel = up.i32(cl[:, 4])


def _set_channel_fields(m: Model, specs: Sequence[CreatureSpec], starts: dict[str, np.ndarray], up: _Upload) -> None:
    """``channel_kind`` / ``channel_element``: each world's channels in their local order — muscles, then
    actuated angular springs, then claws — with the global index of the element each drives."""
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
    m.channel_kind = up.i32(kind)
    m.channel_element = up.i32(element)
