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
the same. The largest eigenvalues come from a dense eigensolve for small bodies and from Lanczos iteration
on the sparse matrices beyond :data:`DENSE_DOFS` coordinates. Friction needs no term: the contact law
clamps it so it never reverses a node within a step. Muscles keep their stiffness whatever their commanded
length, so the estimate holds for any controller.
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


#: Degrees of freedom up to which the largest eigenvalues come from a dense eigensolve (exact, and quick at
#: this size); larger creatures use Lanczos iteration on the sparse matrices, whose cost grows with the
#: element count instead of the cube of the node count.
DENSE_DOFS = 1000
#: Relative tolerance of the Lanczos eigenvalues (ARPACK's residual criterion): a step estimate needs no more.
LANCZOS_TOL = 1e-5


def _triplets(spec: CreatureSpec, o: SimOptions) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """(rows, cols, K values, C values) of K and C at rest, duplicates to be summed."""
    d = spec.dims
    q = spec.rest_positions[:, :d]
    parts: list[tuple[NDArray, NDArray, NDArray, NDArray]] = []

    def add(idx: NDArray, g: NDArray, k: NDArray, c: NDArray) -> None:
        # generalised coordinates s(q) with gradients g (E, L) on coordinates idx (E, L): each adds
        # −k g gᵀ δq − c g gᵀ δv on its own coordinates only
        outer = g[:, :, None] * g[:, None, :]
        rows = np.broadcast_to(idx[:, :, None], outer.shape)
        cols = np.broadcast_to(idx[:, None, :], outer.shape)
        parts.append((rows.ravel(), cols.ravel(), (k[:, None, None] * outer).ravel(),
                      (c[:, None, None] * outer).ravel()))

    def coords(nodes: NDArray) -> NDArray:  # (E, n) node indices -> (E, n · d) coordinate indices
        return (nodes[:, :, None] * d + np.arange(d)).reshape(len(nodes), -1)

    springs: list[Bone | Muscle] = [*spec.bones, *spec.muscles]
    if springs:
        ends = np.array([(s.a, s.b) for s in springs])
        u = q[ends[:, 1]] - q[ends[:, 0]]
        u = u / np.maximum(np.linalg.norm(u, axis=1), 1e-12)[:, None]
        add(coords(ends), np.concatenate([-u, u], axis=1), np.array([s.stiffness for s in springs]),
            np.array([s.damping for s in springs]))
    for a in spec.angular_springs:
        ga, gc = _angle_gradients(q[a.a] - q[a.b], q[a.c] - q[a.b])
        add(coords(np.array([[a.a, a.b, a.c]])), np.concatenate([ga, -(ga + gc), gc])[None],
            np.array([a.stiffness]), np.array([a.damping]))
    masses = spec.masses
    vertical = np.arange(spec.node_count) * d + 1  # pressed into the ground: stiffness and damping per kilogram
    parts.append((vertical, vertical, masses * o.ground_stiffness, masses * o.ground_damping))
    if spec.claws:  # gripping: an isotropic anchor spring
        claw_coords = coords(np.array([[claw.node] for claw in spec.claws])).ravel()
        parts.append((claw_coords, claw_coords, np.repeat([claw.stiffness for claw in spec.claws], d),
                      np.repeat([claw.damping for claw in spec.claws], d)))
    rows, cols, kv, cv = (np.concatenate(column) for column in zip(*parts, strict=True))
    return rows.astype(np.int64), cols.astype(np.int64), kv.astype(np.float64), cv.astype(np.float64)


def linearised_matrices(spec: CreatureSpec, options: SimOptions | None = None) -> tuple[NDArray, NDArray]:
    """(K, C) of the creature at rest, each (dims · nodes)² [N/m, N s/m]: coordinates x, y (, z) per node."""
    rows, cols, kv, cv = _triplets(spec, options or SimOptions())
    n = spec.node_count * spec.dims
    return _dense(rows, cols, kv, n), _dense(rows, cols, cv, n)


def _dense(rows: NDArray, cols: NDArray, values: NDArray, n: int) -> NDArray:
    """The n × n matrix of these triplets, duplicates summed."""
    mat = np.zeros((n, n))
    np.add.at(mat, (rows, cols), values)
    return mat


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


def _largest_per_mass(rows: NDArray, cols: NDArray, values: NDArray, inv_sqrt_m: NDArray, *,
                      dense: bool | None = None) -> float:
    """Largest eigenvalue of M⁻¹ A, from the symmetric M^-1/2 A M^-1/2 (A given as summed triplets):
    a dense eigensolve up to :data:`DENSE_DOFS` coordinates (or when ``dense``), Lanczos beyond."""
    n = inv_sqrt_m.size
    if not values.any():
        return 0.0
    scaled = values * inv_sqrt_m[rows] * inv_sqrt_m[cols]
    if (n <= DENSE_DOFS) if dense is None else dense:
        return float(np.linalg.eigvalsh(_dense(rows, cols, scaled, n))[-1])
    from scipy.sparse import coo_matrix
    from scipy.sparse.linalg import ArpackNoConvergence, eigsh

    mat = coo_matrix((scaled, (rows, cols)), shape=(n, n)).tocsr()
    # a seeded start (ARPACK's own is random per call), generic enough not to miss a symmetric body's
    # antisymmetric stiffest mode, as a uniform vector could
    start = np.random.default_rng(0).standard_normal(n)
    try:
        top = eigsh(mat, k=1, which="LA", tol=LANCZOS_TOL, v0=start, return_eigenvectors=False)
    except ArpackNoConvergence as exc:
        # Rare. Its converged estimate if it has one, else Gershgorin's bound (the largest absolute row sum):
        # it can only overstate the stiffness, so the step errs on the safe side, and it needs no dense matrix.
        if len(exc.eigenvalues):
            return float(np.max(exc.eigenvalues))
        return float(abs(mat).sum(axis=1).max())
    return float(top[-1])


def step_stability(spec: CreatureSpec, options: SimOptions | None = None) -> StepStability:
    """Estimate whether ``options.dt`` is a stable step for ``spec`` (module docstring: how)."""
    o = options or SimOptions()
    rows, cols, kv, cv = _triplets(spec, o)
    inv_sqrt_m = np.repeat(1.0 / np.sqrt(spec.masses), spec.dims)
    max_dt = max_stable_step(_largest_per_mass(rows, cols, kv, inv_sqrt_m),
                             _largest_per_mass(rows, cols, cv, inv_sqrt_m))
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
