"""The built-in creature library and the procedural families: validity, pose, statics, shipped files.

The physical checks are linear statics of the spring network (independent of the simulator): bones and
relaxed muscles as springs at their rest lengths, stiffness matrix K = Σ k e eᵀ per spring.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from crawlies.creatures import BUILTIN_CREATURES, CreatureSpec, chain, legged, list_creatures, load_creature, radial
from crawlies.creatures.builder import CreatureBuilder, dot, norm
from crawlies.creatures.library import DATA_DIR, GRAVITY, builtin_creature
from crawlies.creatures.shipped import main, write_library_files
from crawlies.creatures.spec import validate_spec

NAMES = list(BUILTIN_CREATURES)
REQUIRED = ("worm-2d", "inchworm-2d", "quadruped-2d", "jumper-2d", "quadruped-3d", "hexapod-3d", "starfish-3d",
            "snake-3d", "crab-3d")
WALKERS = ("quadruped-2d", "biped-2d", "jumper-2d", "quadruped-3d", "hexapod-3d", "crab-3d")
#: Largest sag of a relaxed creature under gravity on frictionless ground [m].
MAX_SAG = 0.012
#: Largest ω_max · dt at dt = 1 ms; symplectic Euler is unstable from 2.
MAX_OMEGA_DT = 0.6


@pytest.fixture(scope="module", params=NAMES)
def creature(request) -> CreatureSpec:
    """Every built-in creature."""
    return builtin_creature(request.param)


# -- linear statics helpers -----------------------------------------------------------------------------
def _springs(spec: CreatureSpec):
    return (*spec.bones, *spec.muscles)


def _unit(spec: CreatureSpec, s) -> np.ndarray:
    p = spec.rest_positions[:, : spec.dims]
    e = p[s.b] - p[s.a]
    return e / np.linalg.norm(e)


def _stiffness_matrix(spec: CreatureSpec) -> np.ndarray:
    d, n = spec.dims, spec.node_count
    k = np.zeros((n * d, n * d))
    for s in _springs(spec):
        block = s.stiffness * np.outer(_unit(spec, s), _unit(spec, s))
        for i, j, sign in ((s.a, s.a, 1), (s.b, s.b, 1), (s.a, s.b, -1), (s.b, s.a, -1)):
            k[i * d : (i + 1) * d, j * d : (j + 1) * d] += sign * block
    return k


def _rigidity_rank_deficit(spec: CreatureSpec) -> int:
    d, n = spec.dims, spec.node_count
    rows = np.zeros((spec.spring_count, n * d))
    for r, s in enumerate(_springs(spec)):
        e = _unit(spec, s)
        rows[r, s.a * d : (s.a + 1) * d] = -e
        rows[r, s.b * d : (s.b + 1) * d] = e
    sv = np.linalg.svd(rows, compute_uv=False)
    rank = int((sv > 1e-8 * sv.max()).sum())
    return d * n - d * (d + 1) // 2 - rank


def _ground_nodes(spec: CreatureSpec) -> list[int]:
    return [i for i, node in enumerate(spec.nodes) if abs(node.position[1] - node.radius) < 1e-9]


def _frictionless_sag(spec: CreatureSpec) -> float:
    """Largest downward displacement [m] under gravity, ground nodes held only vertically (no friction)."""
    d, n = spec.dims, spec.node_count
    ground = _ground_nodes(spec)
    p = spec.rest_positions
    fixed = {i * d + 1 for i in ground} | {ground[0] * d}  # vertical support; x translation
    if d == 3:  # z translation, and rotation about y through the farthest ground node
        far = max(ground, key=lambda i: np.linalg.norm(p[i] - p[ground[0]]))
        fixed |= {ground[0] * d + 2, far * d + (0 if abs(p[far, 2] - p[ground[0], 2]) > 1e-9 else 2)}
    free = [k for k in range(n * d) if k not in fixed]
    load = np.zeros(n * d)
    load[1::d] = -GRAVITY * spec.masses
    u = np.zeros(n * d)
    u[free] = np.linalg.solve(_stiffness_matrix(spec)[np.ix_(free, free)], load[free])
    return float(-u[1::d].min())


def _omega_max(spec: CreatureSpec) -> float:
    """Highest natural frequency [rad/s] of the spring network."""
    scale = np.repeat(1.0 / np.sqrt(spec.masses), spec.dims)
    return float(np.sqrt(np.linalg.eigvalsh(scale[:, None] * _stiffness_matrix(spec) * scale[None, :]).max()))


def _foot_mobility(spec: CreatureSpec) -> np.ndarray:
    """Per ground node: the largest change [m] of its distance to any node when one muscle's natural
    length changes by 10 % (linear statics), maximised over muscles."""
    d, n = spec.dims, spec.node_count
    p = spec.rest_positions[:, :d]
    compliance = np.linalg.pinv(_stiffness_matrix(spec), rcond=1e-10)
    ground = _ground_nodes(spec)
    best = np.zeros(len(ground))
    for m in spec.muscles:
        force = np.zeros(n * d)
        push = m.stiffness * 0.1 * m.rest_length * _unit(spec, m)
        force[m.b * d : (m.b + 1) * d] += push
        force[m.a * d : (m.a + 1) * d] -= push
        u = (compliance @ force).reshape(n, d)
        for k, foot in enumerate(ground):
            offset = p - p[foot]
            dist = np.linalg.norm(offset, axis=1)
            dist[foot] = 1.0
            change = np.abs(((u - u[foot]) * offset).sum(axis=1) / dist)
            best[k] = max(best[k], change.max())
    return best


# -- the built-ins --------------------------------------------------------------------------------------
def test_library_has_the_promised_creatures() -> None:
    """At least ten built-ins, including every one promised, listed with their descriptions."""
    assert len(NAMES) >= 10
    assert set(REQUIRED) <= set(NAMES)
    assert [info.name for info in list_creatures()] == sorted(NAMES)
    assert all(info.description == BUILTIN_CREATURES[info.name].description for info in list_creatures())


def test_builtin_is_valid_named_and_described(creature: CreatureSpec) -> None:
    """Each built-in validates, is named <name>-2d/-3d matching its dims, and carries a one-line description."""
    assert validate_spec(creature) is creature
    match = re.fullmatch(r"[a-z0-9]+(?:-[a-z0-9]+)*-([23])d", creature.name)
    assert match and int(match.group(1)) == creature.dims
    assert creature.description and "\n" not in creature.description
    assert creature.description == BUILTIN_CREATURES[creature.name].description
    assert load_creature(creature.name) == creature


def test_builtin_stands_on_the_ground(creature: CreatureSpec) -> None:
    """The lowest nodes touch the ground exactly (y == radius) and no node is below it."""
    clearance = np.array([n.position[1] - n.radius for n in creature.nodes])
    assert clearance.min() == pytest.approx(0.0, abs=1e-9)
    assert (clearance >= -1e-12).all()


def test_2d_builtins_live_in_the_plane(creature: CreatureSpec) -> None:
    """A 2D creature has z == 0 for every node."""
    if creature.dims == 2:
        assert all(n.position[2] == 0.0 for n in creature.nodes)


def test_builtin_has_sane_physical_scales(creature: CreatureSpec) -> None:
    """Sizes 0.2–1 m, node masses 0.05–1 kg, radii 0.02–0.05 m."""
    assert 0.2 <= creature.body_length <= 1.0
    assert all(0.05 <= n.mass <= 1.0 and 0.02 <= n.radius <= 0.05 for n in creature.nodes)


def test_builtin_keeps_its_shape_relaxed(creature: CreatureSpec) -> None:
    """Bones plus relaxed muscles form an infinitesimally rigid framework that sags < 12 mm on slippery ground."""
    assert _rigidity_rank_deficit(creature) == 0
    assert _frictionless_sag(creature) < MAX_SAG


def test_builtin_is_stable_at_one_millisecond(creature: CreatureSpec) -> None:
    """The highest natural frequency times dt = 1 ms stays well below symplectic Euler's limit of 2."""
    assert _omega_max(creature) * 1e-3 < MAX_OMEGA_DT


