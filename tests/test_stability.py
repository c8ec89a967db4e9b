"""The step-size estimate (crawlies.kernels.stability) against the linear-stability analysis of semi-implicit
Euler and against the simulator itself: just below the estimated limit a spring keeps oscillating, just
above it the same spring blows up."""

from __future__ import annotations

import math

import numpy as np
import pytest

from crawlies.creatures import BUILTIN_CREATURES, CreatureBuilder, load_creature
from crawlies.kernels.options import SimOptions
from crawlies.kernels.simulate import simulate
from crawlies.kernels.stability import max_stable_step, step_stability

# No gravity and a ground too soft to count: a pair of nodes in the air, held only by its spring.
AIR = dict(gravity=0.0, ground_stiffness=1e-9, ground_damping=0.0, max_distance=1e6, max_speed=1e6)


def _pair(stiffness: float, damping: float, masses=(0.1, 0.3)):
    b = CreatureBuilder(3, "pair")
    i = b.node((0.0, 5.0, 0.0), mass=masses[0])
    j = b.node((0.12, 5.0, 0.0), mass=masses[1])
    b.bone(i, j, stiffness=stiffness, rest_length=0.1, damping=damping)  # starts 20 % stretched
    return b.build()


def test_max_stable_step_solves_the_jury_criterion():
    """h² λ_K + 2 h λ_C = 4 at the returned step; undamped it is 2/ω; damping alone gives 2/λ_C."""
    for k, c in [(4e6, 0.0), (4e6, 900.0), (1e4, 50.0)]:
        h = max_stable_step(k, c)
        assert h * h * k + 2 * h * c == pytest.approx(4.0, rel=1e-12)
    assert max_stable_step(4e6, 0.0) == pytest.approx(2.0 / 2000.0)
    assert max_stable_step(0.0, 40.0) == pytest.approx(0.05) and max_stable_step(0.0, 0.0) == math.inf


@pytest.mark.parametrize("damping", [0.0, 20.0])
def test_one_spring_estimate_is_the_two_body_formula_and_the_simulator_agrees(damping):
    """For one spring the estimate is exact: λ = k (1/m_a + 1/m_b). The simulator (float32 kernels) keeps the
    stretched spring bounded at 0.95 × that step and lets it blow up at 1.05 ×."""
    k = 2.0e5
    spec = _pair(k, damping)
    inv = 1 / 0.1 + 1 / 0.3
    expected = max_stable_step(k * inv, damping * inv)
    est = step_stability(spec, SimOptions(dt=1e-3, **AIR))
    assert est.max_dt == pytest.approx(expected, rel=1e-9)
    assert est.element == "bone 0 (nodes 0-1)" and est.element_max_dt == pytest.approx(expected, rel=1e-12)
    for factor, stable in [(0.95, True), (1.05, False)]:
        opts = SimOptions(dt=factor * expected, **AIR)
        assert step_stability(spec, opts).stable is stable
        traj = simulate(spec, seconds=400 * opts.dt, options=opts, device="cpu", record_every=1)[0]
        p = traj.positions
        stretch = np.abs(np.linalg.norm(p[:, 1] - p[:, 0], axis=-1) - 0.1)
        if stable:
            assert not traj.failed and stretch.max() < 5 * stretch[0], stretch.max()
        else:
            assert traj.failed or stretch.max() > 1e3 * stretch[0], stretch.max()


