"""Extreme values and large bodies (issue 28, item 5): the stable-step estimate is a rigorous bound whose cost grows
with the element count, an estimate float32 cannot back is flagged and `validate` exits non-zero for it, values
the float32 kernels cannot hold are refused with their element and field, and no mutated built-in file that
`validate` passes fails at its first steps."""

from __future__ import annotations

import copy
import dataclasses
import math
import random
import tomllib

import numpy as np
import pytest
import tomli_w

from crawlies.cli import main
from crawlies.creatures import CreatureBuilder, load_creature
from crawlies.creatures.format import creature_file_text, save_creature, spec_from_dict, spec_to_dict
from crawlies.creatures.library import DATA_DIR
from crawlies.creatures.spec import CreatureFormatError, coincident_pair
from crawlies.kernels import stability
from crawlies.kernels.options import SimOptions
from crawlies.kernels.simulate import simulate
from crawlies.kernels.stability import max_stable_step, rest_pose_problem, step_stability

# No gravity and a ground too soft to count: a body in the air, held only by its own elements.
AIR = dict(gravity=0.0, ground_stiffness=1e-9, ground_damping=0.0, max_distance=1e6, max_speed=1e6)


def _random_creature(rng: np.random.Generator, *, damped: bool = True, angular: bool = True):
    """A connected random body: masses over three decades, stiffnesses over five, a spanning tree of bones plus
    extra bones and muscles, angular springs and claws, lying high above the ground."""
    dims = int(rng.choice([2, 3]))
    n = int(rng.integers(3, 12))
    b = CreatureBuilder(dims, "random")
    for _ in range(n):
        position = rng.uniform(-0.3, 0.3, 3) + np.array([0.0, 5.0, 0.0])
        b.node(tuple(position[:dims]), mass=float(10 ** rng.uniform(-2, 1)))

    def spring(kind, i: int, j: int) -> None:
        damping = float(rng.uniform(0, 30)) if damped else 0.0
        kind(i, j, stiffness=float(10 ** rng.uniform(1, 6)), damping=damping)

    for i in range(1, n):
        spring(b.bone, i, int(rng.integers(0, i)))
    for _ in range(int(rng.integers(0, 2 * n))):
        i, j = (int(x) for x in rng.choice(n, 2, replace=False))
        spring(b.bone if rng.random() < 0.5 else b.muscle, i, j)
    for _ in range(int(rng.integers(0, n)) if angular else 0):
        i, j, k = (int(x) for x in rng.choice(n, 3, replace=False))
        b.angular_spring(i, j, k, stiffness=float(10 ** rng.uniform(-1, 3)),
                         damping=float(rng.uniform(0, 2)) if damped else 0.0)
    for node in rng.choice(n, int(rng.integers(0, 3)), replace=False):
        b.claw(int(node), 10.0, stiffness=float(10 ** rng.uniform(1, 5)), damping=float(rng.uniform(0, 20)) * damped)
    return b.build()


def test_the_bound_is_never_below_the_largest_eigenvalue_of_random_creatures():
    """On 200 random bodies (2D and 3D, angular springs, claws, ground) the bound on λ_max(M⁻¹K) and λ_max(M⁻¹C)
    is at least the dense eigensolve's, refined or not, and within 3× of it; the estimate it gives is never
    above the eigensolve's step."""
    rng = np.random.default_rng(28)
    worst = 0.0
    for _ in range(200):
        spec = _random_creature(rng)
        options = SimOptions(ground_stiffness=float(10 ** rng.uniform(2, 6)), ground_damping=float(rng.uniform(0, 300)),
                             air_damping=float(rng.uniform(0, 5)))
        lin = stability.linearise(spec, options)
        for values, node_values in ((lin.stiffness, lin.node_stiffness), (lin.damping, lin.node_damping)):
            exact = stability.largest_per_mass_exact(lin, values, node_values)
            for rounds in (0, stability.BOUND_REFINEMENTS):
                bound = stability.largest_per_mass_bound(lin, values, node_values, refinements=rounds)
                assert bound >= exact * (1 - 1e-12), (rounds, bound, exact)
            worst = max(worst, bound / exact)
    assert worst < 3.0, worst