def test_builtin_muscles_move_every_contact(creature: CreatureSpec) -> None:
    """Every ground-contact node moves >= 2 mm for some 10 % muscle change; a walker's feet >= 10 mm."""
    mobility = _foot_mobility(creature)
    assert mobility.min() >= (0.010 if creature.name in WALKERS else 0.002)


def test_size_budget_for_speed_and_benchmarks() -> None:
    """quadruped-3d has 12–18 nodes and <= 50 springs; some built-in has >= 60 springs."""
    quadruped = builtin_creature("quadruped-3d")
    assert 12 <= quadruped.node_count <= 18 and quadruped.spring_count <= 50
    assert max(builtin_creature(n).spring_count for n in NAMES) >= 60


def test_claws_where_promised() -> None:
    """inchworm-2d grips at both ends, crab-3d on every foot, each claw 2–5 × the body weight."""
    inchworm, crab = builtin_creature("inchworm-2d"), builtin_creature("crab-3d")
    ground = _ground_nodes(inchworm)
    xs = inchworm.rest_positions[:, 0]
    ends = {min(ground, key=lambda i: xs[i]), max(ground, key=lambda i: xs[i])}
    assert {c.node for c in inchworm.claws} == ends
    assert {c.node for c in crab.claws} == set(_ground_nodes(crab)) and len(crab.claws) == 6
    for spec in (inchworm, crab):
        weight = spec.total_mass * GRAVITY
        assert all(2.0 * weight <= c.strength <= 5.0 * weight for c in spec.claws)