def test_angular_spring_estimate_matches_the_simulator():
    """A hinge whose angular spring is far stiffer than its two soft bones (the ground too soft to count):
    nudged, its angle stays within a milliradian at 0.97 × the estimated step and swings through radians at
    1.03 × (the nonlinear joint saturates there instead of overflowing)."""
    b = CreatureBuilder(2, "hinge")
    p = [b.node(xy, mass=0.05) for xy in [(0.1, 5.0, 0.0), (0.0, 5.0, 0.0), (0.0, 5.1, 0.0)]]
    b.bone(p[0], p[1], stiffness=100.0, damping=0.0)
    b.bone(p[1], p[2], stiffness=100.0, damping=0.0)
    b.angular_spring(p[0], p[1], p[2], stiffness=30.0, damping=0.0)
    spec = b.build()
    est = step_stability(spec, SimOptions(**AIR))
    assert est.element == "angular spring 0 (nodes 0-1-2)" and est.element_kind == "angular spring"
    # the bones are 60 times softer, so the hinge's own limit is nearly the creature's
    assert est.max_dt == pytest.approx(est.element_max_dt, rel=0.01) and est.max_dt < est.element_max_dt
    for factor, stable in [(0.97, True), (1.03, False)]:
        opts = SimOptions(dt=factor * est.max_dt, **AIR)
        nudge = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.02, 0.0, 0.0]])
        traj = simulate(spec, seconds=300 * opts.dt, options=opts, device="cpu", record_every=1,
                        initial_velocities=nudge)[0]
        u = traj.positions[:, 0] - traj.positions[:, 1]
        w = traj.positions[:, 2] - traj.positions[:, 1]
        angle = np.arctan2(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0], (u * w).sum(-1))
        swing = np.abs(angle - angle[0]).max()
        assert (swing < 0.01) if stable else (swing > 1.0), (factor, swing)


@pytest.mark.parametrize("name", BUILTIN_CREATURES)
def test_every_builtin_creature_is_stable_at_the_default_step_and_its_limit_is_predictive(name):
    """Each built-in creature has a margin at the default 1 ms step; standing relaxed on the ground for 2 s it
    stays whole at 0.9 × its estimated limit and blows up at 1.5 × (the estimate is exact only for one
    element, but for these bodies it is within that bracket)."""
    spec = load_creature(name)
    est = step_stability(spec)
    assert est.stable and est.margin > 2.0, est.message()
    for factor, stable in [(0.9, True), (1.5, False)]:
        opts = SimOptions(dt=factor * est.max_dt)
        traj = simulate(spec, seconds=2.0, options=opts, device="cpu", record_every=50)[0]
        assert bool(traj.failed) is not stable, (factor, traj.failed_step)


def test_a_stiff_bone_is_named_as_the_culprit():
    spec = load_creature("worm-2d")
    stiff = spec.bones[3].__class__(**{**spec.bones[3].__dict__, "stiffness": 1e12})
    bad = spec.__class__(**{**spec.__dict__, "bones": (*spec.bones[:3], stiff, *spec.bones[4:])})
    est = step_stability(bad)
    assert not est.stable and est.element == f"bone 3 (nodes {stiff.a}-{stiff.b})" and est.element_kind == "bone"
    assert "raise its nodes' masses" in est.message()
    assert "blow up" in est.message() and "bone 3" in est.message()


def test_a_ground_too_stiff_for_the_step_is_named_as_the_culprit():
    """The contact law's per-kilogram stiffness limits the step on its own (h = 2/√k undamped). With a ground of
    10^8 N/m/kg (h√k = 10 at 1 ms) the ground is named, and the resting worm is thrown metres into the air (a
    one-sided contact spring bounces instead of diverging); at 10^6 (h√k = 1) it lies still."""
    spec = load_creature("worm-2d")
    for stiffness, stable in [(1e6, True), (1e8, False)]:
        opts = SimOptions(ground_stiffness=stiffness, ground_damping=0.0)
        est = step_stability(spec, opts)
        assert est.stable is stable
        traj = simulate(spec, seconds=1.0, options=opts, device="cpu", record_every=10)[0]
        top = float(traj.positions[:, :, 1].max())
        if stable:
            assert top < 0.085, top  # the worm's top rail rests at 0.08 m
        else:
            assert est.element.startswith("the ground contact") and est.element_kind == "ground" and top > 1.0, top
            assert "lower those [sim] settings" in est.message()
            assert est.element_max_dt == pytest.approx(2.0 / math.sqrt(1e8))