def test_the_estimate_is_conservative_against_the_simulator(monkeypatch):
    """Random damped bodies in the air, nudged, at 0.98 × the estimated stable step, by the bound and by the
    eigensolve: every one stays whole and its speed bounded over 400 steps. The same kind of bodies undamped and
    without angular springs (where the criterion is exact) blow up at 1.1 × the eigensolve's step, so the check
    can tell."""
    rng = np.random.default_rng(5)
    for dense_dofs in (0, 10**6):  # 0: every creature takes the bound
        monkeypatch.setattr(stability, "DENSE_DOFS", dense_dofs)
        for _ in range(5):
            spec = _random_creature(rng, angular=bool(rng.random() < 0.5))
            spec = dataclasses.replace(spec, claws=())  # open claws exert nothing: the estimate's grip is not there
            nudge = rng.normal(0.0, 0.01, (spec.node_count, 3))
            opts = SimOptions(dt=0.98 * step_stability(spec, SimOptions(**AIR)).max_dt, **AIR)
            traj = simulate(spec, seconds=400 * opts.dt, options=opts, device="cpu", record_every=1,
                            initial_velocities=nudge)[0]
            speed = np.abs(np.diff(traj.positions, axis=0)).max() / opts.dt
            assert not traj.failed and speed < 20 * np.abs(nudge).max(), speed
    blown = 0
    while blown < 5:
        spec = dataclasses.replace(_random_creature(rng, damped=False, angular=False), claws=())
        nudge = rng.normal(0.0, 0.01, (spec.node_count, 3))
        dt = 1.1 * step_stability(spec, SimOptions(**AIR)).max_dt
        if dt > 0.01:  # too soft for SimOptions' largest step
            continue
        blown += 1
        opts = SimOptions(dt=dt, **AIR)
        traj = simulate(spec, seconds=400 * opts.dt, options=opts, device="cpu", record_every=1,
                        initial_velocities=nudge)[0]
        assert traj.failed or np.abs(np.diff(traj.positions, axis=0)).max() / opts.dt > 1e3


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_100k_node_chain_is_built_validated_and_estimated():
    """A 100,000-node chain (200,000 springs) built with the builder, validated and estimated: the coincident-node
    check and the estimate grow as n log n and n (the old all-pairs check and Lanczos iteration took minutes at
    this size), the estimate is the bound, stable at 1 ms, and the chain is at rest."""
    b = CreatureBuilder(3, "chain")
    for i in range(100_000):
        b.node((0.005 * i, 0.1 + 0.003 * (i % 2), 0.0), mass=0.1)  # 500 m long: within max_distance
        if i:
            b.bone(i - 1, i)
        if i > 1:
            b.muscle(i - 2, i)
    spec = b.build()
    est = step_stability(spec)
    assert est.method == "bound" and est.stable and 3.0 < est.margin < 6.0, est.message()
    assert rest_pose_problem(spec) == ""


def test_coincident_pair_is_the_all_pairs_answer():
    """The grid search names the same pair as comparing all pairs (first by index, then partner) on 2,000
    random point sets, 2D and 3D, dense and sparse; a line of 200,000 points has none; a pile of identical
    points gives its first two."""
    def all_pairs(p: np.ndarray, distance: float):
        for k in range(len(p)):
            close = np.flatnonzero(np.linalg.norm(p[k + 1 :] - p[k], axis=1) < distance)
            if close.size:
                return k, k + 1 + int(close[0])
        return None

    rng = np.random.default_rng(3)
    for _ in range(2000):
        n, dims = int(rng.integers(1, 40)), int(rng.choice([2, 3]))
        p = rng.integers(-3, 4, (n, dims)) * rng.choice([0.5, 0.9, 1.0]) + rng.uniform(-0.6, 0.6, (n, dims)) * (
            rng.random() < 0.7)
        assert coincident_pair(p, 1.0) == all_pairs(p, 1.0)
    line = np.stack([np.arange(200_000) * 0.05, np.zeros(200_000), np.zeros(200_000)], axis=1)
    assert coincident_pair(line, 1e-6) is None
    assert coincident_pair(np.zeros((5000, 3)), 1e-6) == (0, 1)


def test_max_stable_step_keeps_its_digits_under_heavy_damping():
    """With damping far above stiffness the step is 2/c; the textbook (√(c² + 4k) − c)/k cancels to 0 there."""
    assert max_stable_step(1e-30, 1e20) == pytest.approx(2e-20, rel=1e-12)
    np.testing.assert_allclose(max_stable_step(np.array([4e6, 0.0]), np.array([0.0, 40.0])), [1e-3, 0.05])


def _worm_dict():
    return spec_to_dict(load_creature("worm-2d"))