# -- shipped files --------------------------------------------------------------------------------------
def test_shipped_files_match_the_builders() -> None:
    """creatures/data holds exactly one file per built-in, and each loads equal to its builder's spec."""
    assert {p.stem for p in DATA_DIR.glob("*.toml")} == set(NAMES)
    for name in NAMES:
        assert load_creature(DATA_DIR / f"{name}.toml") == builtin_creature(name)


def test_regenerated_files_are_byte_identical(tmp_path) -> None:
    """write_library_files reproduces the shipped files exactly (regenerate on purpose with --write)."""
    for path in write_library_files(tmp_path):
        assert path.read_bytes() == (DATA_DIR / path.name).read_bytes(), (
            f"{path.name} drifted: run `python -m crawlies.creatures --write` and review the diff"
        )


def test_geometry_fuses_each_multiply_add_as_the_shipped_files_do() -> None:
    """builder.dot rounds each multiply-add once: a case where fused and unfused arithmetic disagree."""
    a = 1.0 + 2.0**-27  # a * a = 1 + 2**-26 + 2**-54 exactly; unfused, the 2**-54 rounds away
    assert a * a - (1.0 + 2.0**-26) == 0.0
    assert dot([1.0, a], [-(1.0 + 2.0**-26), a]) == 2.0**-54
    assert dot([3.0, 4.0], [3.0, 4.0]) == 25.0 and norm([3.0, 4.0, 12.0]) == 13.0
    rng = np.random.default_rng(3)
    for u in rng.normal(size=(200, 3)):
        assert norm(u) == pytest.approx(math.hypot(*u), rel=4e-16)  # within an ulp or two of hypot's
    assert math.isnan(norm([math.nan, 0.0])) and norm([math.inf, 1.0]) == math.inf  # no Fraction error


def test_library_module_writes_only_when_asked(capsys) -> None:
    """Running the module without --write prints usage and returns 2 (nothing is regenerated by accident)."""
    assert main([]) == 2
    assert "--write" in capsys.readouterr().err


def test_unknown_builtin_lists_the_names() -> None:
    """builtin_creature with an unknown name raises KeyError listing the built-ins."""
    with pytest.raises(KeyError, match="worm-2d"):
        builtin_creature("dragon-3d")


# -- families -------------------------------------------------------------------------------------------
FAMILY_CASES = (
    [pytest.param(chain, dict(links=k, dims=d, claws=c), id=f"chain-{k}-{d}d-{c}")
     for k in (1, 2, 5, 12) for d in (2, 3) for c in (False, True)]
    + [pytest.param(legged, dict(legs=k, segments=s, dims=2, knee_bend=b), id=f"legged-{k}x{s}-2d-{b}")
       for k in (2, 3, 5) for s in (1, 2, 3) for b in (0.05, -0.05)]
    + [pytest.param(legged, dict(legs=k, segments=s, dims=3, leg_reach=r, claws=True), id=f"legged-{k}x{s}-3d-{r}")
       for k in (4, 6, 8) for s in (1, 2, 3) for r in (0.0, 0.08)]
    + [pytest.param(radial, dict(arms=a, segments=s), id=f"radial-{a}x{s}") for a in (3, 5, 8) for s in (1, 2, 3)]
)