def test_a_stiff_claw_is_named_and_its_anchor_spring_counts_on_its_node():
    """A gripping claw's anchor spring adds k/m to its node's per-mass stiffness, in every direction."""
    b = CreatureBuilder(3, "gripper")
    i = b.node((0.0, 0.05, 0.0), mass=0.2)
    j = b.node((0.1, 0.05, 0.0), mass=0.2)
    b.bone(i, j)
    b.claw(j, strength=5.0, stiffness=4e6, damping=0.0)
    spec = b.build()
    est = step_stability(spec, SimOptions(**AIR))
    assert est.element == "claw 0 (node 1)" and est.element_kind == "claw"
    assert est.element_max_dt == pytest.approx(2.0 / math.sqrt(4e6 / 0.2))
    assert not est.stable and est.max_dt <= est.element_max_dt


@pytest.mark.parametrize("name", BUILTIN_CREATURES)
def test_the_bound_and_the_eigensolve_agree_and_the_matrices_are_the_elements_sum(name):
    """Large creatures get λ_K and λ_C from an upper bound instead of a dense eigensolve; on every built-in (damped,
    with claws, ground) it is never below the eigensolve and within 12 % of it, and K and C are symmetric positive
    semi-definite with each spring's k (or c) times (g gᵀ) summed in (checked on the first bone's block of K with
    its partner node: −Σ k û ûᵀ over the springs joining the two, the only elements coupling them)."""
    import crawlies.kernels.stability as stability

    spec = load_creature(name)
    lin = stability.linearise(spec)
    for values, node_values in ((lin.stiffness, lin.node_stiffness), (lin.damping, lin.node_damping)):
        exact = stability.largest_per_mass_exact(lin, values, node_values)
        bound = stability.largest_per_mass_bound(lin, values, node_values)
        assert exact > 0 and exact <= bound < 1.12 * exact, (bound / exact)
    k_mat, c_mat = stability.linearised_matrices(spec)
    for mat in (k_mat, c_mat):
        np.testing.assert_allclose(mat, mat.T, atol=1e-9 * abs(mat).max())
        assert np.linalg.eigvalsh(mat)[0] > -1e-9 * abs(mat).max()
    d = spec.dims
    q = spec.rest_positions[:, :d]
    bone = spec.bones[0]
    assert not spec.angular_springs  # which would couple the two nodes as well
    expected = np.zeros((d, d))
    for s in [*spec.bones, *spec.muscles]:
        if {s.a, s.b} == {bone.a, bone.b}:
            u = (q[s.b] - q[s.a]) / np.linalg.norm(q[s.b] - q[s.a])
            expected -= s.stiffness * np.outer(u, u)
    block = k_mat[bone.a * d : (bone.a + 1) * d, bone.b * d : (bone.b + 1) * d]
    np.testing.assert_allclose(block, expected, rtol=1e-12, atol=1e-9)
    assert abs(expected).max() > 0


def test_a_large_creature_uses_the_bound_and_stays_within_the_exact_step(monkeypatch):
    """Past DENSE_DOFS coordinates the estimate takes the bound (the dense eigensolve grows with the cube of the
    node count): no dense eigensolve runs, and its largest stable step is at most the dense path's and within
    10 % of it, naming the same stiffest element."""
    import crawlies.kernels.stability as stability

    b = CreatureBuilder(3, "chain")
    rng = np.random.default_rng(2)
    for i in range(400):  # a zig-zag chain with random masses and stiffnesses: no two modes alike
        b.node((0.05 * i, 0.1 + 0.03 * (i % 2), 0.02 * rng.standard_normal()), mass=float(rng.uniform(0.05, 0.2)))
        if i:
            b.bone(i - 1, i, stiffness=float(rng.uniform(1e3, 1e4)), damping=float(rng.uniform(0.0, 5.0)))
        if i > 1:
            b.muscle(i - 2, i)
    spec = b.build()
    assert spec.node_count * 3 > stability.DENSE_DOFS
    dense_solves = []
    real = np.linalg.eigvalsh
    monkeypatch.setattr(np.linalg, "eigvalsh", lambda a: dense_solves.append(a.shape) or real(a))
    fast = step_stability(spec)
    assert dense_solves == [] and fast.method == "bound"
    monkeypatch.setattr(stability, "DENSE_DOFS", 10**6)
    exact = step_stability(spec)
    assert dense_solves == [(1200, 1200)] * 2 and exact.method == "eigensolve"
    assert 0.9 * exact.max_dt < fast.max_dt <= exact.max_dt and fast.element == exact.element
