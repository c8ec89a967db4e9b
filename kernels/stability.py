"""Will the explicit step stay stable for this creature? A linear-stability estimate of the largest time step.

The simulator integrates with semi-implicit (symplectic) Euler: v += h · M⁻¹ f(q, v), then q += h · v.
Linearised about the rest pose, f ≈ −K δq − C δv, and for one mode with stiffness λ_K = ω² and damping
λ_C (both per unit mass) the step's amplification matrix has trace 2 − h²λ_K − hλ_C and determinant
1 − hλ_C, so by the Jury criterion it is stable exactly when

    h² λ_K + 2 h λ_C < 4.

For many modes the step is stable when the largest eigenvalue of M⁻¹(h²K + 2hC) is below 4, and it is below
h²λ_K + 2hλ_C with λ_K, λ_C the largest eigenvalues of M⁻¹K and M⁻¹C: applying the criterion to those (or to
any upper bounds of them) errs only on the safe side. For a single spring it is exact.

This module builds K and C of the creature at rest — bones and muscles along their axes, angular springs
through the joint angle's gradient, every node pressed into the ground (the contact law's per-kilogram
stiffness and damping), every claw gripping (its anchor spring) and the air's drag — and takes λ_K and λ_C
from a dense eigensolve up to :data:`DENSE_DOFS` coordinates (exact; its cost grows with the cube of the node
count) and from :func:`largest_per_mass_bound` beyond (a rigorous upper bound whose cost grows with the element
count). Friction needs no term: the contact law clamps it so it never reverses a node within a step. Muscles
keep their stiffness whatever their commanded length, but a controller that holds them far from rest deforms
the body and puts its muscles under tension, which moves the limit: with every muscle held fully contracted
(or extended) for 2 s, quadruped-3d and crab-3d blew up from 0.97× their estimated step (relaxed, every
built-in stays whole at 1.02×, and most to 1.1-1.27×). Keep a margin of a few per cent.

An estimate is only as good as its arithmetic. The kernels run in float32, so a creature or a setting that
float32 cannot hold (a mass of 1e-300 is 0 there, a damping of 1e200 is inf) fails at its first step whatever
the estimate says, and an estimate that overflows says nothing. Such an estimate is returned *untrusted*
(:attr:`StepStability.untrusted`, naming the element and field), and is never :attr:`~StepStability.stable`.
:func:`rest_pose_problem` checks the other way a creature fails at its first step: a rest pose that is far
from rest (a spring stretched to many times its length, a node buried in the ground, a node past the
failure bound).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.spec import Bone, CreatureSpec, Muscle
from crawlies.kernels.options import SimOptions

#: The largest float32 [-]: a parameter beyond it is inf in the kernels.
FLOAT32_MAX = float(np.finfo(np.float32).max)
#: The smallest normal float32 [-]: a mass below it is 0 (or loses its precision) in the kernels, which divide by it.
FLOAT32_TINY = float(np.finfo(np.float32).tiny)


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
        untrusted: Empty for an estimate to go by; else why it cannot be trusted (a value float32 cannot hold,
            an overflow), naming the element and field. An untrusted estimate is never :attr:`stable`.
        method: How λ_K and λ_C were found: ``"eigensolve"`` (exact) or ``"bound"`` (an upper bound).
    """

    dt: float
    max_dt: float
    element: str
    element_max_dt: float
    element_kind: str = "none"
    untrusted: str = ""
    method: str = "eigensolve"

    @property
    def trusted(self) -> bool:
        return not self.untrusted

    @property
    def stable(self) -> bool:
        return self.trusted and self.dt < self.max_dt

    @property
    def margin(self) -> float:
        """``max_dt / dt``: above 1 the step is stable; how many times smaller than the limit it is."""
        return self.max_dt / self.dt

    def message(self) -> str:
        """One line: the verdict, with the stiffest element when unstable (or why it cannot be trusted)."""
        if not self.trusted:
            return (f"the stable-step estimate cannot be trusted: {self.untrusted}; the simulation would most "
                    "likely fail at its first step")
        if self.stable:
            return f"stable step up to about {self.max_dt:.3g} s ({self.margin:.3g}× the time step of {self.dt:g} s)"
        fix = ("lower those [sim] settings" if self.element_kind == "ground" else
               "lower its stiffness or damping, raise its nodes' masses")
        return (f"the time step of {self.dt:g} s is above this creature's stable step, about {self.max_dt:.3g} s: "
                f"the simulation would blow up (or, on the ground, bounce); its stiffest element is {self.element} "
                f"(stable alone up to {self.element_max_dt:.3g} s): {fix}, or simulate with a smaller [sim] dt")