@pytest.mark.parametrize(("family", "kwargs"), FAMILY_CASES)
def test_family_builds_valid_standing_rigid_creatures(family, kwargs) -> None:
    """Across parameters, a family's spec validates, stands on the ground, and is rigid with relaxed muscles."""
    spec = family(**kwargs)
    assert validate_spec(spec) is spec
    clearance = np.array([n.position[1] - n.radius for n in spec.nodes])
    assert clearance.min() == pytest.approx(0.0, abs=1e-9) and (clearance >= -1e-12).all()
    assert spec.dims == 3 or all(n.position[2] == 0.0 for n in spec.nodes)
    assert _rigidity_rank_deficit(spec) == 0
    assert len(spec.muscles) > 0
    if kwargs.get("claws"):
        assert {c.node for c in spec.claws} <= set(_ground_nodes(spec)) and spec.claws


@pytest.mark.parametrize(
    ("family", "kwargs", "field"),
    [
        (chain, dict(links=0), "links"),
        (legged, dict(legs=1, dims=2), "legs"),
        (legged, dict(legs=5, dims=3), "legs"),
        (legged, dict(segments=0), "segments"),
        (legged, dict(segments=2, knee_bend=0.0), "knee_bend"),
        (radial, dict(arms=2), "arms"),
        (radial, dict(segments=0), "segments"),
        (radial, dict(taper=1.0), "taper"),
        (chain, dict(muscle_strength=0.0), "muscle_strength"),
        (legged, dict(muscle_strength=-1.0), "muscle_strength"),
        (radial, dict(muscle_strength=math.nan), "muscle_strength"),
        (radial, dict(muscle_strength=math.inf), "muscle_strength"),
        (chain, dict(muscle_strength=True), "muscle_strength"),
        (radial, dict(muscle_strength="5"), "muscle_strength"),
    ],
)
def test_family_rejects_bad_parameters(family, kwargs, field) -> None:
    """Out-of-range family parameters raise ValueError naming the family and the parameter."""
    with pytest.raises(ValueError, match=rf"{family.__name__}: {field}: expected"):
        family(**kwargs)


@pytest.mark.parametrize(("family", "kwargs"), [
    pytest.param(chain, dict(links=4, dims=2), id="chain-2d"),
    pytest.param(chain, dict(links=4, dims=3, claws=True), id="chain-3d"),
    pytest.param(radial, dict(arms=4, segments=2), id="radial"),
])
def test_muscle_strength_scales_stiffness_and_keeps_the_damping_ratio(family, kwargs) -> None:
    """``muscle_strength`` f multiplies every rail muscle's stiffness by f and, the damping ratio being fixed, its
    damping by √f; geometry, bones, claws and activation ranges are untouched, and f = 1 is the default."""
    base, strong = family(**kwargs), family(**kwargs, muscle_strength=4.0)
    assert family(**kwargs, muscle_strength=1.0) == base
    assert strong.nodes == base.nodes and strong.bones == base.bones and strong.claws == base.claws
    assert len(strong.muscles) == len(base.muscles) > 0
    for s, m in zip(strong.muscles, base.muscles, strict=True):
        assert (s.a, s.b, s.rest_length, s.min_ratio, s.max_ratio) == (m.a, m.b, m.rest_length, m.min_ratio,
                                                                       m.max_ratio)
        assert s.stiffness == pytest.approx(4.0 * m.stiffness, rel=1e-12)
        assert s.damping == pytest.approx(2.0 * m.damping, rel=1e-12)
    assert validate_spec(strong) is strong


def test_builder_muscle_strength_applies_only_to_the_default_stiffness() -> None:
    """An explicit stiffness wins over ``strength``; a bad strength names the muscle."""
    b = CreatureBuilder(dims=2, name="pair")
    i, j = b.node((0.0, 0.02)), b.node((0.1, 0.02))
    default, strong, explicit = b.muscle(i, j), b.muscle(i, j, strength=3.0), b.muscle(i, j, 7.0, strength=3.0)
    muscles = b.build().muscles
    assert muscles[strong].stiffness == pytest.approx(3.0 * muscles[default].stiffness, rel=1e-12)
    assert muscles[explicit].stiffness == 7.0
    with pytest.raises(ValueError, match=r"pair: muscle 0-1: strength: expected a finite number > 0"):
        b.muscle(i, j, strength=0.0)
