"""A vectorised NumPy reference of the physics step (float64), written independently of the kernels.

It covers bones, muscles (with activation dynamics and force caps), angular springs (with torque caps),
ground contact with regularised friction, gravity, air drag and the planar constraint — everything but
claws — for a batch of identical worlds. Tests check the Warp step against it; ``scripts/bench_sim.py`` times it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.spec import Bone, CreatureSpec, Muscle
from crawlies.kernels.options import SimOptions


@dataclass
class ReferenceState:
    q: NDArray[np.float64]  # (W, N, 3) [m]
    qd: NDArray[np.float64]  # (W, N, 3) [m/s]
    natural: NDArray[np.float64]  # (W, S) muscle natural lengths [m]


class ReferenceSim:
    """Batch of ``world_count`` copies of ``spec`` stepped with NumPy."""

    def __init__(self, spec: CreatureSpec, world_count: int = 1, options: SimOptions | None = None) -> None:
        if spec.claws:
            raise ValueError("ReferenceSim: claws are not modelled by the NumPy reference")
        self.spec, self.options, self.world_count = spec, options or SimOptions(), world_count
        springs: list[Bone | Muscle] = [*spec.bones, *spec.muscles]
        self.a = np.array([s.a for s in springs], dtype=int)
        self.b = np.array([s.b for s in springs], dtype=int)
        self.rest = np.array([s.rest_length for s in springs])
        self.k = np.array([s.stiffness for s in springs])
        self.c = np.array([s.damping for s in springs])
        nb = len(spec.bones)
        self.is_muscle = np.arange(len(springs)) >= nb
        self.min_ratio = np.array([1.0] * nb + [m.min_ratio for m in spec.muscles])
        self.max_ratio = np.array([1.0] * nb + [m.max_ratio for m in spec.muscles])
        self.tau = np.array([1.0] * nb + [m.time_constant for m in spec.muscles])
        self.max_force = np.array([np.inf] * nb + [m.max_force for m in spec.muscles])
        self.mass = spec.masses
        self.radius = np.array([n.radius for n in spec.nodes])
        self.mu = np.array([n.friction for n in spec.nodes])
        self.ang = spec.angular_springs

    def initial_state(self) -> ReferenceState:
        w = self.world_count
        q = np.repeat(self.spec.rest_positions[None], w, axis=0)
        return ReferenceState(q, np.zeros_like(q), np.repeat(self.rest[None], w, axis=0))

    def step(self, st: ReferenceState, commands: NDArray[np.float64]) -> ReferenceState:
        """One step with actuator commands of shape (W, actuator_count)."""
        o, spec = self.options, self.spec
        commands = np.clip(np.asarray(commands, dtype=np.float64).reshape(self.world_count, -1), -1.0, 1.0)
        nm = len(spec.muscles)
        u = np.zeros((self.world_count, len(self.rest)))
        u[:, self.is_muscle] = commands[:, :nm]
        ratio = np.where(u >= 0, 1.0 + u * (self.max_ratio - 1.0), 1.0 + u * (1.0 - self.min_ratio))
        alpha = o.dt / (self.tau + o.dt)
        natural = np.where(self.is_muscle, st.natural + alpha * (ratio * self.rest - st.natural), st.natural)

        f = np.zeros_like(st.q)
        d = st.q[:, self.b] - st.q[:, self.a]
        length = np.linalg.norm(d, axis=-1)
        direction = d / np.maximum(length, 1e-9)[..., None]
        rel_v = np.einsum("wsk,wsk->ws", st.qd[:, self.b] - st.qd[:, self.a], direction)
        mag = np.clip(self.k * (length - natural) + self.c * rel_v, -self.max_force, self.max_force)
        # NumPy's stubs type ufunc.at's indices as integer arrays only; a tuple of index objects (every world,
        # each spring's end node) is ufunc.at's documented form for a multi-dimensional first operand.
        np.add.at(f, (slice(None), self.a), mag[..., None] * direction)  # type: ignore[arg-type]
        np.add.at(f, (slice(None), self.b), -mag[..., None] * direction)  # type: ignore[arg-type]
        self._angular(st, f, commands[:, nm:])
        f += self._contact(st)
        f[..., 1] -= o.gravity * self.mass
        f -= st.qd * (o.air_damping * self.mass)[:, None]
        qd = st.qd + f * (o.dt / self.mass)[:, None]
        if spec.dims == 2:
            qd[..., 2] = 0.0
        return ReferenceState(st.q + qd * o.dt, qd, natural)

    def _angular(self, st: ReferenceState, f: NDArray[np.float64], commands: NDArray[np.float64]) -> None:
        channel = 0
        for s in self.ang:
            u = st.q[:, s.a] - st.q[:, s.b]
            v = st.q[:, s.c] - st.q[:, s.b]
            if self.spec.dims == 2:
                theta = np.mod(
                    np.arctan2(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0], (u[:, :2] * v[:, :2]).sum(-1)), 2 * np.pi
                )
                lu2, lv2 = (u[:, :2] ** 2).sum(-1), (v[:, :2] ** 2).sum(-1)
                gu = np.stack([u[:, 1] / lu2, -u[:, 0] / lu2, 0 * lu2], -1)
                gv = np.stack([-v[:, 1] / lv2, v[:, 0] / lv2, 0 * lv2], -1)
            else:
                lu, lv = np.linalg.norm(u, axis=-1), np.linalg.norm(v, axis=-1)
                uh, vh = u / lu[:, None], v / lv[:, None]
                cos = np.clip((uh * vh).sum(-1), -1, 1)
                theta = np.arccos(cos)
                sn = np.sqrt(np.maximum(1 - cos**2, 0))
                safe = np.where(sn > 1e-6, sn, 1.0)
                gu = np.where((sn > 1e-6)[:, None], (uh * cos[:, None] - vh) / (lu * safe)[:, None], 0.0)
                gv = np.where((sn > 1e-6)[:, None], (vh * cos[:, None] - uh) / (lv * safe)[:, None], 0.0)
            target: float | NDArray[np.float64] = s.target
            if s.actuated:
                target = s.target + np.clip(commands[:, channel], -1, 1) * s.range
                channel += 1
            theta_dot = (gu * (st.qd[:, s.a] - st.qd[:, s.b])).sum(-1) + (gv * (st.qd[:, s.c] - st.qd[:, s.b])).sum(-1)
            torque = np.clip(-s.stiffness * (theta - target) - s.damping * theta_dot, -s.max_torque, s.max_torque)
            f[:, s.a] += gu * torque[:, None]
            f[:, s.c] += gv * torque[:, None]
            f[:, s.b] -= (gu + gv) * torque[:, None]

    def _contact(self, st: ReferenceState) -> NDArray[np.float64]:
        o = self.options
        x = st.q[..., 0]
        h = o.terrain.height_at(x)
        eps = 1e-6
        slope = (o.terrain.height_at(x + eps) - o.terrain.height_at(x - eps)) / (2 * eps)
        n = np.stack([-slope, np.ones_like(slope), np.zeros_like(slope)], -1)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        depth = (h + self.radius - st.q[..., 1]) * n[..., 1]
        vn = (st.qd * n).sum(-1)
        fn = np.maximum(self.mass * (o.ground_stiffness * depth - o.ground_damping * vn), 0.0)
        fn = np.where(depth > 0, fn, 0.0)
        vt = st.qd - n * vn[..., None]
        speed = np.linalg.norm(vt, axis=-1)
        ft = self.mu * o.ground_friction * fn * speed / np.sqrt(speed**2 + o.friction_velocity**2)
        ft = np.minimum(ft, self.mass * speed / o.dt)
        ft_vec = -vt * np.where(speed > 0, ft / np.where(speed > 0, speed, 1.0), 0.0)[..., None]
        return n * fn[..., None] + ft_vec

    def energy(self, st: ReferenceState) -> NDArray[np.float64]:
        """Mechanical energy per world [J]: kinetic + gravity + springs + angular springs (no contact)."""
        ke = 0.5 * (self.mass[:, None] * st.qd**2).sum((-1, -2))
        pe = (self.mass * self.options.gravity * st.q[..., 1]).sum(-1)
        length = np.linalg.norm(st.q[:, self.b] - st.q[:, self.a], axis=-1)
        se = 0.5 * (self.k * (length - st.natural) ** 2).sum(-1)
        return ke + pe + se