def max_stable_step(stiffness, damping):
    """The largest h with h² · ``stiffness`` + 2 h · ``damping`` < 4 (both per unit mass, ≥ 0) [s].

    Written as 4 / (√(c² + 4k) + c), which has no cancellation for heavy damping and is 2/c without stiffness;
    floats or arrays.
    """
    k, c = np.asarray(stiffness, dtype=np.float64), np.asarray(damping, dtype=np.float64)
    with np.errstate(divide="ignore", over="ignore"):
        h = 4.0 / (np.hypot(c, 2.0 * np.sqrt(k)) + c)
    return float(h) if h.ndim == 0 else h


#: Degrees of freedom up to which λ_K and λ_C come from a dense eigensolve (exact, and quick at this size);
#: larger creatures use :func:`largest_per_mass_bound`, whose cost grows with the element count.
DENSE_DOFS = 1000
#: Rounds of :func:`largest_per_mass_bound`'s refinement: each costs one pass over the elements; most of the gain
#: comes in the first ten (on the built-ins the bound ends within 0.5-12 % of the exact λ).
BOUND_REFINEMENTS = 30


@dataclass(frozen=True)
class Linearised:
    """K and C of a creature at rest, element by element: each element adds ``k g gᵀ`` to K and ``c g gᵀ`` to C,
    where g is the gradient of its length (or angle) with respect to its (up to three) nodes' coordinates; the
    ground, claws and the air add to each node's own coordinates.

    Attributes:
        nodes: Node indices of each element, shape (E, 3) (a spring's third slot repeats its first, with g = 0).
        gradients: g per node slot, shape (E, 3, dims) [1 (springs), 1/m (angular springs)].
        stiffness: Each element's stiffness, shape (E,) [N/m or N m/rad].
        damping: Each element's damping, shape (E,) [N s/m or N m s/rad].
        node_stiffness: The ground's and the claws' stiffness on each coordinate, shape (n, dims) [N/m].
        node_damping: The ground's, the claws' and the air's damping on each coordinate, shape (n, dims) [N s/m].
        masses: Node masses, shape (n,) [kg].
    """

    nodes: NDArray[np.int64]
    gradients: NDArray[np.float64]
    stiffness: NDArray[np.float64]
    damping: NDArray[np.float64]
    node_stiffness: NDArray[np.float64]
    node_damping: NDArray[np.float64]
    masses: NDArray[np.float64]


def linearise(spec: CreatureSpec, options: SimOptions | None = None) -> Linearised:
    """The creature's K and C at rest, element by element (see :class:`Linearised`)."""
    o = options or SimOptions()
    d, n = spec.dims, spec.node_count
    q = spec.rest_positions[:, :d]
    springs: list[Bone | Muscle] = [*spec.bones, *spec.muscles]
    ends = np.array([(s.a, s.b, s.a) for s in springs], dtype=np.int64).reshape(-1, 3)
    u = q[ends[:, 1]] - q[ends[:, 0]]
    u = u / np.maximum(np.linalg.norm(u, axis=1), 1e-12)[:, None]
    spring_g = np.stack([-u, u, np.zeros_like(u)], axis=1)
    joints = np.array([(a.a, a.b, a.c) for a in spec.angular_springs], dtype=np.int64).reshape(-1, 3)
    ga, gc = _angle_gradients(q[joints[:, 0]] - q[joints[:, 1]], q[joints[:, 2]] - q[joints[:, 1]])
    joint_g = np.stack([ga, -(ga + gc), gc], axis=1)
    masses = spec.masses
    node_k, node_c = np.zeros((n, d)), np.full((n, d), 0.0) + (masses * o.air_damping)[:, None]
    node_k[:, 1] += masses * o.ground_stiffness  # pressed into the ground: stiffness and damping per kilogram
    node_c[:, 1] += masses * o.ground_damping
    for claw in spec.claws:  # gripping: an isotropic anchor spring
        node_k[claw.node] += claw.stiffness
        node_c[claw.node] += claw.damping
    return Linearised(
        np.concatenate([ends, joints]), np.concatenate([spring_g, joint_g]),
        np.array([s.stiffness for s in springs] + [a.stiffness for a in spec.angular_springs], dtype=np.float64),
        np.array([s.damping for s in springs] + [a.damping for a in spec.angular_springs], dtype=np.float64),
        node_k, node_c, masses)