@pytest.mark.parametrize(("kind", "index", "field", "value", "element"), [
    ("nodes", 3, "mass", 1e-300, "node 3"),
    ("nodes", 3, "mass", 1e38, "node 3"),
    ("nodes", 2, "radius", 1e30, "node 2"),
    ("nodes", 2, "friction", 1e39, "node 2"),
    ("bones", 1, "damping", 1e308, "bone 1"),
    ("bones", 1, "stiffness", 1e200, "bone 1"),
    ("bones", 1, "rest_length", 1e39, "bone 1"),
    ("muscles", 0, "max_ratio", 1e39, "muscle 0"),
    ("muscles", 0, "time_constant", 1e300, "muscle 0"),
])
def test_values_the_float32_simulator_cannot_hold_are_refused(kind, index, field, value, element):
    """Each of these files used to validate as stable and then fail at step 0 (float32 has no 1e-300, no 1e308);
    now loading names the element, the field and the allowed range."""
    data = _worm_dict()
    data[kind][index][field] = value
    expected = rf"w\.toml: {element}: field '{field}': expected a value in .*float32"
    with pytest.raises(CreatureFormatError, match=expected):
        spec_from_dict(data, source="w.toml")


def test_positions_targets_and_claw_values_out_of_range_are_refused():
    """A coordinate of 1e300 m, an angular target of 1e30 rad and a claw strength of 1e39 N are refused too."""
    data = _worm_dict()
    data["nodes"][0]["position"] = [1e300, 0.05, 0.0]
    with pytest.raises(CreatureFormatError, match=r"node 0: field 'position': expected coordinates in"):
        spec_from_dict(data, source="w.toml")
    hinge = spec_to_dict(_hinge())
    hinge["angular_springs"][0]["target"] = 1e30
    with pytest.raises(CreatureFormatError, match=r"angular_spring 0: field 'target': expected a value in"):
        spec_from_dict(hinge, source="h.toml")
    hinge = spec_to_dict(_hinge())
    hinge["claws"][0]["strength"] = 1e39
    with pytest.raises(CreatureFormatError, match=r"claw 0: field 'strength': expected a value in"):
        spec_from_dict(hinge, source="h.toml")


def _hinge():
    """A small 2D body with an angular spring and a claw (no built-in has angular springs)."""
    b = CreatureBuilder(2, "hinge")
    p = [b.node(xy, mass=0.1, radius=0.02) for xy in [(0.1, 0.02), (0.0, 0.02), (0.0, 0.12), (0.1, 0.12)]]
    b.bone(p[0], p[1])
    b.bone(p[1], p[2])
    b.bone(p[2], p[3])
    b.muscle(p[0], p[3])
    b.angular_spring(p[0], p[1], p[2], actuated=True)
    b.claw(p[0], 5.0)
    return b.build()


def test_an_estimate_float32_cannot_back_is_untrusted_and_never_stable():
    """Specs assembled without validation, and settings float32 cannot hold, give an untrusted estimate that
    names the element and field (the old estimate called a 1e-300 kg node 'stable up to inf s' and raised
    'Eigenvalues did not converge' for a damping of 1e308)."""
    worm = load_creature("worm-2d")
    light = dataclasses.replace(worm, nodes=(*worm.nodes[:3], dataclasses.replace(worm.nodes[3], mass=1e-300),
                                             *worm.nodes[4:]))
    damped = dataclasses.replace(worm, bones=(dataclasses.replace(worm.bones[0], damping=1e308), *worm.bones[1:]))
    nan = dataclasses.replace(worm, nodes=(dataclasses.replace(worm.nodes[0], mass=math.nan), *worm.nodes[1:]))
    cases = [(light, SimOptions(), "node 3: field 'mass'"), (damped, SimOptions(), "bone 0: field 'damping'"),
             (nan, SimOptions(), "node 0: field 'mass'"),
             (worm, SimOptions(ground_stiffness=1e300), "[sim]: field 'ground_stiffness'"),
             (worm, SimOptions(dt=1e-300), "[sim]: field 'dt'")]
    for spec, options, names in cases:
        est = step_stability(spec, options)
        assert not est.trusted and not est.stable, est
        assert names in est.untrusted and "cannot be trusted" in est.message(), est.message()
    assert step_stability(worm).trusted and step_stability(worm).stable


