"""Will the explicit step stay stable for this creature? A linear-stability estimate of the largest time step.

The simulator integrates with semi-implicit (symplectic) Euler: v += h · M⁻¹ f(q, v), then q += h · v.
Linearised about the rest pose, f ≈ −K δq − C δv, and for one mode with stiffness λ_K = ω² and damping
λ_C (both per unit mass) the step's amplification matrix has trace 2 − h²λ_K − hλ_C and determinant
1 − hλ_C, so by the Jury criterion it is stable exactly when

    h² λ_K + 2 h λ_C < 4.

This module builds K and C of the creature at rest — bones and muscles along their axes, angular springs
through the joint angle's gradient, every node pressed into the ground (the contact law's per-kilogram
stiffness and damping) and every claw gripping (its anchor spring) — and applies the criterion to the
largest eigenvalues of M⁻¹K and M⁻¹C. For a single spring (or any system whose K and C share their modes)
that is exact; in general it is an estimate, since the stiffest and the most damped modes need not be
the same. Friction needs no term: the contact law clamps it so it never reverses a node within a step.
Muscles keep their stiffness whatever their commanded length, so the estimate holds for any controller.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.spec import Bone, CreatureSpec, Muscle
from crawlies.kernels.options import SimOptions


@dataclass(frozen=True)
class StepStability:
    """The step-size estimate of :func:`step_stability`.

    Attributes:
        dt: The time step checked [s].
        max_dt: The largest stable step estimated for the whole creature [s] (``inf``: nothing stiff).
        element: The stiffest single element, as a phrase such as ``"bone 3 (nodes 0-1)"`` (or the ground
            contact, when its per-kilogram stiffness is what limits the step).
        element_max_dt: That element's own largest stable step [s], as if it alone held its end nodes.
        element_kind: What that element is: ``"bone"``, ``"muscle"``, ``"claw"``, ``"angular spring"``,
            ``"ground"`` or ``"none"`` (a creature with nothing stiff).
    """

    dt: float
    max_dt: float
    element: str
    element_max_dt: float
    element_kind: str = "none"

    @property
    def stable(self) -> bool:
        return self.dt < self.max_dt

    @property
    def margin(self) -> float:
        """``max_dt / dt``: above 1 the step is stable; how many times smaller than the limit it is."""
        return self.max_dt / self.dt

    def message(self) -> str:
        """One line: the verdict, with the stiffest element when unstable."""
        if self.stable:
            return f"stable step up to about {self.max_dt:.3g} s ({self.margin:.3g}× the time step of {self.dt:g} s)"
        fix = ("lower those [sim] settings" if self.element_kind == "ground" else
               "lower its stiffness or damping, raise its nodes' masses")
        return (f"the time step of {self.dt:g} s is above this creature's stable step, about {self.max_dt:.3g} s: "
                f"the simulation would blow up (or, on the ground, bounce); its stiffest element is {self.element} "
                f"(stable alone up to {self.element_max_dt:.3g} s): {fix}, or simulate with a smaller [sim] dt")


def max_stable_step(stiffness: float, damping: float) -> float:
    """The largest h with h² · ``stiffness`` + 2 h · ``damping`` < 4 (both per unit mass, ≥ 0) [s]."""
    if stiffness <= 0.0:
        return math.inf if damping <= 0.0 else 2.0 / damping
    return (math.sqrt(damping * damping + 4.0 * stiffness) - damping) / stiffness


def linearised_matrices(spec: CreatureSpec, options: SimOptions | None = None) -> tuple[NDArray, NDArray]:
    """(K, C) of the creature at rest, each (dims · nodes)² [N/m, N s/m]: coordinates x, y (, z) per node."""
    o = options or SimOptions()
    d = spec.dims
    n = spec.node_count * d
    k_mat, c_mat = np.zeros((n, n)), np.zeros((n, n))
    q = spec.rest_positions[:, :d]

    def add(nodes: list[int], grads: list[NDArray], k: float, c: float) -> None:
        # a generalised coordinate s(q) with gradient g: force −k g gᵀ δq − c g gᵀ δv, on its nodes' blocks only
        idx = np.concatenate([np.arange(i * d, (i + 1) * d) for i in nodes])
        g = np.concatenate(grads)
        outer = np.outer(g, g)
        block = np.ix_(idx, idx)
        k_mat[block] += k * outer
        c_mat[block] += c * outer

    springs: list[Bone | Muscle] = [*spec.bones, *spec.muscles]
    for s in springs:
        u = q[s.b] - q[s.a]
        u = u / max(float(np.linalg.norm(u)), 1e-12)
        add([s.a, s.b], [-u, u], s.stiffness, s.damping)
    for a in spec.angular_springs:
        ga, gc = _angle_gradients(q[a.a] - q[a.b], q[a.c] - q[a.b])
        add([a.a, a.b, a.c], [ga, -(ga + gc), gc], a.stiffness, a.damping)
    for i, node in enumerate(spec.nodes):  # pressed into the ground: stiffness and damping per kilogram
        k_mat[i * d + 1, i * d + 1] += node.mass * o.ground_stiffness
        c_mat[i * d + 1, i * d + 1] += node.mass * o.ground_damping
    for claw in spec.claws:  # gripping: an isotropic anchor spring
        sl = slice(claw.node * d, (claw.node + 1) * d)
        k_mat[sl, sl] += claw.stiffness * np.eye(d)
        c_mat[sl, sl] += claw.damping * np.eye(d)
    return k_mat, c_mat


def _angle_gradients(u: NDArray, v: NDArray) -> tuple[NDArray, NDArray]:
    """Gradients of the angle between arms u and v with respect to their ends (as ``physics.joint_angle``)."""
    if u.size == 2:
        lu2, lv2 = max(float(u @ u), 1e-12), max(float(v @ v), 1e-12)
        return np.array([u[1] / lu2, -u[0] / lu2]), np.array([-v[1] / lv2, v[0] / lv2])
    lu, lv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
    uh, vh = u / lu, v / lv
    c = float(np.clip(uh @ vh, -1.0, 1.0))
    sn = math.sqrt(max(1.0 - c * c, 0.0))
    if sn <= 1e-6:  # a straight joint: the simulator's gradient is zero there
        return np.zeros(3), np.zeros(3)
    return (uh * c - vh) / (lu * sn), (vh * c - uh) / (lv * sn)


def _largest_per_mass(mat: NDArray, inv_sqrt_m: NDArray) -> float:
    """Largest eigenvalue of M⁻¹ A, from the symmetric M^-1/2 A M^-1/2."""
    if not mat.any():
        return 0.0
    return float(np.linalg.eigvalsh(inv_sqrt_m[:, None] * mat * inv_sqrt_m[None, :])[-1])


def step_stability(spec: CreatureSpec, options: SimOptions | None = None) -> StepStability:
    """Estimate whether ``options.dt`` is a stable step for ``spec`` (module docstring: how)."""
    o = options or SimOptions()
    k_mat, c_mat = linearised_matrices(spec, o)
    inv_sqrt_m = np.repeat(1.0 / np.sqrt(spec.masses), spec.dims)
    max_dt = max_stable_step(_largest_per_mass(k_mat, inv_sqrt_m), _largest_per_mass(c_mat, inv_sqrt_m))
    m, q = spec.masses, spec.rest_positions[:, : spec.dims]
    # Each element alone: its mode's stiffness and damping per unit mass are k and c times gᵀ M⁻¹ g.
    candidates: list[tuple[str, str, float, float, float]] = []  # (kind, element, k, c, gᵀ M⁻¹ g)
    groups: tuple[tuple[str, Sequence[Bone | Muscle]], ...] = (("bone", spec.bones), ("muscle", spec.muscles))
    for kind, group in groups:
        for i, s in enumerate(group):
            inv = 1.0 / m[s.a] + 1.0 / m[s.b]
            candidates.append((kind, f"{kind} {i} (nodes {s.a}-{s.b})", s.stiffness, s.damping, inv))
    for i, claw in enumerate(spec.claws):
        candidates.append(("claw", f"claw {i} (node {claw.node})", claw.stiffness, claw.damping, 1.0 / m[claw.node]))
    for i, a in enumerate(spec.angular_springs):
        ga, gc = _angle_gradients(q[a.a] - q[a.b], q[a.c] - q[a.b])
        inv = float(ga @ ga / m[a.a] + (ga + gc) @ (ga + gc) / m[a.b] + gc @ gc / m[a.c])
        name = f"angular spring {i} (nodes {a.a}-{a.b}-{a.c})"
        candidates.append(("angular spring", name, a.stiffness, a.damping, inv))
    # the contact law: per-kilogram stiffness and damping on every node
    candidates.append(("ground", f"the ground contact ([sim] ground_stiffness {o.ground_stiffness:g}, ground_damping "
                       f"{o.ground_damping:g}, per kg)", o.ground_stiffness, o.ground_damping, 1.0))
    element_kind, element, element_dt = "none", "none", math.inf
    for kind, name, k, c, inv in candidates:
        h = max_stable_step(k * inv, c * inv)
        if h < element_dt:
            element_kind, element, element_dt = kind, name, h
    return StepStability(float(o.dt), float(max_dt), element, float(element_dt), element_kind)