def _angle_gradients(u: NDArray, v: NDArray) -> tuple[NDArray, NDArray]:
    """Gradients of the angles between arms u and v, shape (E, dims) each, with respect to their ends (as
    ``physics.joint_angle``: 2D signed, 3D unsigned and zero at a straight joint)."""
    if u.shape[-1] == 2:
        lu2 = np.maximum((u * u).sum(-1), 1e-12)[:, None]
        lv2 = np.maximum((v * v).sum(-1), 1e-12)[:, None]
        return np.stack([u[:, 1], -u[:, 0]], -1) / lu2, np.stack([-v[:, 1], v[:, 0]], -1) / lv2
    lu = np.maximum(np.linalg.norm(u, axis=-1), 1e-12)[:, None]  # a zero arm (only in an unvalidated spec): no NaN
    lv = np.maximum(np.linalg.norm(v, axis=-1), 1e-12)[:, None]
    uh, vh = u / lu, v / lv
    c = np.clip((uh * vh).sum(-1, keepdims=True), -1.0, 1.0)
    sn = np.sqrt(np.maximum(1.0 - c * c, 0.0))
    straight = sn <= 1e-6  # the simulator's gradient is zero there
    sn = np.where(straight, 1.0, sn)
    return (np.where(straight, 0.0, (uh * c - vh) / (lu * sn)), np.where(straight, 0.0, (vh * c - uh) / (lv * sn)))


def linearised_matrices(spec: CreatureSpec, options: SimOptions | None = None) -> tuple[NDArray, NDArray]:
    """(K, C) of the creature at rest, each (dims · nodes)² [N/m, N s/m]: coordinates x, y (, z) per node."""
    lin = linearise(spec, options)
    return _dense(lin, lin.stiffness, lin.node_stiffness), _dense(lin, lin.damping, lin.node_damping)


def _dense(lin: Linearised, values: NDArray, node_values: NDArray) -> NDArray:
    """The matrix Σ_e values_e g_e g_eᵀ + diag(node_values), (dims · nodes)²."""
    n, d = node_values.shape
    coords = (lin.nodes[:, :, None] * d + np.arange(d)).reshape(len(lin.nodes), -1)  # (E, 3 d)
    g = lin.gradients.reshape(len(lin.nodes), -1)
    mat = np.zeros((n * d, n * d))
    np.add.at(mat, (coords[:, :, None], coords[:, None, :]), values[:, None, None] * g[:, :, None] * g[:, None, :])
    mat[np.arange(n * d), np.arange(n * d)] += node_values.ravel()
    return mat


def largest_per_mass_exact(lin: Linearised, values: NDArray, node_values: NDArray) -> float:
    """λ_max of M⁻¹ A (A = Σ_e values_e g_e g_eᵀ + diag(node_values)) by a dense eigensolve of M^-1/2 A M^-1/2."""
    inv_sqrt_m = np.repeat(1.0 / np.sqrt(lin.masses), node_values.shape[1])
    scaled = _dense(lin, values, node_values) * inv_sqrt_m[:, None] * inv_sqrt_m[None, :]
    return float(np.linalg.eigvalsh(scaled)[-1]) if scaled.any() else 0.0