def test_an_overflowing_estimate_is_untrusted(monkeypatch):
    """Should λ overflow (here forced), the estimate says so instead of dividing inf by inf."""
    monkeypatch.setattr(stability, "largest_per_mass_exact", lambda *args: math.inf)
    est = step_stability(load_creature("worm-2d"))
    assert not est.trusted and not est.stable and "overflowed" in est.untrusted


def test_validate_exits_non_zero_for_an_untrusted_estimate(capsys, tmp_path):
    """`validate --dt 1e-300` (a step float32 rounds to 0) exits 1 with one line saying the estimate cannot be
    trusted; the old command printed a stable step of 3.8e297 times the time step and exited 0."""
    path = save_creature(load_creature("worm-2d"), tmp_path / "worm.toml")
    code = main(["creatures", "validate", str(path), "--dt", "1e-300"])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and "untrusted" in err and "cannot be trusted" in err, err


@pytest.mark.parametrize(("edit", "says"), [
    (lambda d: d["bones"][1].update(rest_length=d["bones"][1]["rest_length"] * 1e4), "in bone 1, 0.06 m long"),
    (lambda d: d["nodes"][4].update(radius=100.0), "in node 4, 100 m into the ground"),
    (lambda d: [n["position"].__setitem__(0, n["position"][0] + 5000.0) for n in d["nodes"]], "max_distance"),
])
def test_validate_rejects_a_rest_pose_far_from_rest_and_the_simulator_agrees(capsys, tmp_path, edit, says):
    """A spring at 10,000 times its length, a node buried 100 m deep or a body past the failure bound: valid and
    stable, but each fails within 10 ms, so `validate` exits 1 saying why (the old command exited 0)."""
    data = _worm_dict()
    edit(data)
    path = tmp_path / "worm.toml"
    path.write_text(creature_file_text(spec_from_dict(data), ".toml"))
    code = main(["creatures", "validate", str(path)])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and "not at rest" in err and says in err, err
    assert simulate(load_creature(path), seconds=0.01, device="cpu", record_every=10)[0].failed


_EXTREMES = [0.0, -1.0, 1e-300, 1e-320, 1e-45, 1e-38, 1e-20, 1e-9, 1e-3, 10.0, 100.0, 1e3, 1e6, 1e9, 1e12, 1e15,
             1e20, 1e30, 1e38, 3.5e38, 1e39, 1e100, 1e300, 1e308, -1e308, math.inf, -math.inf, math.nan]


def _mutated_files(count: int, seed: int):
    """``count`` copies of the built-in files (and of a body with an angular spring), each with one number — a
    field or a coordinate of one element — set to an extreme or scaled by up to 10^±30."""
    rng = random.Random(seed)
    pool = [tomllib.loads(path.read_text()) for path in sorted(DATA_DIR.glob("*.toml"))] + [spec_to_dict(_hinge())]
    for _ in range(count):
        data = copy.deepcopy(rng.choice(pool))
        row = rng.choice(data[rng.choice([k for k in ("nodes", "bones", "muscles", "angular_springs", "claws")
                                          if data.get(k)])])
        fld = rng.choice([f for f, v in row.items() if isinstance(v, float | list)])
        old = row[fld][rng.randrange(len(row[fld]))] if isinstance(row[fld], list) else row[fld]
        new = rng.choice(_EXTREMES) if rng.random() < 0.7 else old * rng.choice([1e-30, 1e-10, 1e-3, 1e3, 1e10, 1e30])
        if isinstance(row[fld], list):
            row[fld][row[fld].index(old)] = new
        else:
            row[fld] = new
        yield data


def test_no_mutated_builtin_file_that_validate_passes_fails_at_its_first_steps(capsys, tmp_path):
    """150 built-in files, each with one field set to an extreme value, through `crawlies creatures validate`: all
    exit 0, 1 or 2 (no traceback), and every file it passes (exit 0) simulates 10 ms without failing. (Of 500
    such files the old command passed 331, and 92 of those failed at step 0.)"""
    passed, codes = [], []
    for k, data in enumerate(_mutated_files(150, seed=2028)):
        path = tmp_path / f"mutant-{k}.toml"
        path.write_text(tomli_w.dumps(data))
        codes.append(main(["creatures", "validate", str(path)]))
        if codes[-1] == 0:
            passed.append(load_creature(path))
    capsys.readouterr()
    failed = [t.creature.name for t in simulate(passed, seconds=0.01, device="cpu", record_every=10) if t.failed]
    assert failed == []
    assert set(codes) <= {0, 1, 2} and codes.count(0) > 30 and codes.count(2) > 30, codes