def largest_per_mass_bound(lin: Linearised, values: NDArray, node_values: NDArray, *,
                           refinements: int = BOUND_REFINEMENTS) -> float:
    """An upper bound on λ_max of M⁻¹ A (A = Σ_e values_e g_e g_eᵀ + diag(node_values)) in O(elements) per round.

    Each element's quadratic form is split among its nodes by Cauchy–Schwarz: with shares s_e,i > 0 summing to
    1 over the element's nodes, (Σ_i g_e,iᵀ x_i)² ≤ Σ_i (g_e,iᵀ x_i)² / s_e,i, so xᵀ A x ≤ Σ_i x_iᵀ D_i x_i with
    the node blocks D_i = Σ_e values_e g_e,i g_e,iᵀ / s_e,i + diag(node_values_i), and λ_max(M⁻¹A) ≤
    max_i λ_max(D_i) / m_i for any shares. Shares proportional to node weights w (first the masses, which makes
    one spring's bound exact) are then refined: each round lowers the weight of nodes whose bound is below the
    largest, shifting their elements' load to the nodes that limit it, and keeps the least bound seen.
    """
    n, d = node_values.shape
    slots = lin.nodes.ravel()
    g = lin.gradients.reshape(-1, d)
    present = ((g * g).sum(-1) > 0.0) & np.repeat(values > 0.0, 3)
    upper = np.triu_indices(d)
    outer = (g[:, :, None] * g[:, None, :])[:, upper[0], upper[1]]  # (3 E, d(d+1)/2)
    diagonal = np.zeros((n, len(upper[0])))
    diagonal[:, upper[0] == upper[1]] = node_values
    weight, best = lin.masses.copy(), math.inf
    for _ in range(refinements + 1):
        slot_weight = np.where(present, weight[slots], 0.0).reshape(-1, 3)
        total = slot_weight.sum(axis=1, keepdims=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            load = np.where(present.reshape(-1, 3), values[:, None] * total / slot_weight, 0.0).ravel()
        blocks = diagonal + np.stack([np.bincount(slots, load * outer[:, j], minlength=n)
                                      for j in range(outer.shape[1])], axis=1)
        per_node = _symmetric_largest(blocks, d) / lin.masses
        top = float(per_node.max())
        best = min(best, top)
        if not top > 0.0 or not math.isfinite(top):
            break
        weight = weight * np.sqrt(per_node / top + 1e-6)
    return best


def _symmetric_largest(blocks: NDArray, d: int) -> NDArray:
    """An upper bound on the largest eigenvalue of each symmetric d × d matrix given by its upper triangle, row by
    row, shape (n, d(d+1)/2): the closed form, raised by 1e-6 of the matrix' scale to cover its rounding (near a
    double largest eigenvalue the arccos loses half the digits)."""
    if d == 2:
        a, b, c = blocks.T
        mid, half = (a + c) / 2.0, np.hypot((a - c) / 2.0, b)
        return mid + half + 1e-6 * (np.abs(mid) + half)
    a11, a12, a13, a22, a23, a33 = blocks.T
    q = (a11 + a22 + a33) / 3.0
    off = a12 * a12 + a13 * a13 + a23 * a23
    p = np.sqrt(((a11 - q) ** 2 + (a22 - q) ** 2 + (a33 - q) ** 2 + 2.0 * off) / 6.0)
    safe = np.where(p > 0.0, p, 1.0)
    b11, b22, b33 = (a11 - q) / safe, (a22 - q) / safe, (a33 - q) / safe
    b12, b13, b23 = a12 / safe, a13 / safe, a23 / safe
    det = b11 * (b22 * b33 - b23 * b23) - b12 * (b12 * b33 - b23 * b13) + b13 * (b12 * b23 - b22 * b13)
    phi = np.arccos(np.clip(det / 2.0, -1.0, 1.0)) / 3.0
    largest = q + 2.0 * p * np.cos(phi)  # the eigenvalues are q + 2p cos(phi + 2πk/3)
    return largest + 1e-6 * (np.abs(q) + 2.0 * p)


def step_stability(spec: CreatureSpec, options: SimOptions | None = None) -> StepStability:
    """Estimate whether ``options.dt`` is a stable step for ``spec`` (module docstring: how).

    Its cost grows with the element count beyond :data:`DENSE_DOFS` coordinates. A spec or setting the float32
    kernels cannot hold, or an estimate that overflows, gives an untrusted result (never stable).
    """
    o = options or SimOptions()
    unrepresentable = _float32_problem(spec, o)
    if unrepresentable:
        return StepStability(float(o.dt), math.nan, "none", math.nan, untrusted=unrepresentable, method="none")
    lin = linearise(spec, o)
    dense = spec.node_count * spec.dims <= DENSE_DOFS
    largest = largest_per_mass_exact if dense else largest_per_mass_bound
    with np.errstate(over="ignore", invalid="ignore"):
        try:
            lam_k = largest(lin, lin.stiffness, lin.node_stiffness)
            lam_c = largest(lin, lin.damping, lin.node_damping)
        except np.linalg.LinAlgError:  # a NaN that slipped through: no eigenvalues to go by
            lam_k = lam_c = math.nan
        max_dt = max_stable_step(lam_k, lam_c)
        kind, element, element_dt = _stiffest_element(spec, lin, o)
    untrusted = ""
    if not (math.isfinite(lam_k) and math.isfinite(lam_c) and lam_k >= 0.0 and lam_c >= 0.0 and max_dt > 0.0):
        untrusted = (f"its arithmetic overflowed or failed (largest stiffness per mass {lam_k:.3g} 1/s², damping per "
                     f"mass {lam_c:.3g} 1/s; the stiffest element is {element})")
    return StepStability(float(o.dt), float(max_dt), element, float(element_dt), kind, untrusted,
                         "eigensolve" if dense else "bound")


def _stiffest_element(spec: CreatureSpec, lin: Linearised, o: SimOptions) -> tuple[str, str, float]:
    """(kind, phrase, own largest stable step [s]) of the element whose mode, alone, allows the smallest step.

    An element's own mode has stiffness and damping per unit mass k and c times gᵀ M⁻¹ g. Ties go to the first,
    in the order bones, muscles, claws, angular springs, the ground.
    """
    inv = ((lin.gradients ** 2).sum(-1) / lin.masses[lin.nodes]).sum(-1)
    own = max_stable_step(lin.stiffness * inv, lin.damping * inv)
    bones, springs = len(spec.bones), spec.spring_count
    claw_nodes = np.array([c.node for c in spec.claws], dtype=np.int64)
    claw_inv = 1.0 / lin.masses[claw_nodes]
    claw_own = max_stable_step(np.array([c.stiffness for c in spec.claws]) * claw_inv,
                               np.array([c.damping for c in spec.claws]) * claw_inv)
    best = ("none", "none", math.inf)
    groups = (("bone", own[:bones]), ("muscle", own[bones:springs]), ("claw", claw_own),
              ("angular spring", own[springs:]))
    for kind, steps in groups:
        if len(steps) and steps.min() < best[2]:
            i = int(np.argmin(steps))
            if kind == "claw":
                name = f"claw {i} (node {spec.claws[i].node})"
            elif kind == "angular spring":
                a = spec.angular_springs[i]
                name = f"angular spring {i} (nodes {a.a}-{a.b}-{a.c})"
            else:
                s = (spec.bones if kind == "bone" else spec.muscles)[i]
                name = f"{kind} {i} (nodes {s.a}-{s.b})"
            best = (kind, name, float(steps[i]))
    ground = max_stable_step(o.ground_stiffness, o.ground_damping)  # the contact law: per kilogram on every node
    if ground < best[2]:
        best = ("ground", f"the ground contact ([sim] ground_stiffness {o.ground_stiffness:g}, ground_damping "
                f"{o.ground_damping:g}, per kg)", ground)
    return best


def _float32_problem(spec: CreatureSpec, o: SimOptions) -> str:
    """Why the float32 kernels cannot hold this creature or these settings (the first element and field found),
    or ``""``: a value that is not a finite float32 (caps excepted: inf means none there), or a mass or setting
    the kernels divide by that is not a positive normal float32."""
    for element, fld, values, divisor in _float32_columns(spec, o):
        cap = fld in ("max_force", "max_torque")
        with np.errstate(invalid="ignore"):
            bad = ~(np.abs(values) <= FLOAT32_MAX) & ~(cap & (values == math.inf))
            if divisor:
                bad |= ~(values >= FLOAT32_TINY)
        hits = np.flatnonzero(bad)
        if hits.size:
            k = int(hits[0])
            value = float(values[k])
            where = element if element == "[sim]" else f"{element} {k // 3 if fld == 'position' else k}"
            if divisor and value <= 0.0:
                why = "not positive, and the kernels divide by it"
            elif divisor and value < FLOAT32_TINY:
                why = f"below float32's smallest normal number ({FLOAT32_TINY:.3g}), and the kernels divide by it"
            else:
                why = f"not a finite float32 (at most {FLOAT32_MAX:.3g} in magnitude): it is inf or NaN in the kernels"
            return f"{where}: field '{fld}' = {value:g} is {why}"
    return ""


def _float32_columns(spec: CreatureSpec, o: SimOptions) -> list[tuple[str, str, NDArray, bool]]:
    """(element kind, field, values, whether the kernels divide by it) for every float the kernels read."""
    def column(items, fld: str) -> NDArray:
        return np.array([getattr(item, fld) for item in items], dtype=np.float64)

    out = [("node", "position", np.array([n.position for n in spec.nodes], dtype=np.float64).ravel(), False),
           ("node", "mass", column(spec.nodes, "mass"), True)]
    out += [("node", fld, column(spec.nodes, fld), False) for fld in ("radius", "friction")]
    for kind, items, extra in (("bone", spec.bones, ()),
                               ("muscle", spec.muscles, ("min_ratio", "max_ratio", "time_constant", "max_force"))):
        out += [(kind, fld, column(items, fld), False) for fld in ("rest_length", "stiffness", "damping", *extra)]
    out += [("angular spring", fld, column(spec.angular_springs, fld), False)
            for fld in ("target", "stiffness", "damping", "range", "max_torque")]
    out += [("claw", fld, column(spec.claws, fld), False) for fld in ("strength", "stiffness", "damping")]
    def numeric(value: object) -> bool:
        return isinstance(value, int | float) and not isinstance(value, bool)

    settings = [(f.name, getattr(o, f.name)) for f in fields(o) if f.name != "control_every"]
    settings += [(f"terrain.{f.name}", getattr(o.terrain, f.name)) for f in fields(o.terrain)]
    divisors = ("dt", "friction_velocity", "terrain.width")
    out += [("[sim]", name, np.array([float(value)]), name in divisors) for name, value in settings if numeric(value)]
    return out


def rest_pose_problem(spec: CreatureSpec, options: SimOptions | None = None) -> str:
    """Why a simulation of ``spec`` from its rest pose fails at its first steps whatever the time step, or ``""``.

    Two ways: a node rests past ``[sim] max_distance`` (the failure bound), or the rest pose stores so much
    elastic energy (springs stretched or angles bent away from their rest values, nodes buried in the ground)
    that, released into the lightest node, it could throw it past ``[sim] max_speed``. The elastic energy of
    a capped spring (or angular spring) grows linearly beyond its cap. Gravity is left out: it cannot throw a
    node far from a height within the failure bound. O(elements).
    """
    o = options or SimOptions()
    reach = np.linalg.norm(spec.rest_positions, axis=1)
    far = int(np.argmax(reach))
    if not reach[far] < o.max_distance:
        return (f"node {far} rests {reach[far]:.3g} m from the origin, not within [sim] max_distance "
                f"{o.max_distance:g} m, so the world fails at its first step")
    energies = _rest_energies(spec, o)
    total = sum(float(e.sum()) for _, e, _ in energies)
    speed = math.sqrt(2.0 * total / float(spec.masses.min())) if total > 0.0 else 0.0
    if not speed < o.max_speed:
        kind, e, what = max(energies, key=lambda item: float(item[1].max(initial=0.0)))
        k = int(np.argmax(e))
        return (f"its rest pose is far from rest: it stores {total:.3g} J of elastic energy (the most, {e[k]:.3g} J, "
                f"in {kind} {k}, {what(k)}), enough to throw its lightest node at up to {speed:.3g} m/s, past "
                f"[sim] max_speed {o.max_speed:g} m/s: give the elements rest lengths and angles near the pose's, "
                "and rest the nodes on the ground rather than in it")
    return ""


def _rest_energies(spec: CreatureSpec, o: SimOptions) -> list[tuple[str, NDArray, Callable[[int], str]]]:
    """(element kind, elastic energy of each element at the rest pose [J], a phrase for element k's state) for
    bones, muscles, angular springs and the ground contact (per node)."""
    d, q = spec.dims, spec.rest_positions

    def capped(stiffness: NDArray, stretch: NDArray, cap: NDArray) -> NDArray:
        # ½ k x² up to the cap's stretch F/k, then F per unit of further stretch
        x = np.abs(stretch)
        x_cap = np.minimum(x, cap / stiffness)
        beyond = x > x_cap  # only there: an uncapped spring's inf × 0 would be NaN
        energy = 0.5 * stiffness * x_cap * x_cap
        energy[beyond] += cap[beyond] * (x - x_cap)[beyond]
        return energy

    def column(items, fld: str, default: float = math.nan) -> NDArray:
        return np.array([getattr(item, fld, default) for item in items], dtype=np.float64)

    out: list[tuple[str, NDArray, Callable[[int], str]]] = []
    groups: tuple[tuple[str, Sequence[Bone | Muscle]], ...] = (("bone", spec.bones), ("muscle", spec.muscles))
    for kind, items in groups:
        ends = np.array([(s.a, s.b) for s in items], dtype=np.int64).reshape(-1, 2)
        length, rest = np.linalg.norm(q[ends[:, 1]] - q[ends[:, 0]], axis=1), column(items, "rest_length")
        energy = capped(column(items, "stiffness"), length - rest, column(items, "max_force", math.inf))
        out.append((kind, energy, _stretch_phrase(length, rest)))
    joints = spec.angular_springs
    idx = np.array([(a.a, a.b, a.c) for a in joints], dtype=np.int64).reshape(-1, 3)
    bend = _joint_angles(q[idx[:, 0], :d] - q[idx[:, 1], :d], q[idx[:, 2], :d] - q[idx[:, 1], :d]) - column(
        joints, "target")
    out.append(("angular spring", capped(column(joints, "stiffness"), bend, column(joints, "max_torque")),
                lambda k: f"bent {bend[k]:.3g} rad from its target"))
    with np.errstate(over="ignore"):  # a step terrain's logistic far from its edge
        ground = o.terrain.height_at(q[:, 0])
    depth = np.maximum(ground + column(spec.nodes, "radius") - q[:, 1], 0.0)
    out.append(("node", 0.5 * spec.masses * o.ground_stiffness * depth * depth,
                lambda k: f"{depth[k]:.3g} m into the ground"))
    return out


def _stretch_phrase(length: NDArray, rest: NDArray) -> Callable[[int], str]:
    return lambda k: f"{length[k]:.3g} m long at rest_length {rest[k]:.3g} m"


def _joint_angles(u: NDArray, v: NDArray) -> NDArray:
    """Angles between arms u and v [rad], shape (E,), as ``physics.joint_angle``: 2D signed in [0, 2π), 3D
    unsigned in [0, π]."""
    if u.shape[-1] == 2:
        return np.arctan2(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0], (u * v).sum(-1)) % (2.0 * math.pi)
    cos = (u * v).sum(-1) / np.maximum(np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1), 1e-300)
    return np.arccos(np.clip(cos, -1.0, 1.0))
