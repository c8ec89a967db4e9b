"""The legs read from a body graph, and the gait genome that decodes onto them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import gradient_error

from crawlies.creatures.builder import CreatureBuilder
from crawlies.creatures.format import load_creature
from crawlies.creatures.limbs import find_legs, mirror_pairs, require_legs
from crawlies.optim.genomes import CpgProgram, GaitConfig, gait_layout

LEGGED = ("quadruped-2d", "biped-2d", "jumper-2d", "quadruped-3d", "hexapod-3d", "crab-3d")
LIMBLESS = ("worm-2d", "inchworm-2d", "snake-3d", "starfish-3d")


@pytest.mark.parametrize("name", LEGGED)
def test_legged_builtins_have_their_legs(name):
    """Every legged built-in has as many legs as its builder made, each with a foot on the ground and muscles."""
    spec = load_creature(name)
    legs = find_legs(spec)
    expected = {"quadruped-2d": 4, "biped-2d": 2, "jumper-2d": 2, "quadruped-3d": 4, "hexapod-3d": 6, "crab-3d": 6}
    assert len(legs) == expected[name]
    rest = spec.rest_positions
    for leg in legs:
        assert leg.nodes[0] == leg.foot and rest[leg.foot, 1] <= spec.nodes[leg.foot].radius + 1e-9
        assert rest[leg.hip, 1] > rest[leg.foot, 1]
        assert len(leg.muscles) >= 3
    if name == "crab-3d":
        assert sorted(k for leg in legs for k in leg.claws) == list(range(6))
    if spec.dims == 3:
        assert len(mirror_pairs(legs)) == len(legs) // 2


@pytest.mark.parametrize("name", LIMBLESS)
def test_limbless_builtins_have_no_legs(name):
    """Bodies that lie on the ground (worms, snake, starfish) have no legs, and asking for them says so."""
    spec = load_creature(name)
    assert find_legs(spec) == ()
    with pytest.raises(ValueError, match="has no legs"):
        require_legs(spec, advice="x")


def test_a_hand_built_leg_is_found():
    """A body with one two-segment leg on a known node yields that leg, its muscles and its claw."""
    b = CreatureBuilder(dims=2, name="one-leg")
    body = [b.node((0.0, 0.3)), b.node((0.2, 0.3)), b.node((0.1, 0.4))]
    for i, j in ((0, 1), (1, 2), (0, 2)):
        b.bone(body[i], body[j])
    knee = b.node((0.05, 0.17))
    foot = b.node((0.0, 0.03), radius=0.03)
    b.bone(body[0], knee)
    b.bone(knee, foot)
    b.muscle(body[1], knee)
    b.muscle(body[2], foot)
    b.claw(foot, strength=10.0)
    (leg,) = find_legs(b.build())
    assert (leg.foot, leg.nodes, leg.hip, leg.muscles, leg.claws) == (foot, (foot, knee), body[0], (0, 1), (0,))


@pytest.mark.parametrize("name", LEGGED)
def test_gait_genome_decodes_linearly(name):
    """The decoded CPG parameters are an affine function of the genome: decode(x+y) - decode(y) is linear in x."""
    spec = load_creature(name)
    layout = gait_layout(spec)
    rng = np.random.default_rng(0)
    x, y = rng.random(layout.dimension) * 0.5, rng.random(layout.dimension) * 0.5

    def flat(p: CpgProgram):
        return np.concatenate([p.frequency, p.amplitude, p.phase, p.offset])

    zero = flat(layout.program(np.zeros(layout.dimension)))
    np.testing.assert_allclose(flat(layout.program(x + y)) - zero,
                               (flat(layout.program(x)) - zero) + (flat(layout.program(y)) - zero), atol=1e-12)


def test_gait_genome_shares_the_stroke_and_shifts_legs():
    """quadruped-3d: every leg's role-r muscle has the role's amplitude and offset; phases differ by the leg's shift,
    the right leg of a pair half a stride after the left."""
    spec = load_creature("quadruped-3d")
    config = GaitConfig(symmetric=True)
    layout = gait_layout(spec, config)
    names = layout.names
    x = np.full(layout.dimension, 0.25)
    x[names.index("frequency")] = 0.4
    x[names.index("pair 0 phase")] = 0.1
    x[names.index("pair 1 phase")] = 0.3
    x[names.index("role 2 amplitude")] = 0.8
    x[names.index("role 2 offset")] = 0.9
    p = layout.program(x)
    np.testing.assert_allclose(p.frequency, config.min_frequency + 0.4 * (config.max_frequency - config.min_frequency))
    legs = layout.legs
    for leg in legs:
        assert p.amplitude[leg.muscles[2]] == pytest.approx(0.8 * config.max_amplitude)
        assert p.offset[leg.muscles[2]] == pytest.approx(0.8)
    (l0, r0), (l1, r1) = mirror_pairs(legs)
    role0 = 2 * math.pi * 0.25
    assert p.phase[legs[l0].muscles[0]] == pytest.approx(role0 + 2 * math.pi * 0.1)
    assert p.phase[legs[r0].muscles[0]] == pytest.approx(role0 + 2 * math.pi * (0.1 + 0.5))
    assert p.phase[legs[l1].muscles[0]] == pytest.approx(role0 + 2 * math.pi * 0.3)
    assert p.phase[legs[r1].muscles[0]] == pytest.approx(role0 + 2 * math.pi * (0.3 + 0.5))


def test_gait_genome_without_symmetry_has_a_phase_per_leg():
    """symmetric=False (the default) gives one free phase per leg instead of one per left-right pair."""
    spec = load_creature("hexapod-3d")
    names = gait_layout(spec).names
    assert [n for n in names if n.endswith(" phase") and n.startswith("leg")] == [f"leg {i} phase" for i in range(6)]
    assert not [n for n in names if n.startswith("pair")]
    symmetric = gait_layout(spec, GaitConfig(symmetric=True)).names
    assert [n for n in symmetric if n.startswith("pair")] == [f"pair {p} phase" for p in range(3)]


def test_vector_gradient_matches_finite_differences_of_the_decoding():
    """vector_gradient is the transpose of the decoding: it matches finite differences of a linear functional."""
    spec = load_creature("crab-3d")
    layout = gait_layout(spec)
    rng = np.random.default_rng(3)
    weights = rng.normal(size=(4, spec.channel_count))

    def functional(x):
        p = layout.program(x)
        return float((weights * np.array([p.frequency, p.amplitude, p.phase, p.offset])).sum())

    x = rng.uniform(0.2, 0.8, layout.dimension)
    g = layout.vector_gradient(weights)
    h = 1e-6
    fd = np.array([(functional(x + h * e) - functional(x - h * e)) / (2 * h) for e in np.eye(layout.dimension)])
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("kwargs", [{"min_frequency": 0}, {"max_amplitude": 3}, {"max_amplitude": float("nan")},
                                    {"min_frequency": 2, "max_frequency": 1}, {"symmetric": 1}])
def test_gait_config_refuses_bad_bounds(kwargs):
    """Out-of-range gait bounds are refused with a named error."""
    with pytest.raises(ValueError, match="gait"):
        GaitConfig(**kwargs)


def test_gait_problem_gradient_matches_differences_of_the_true_fitness():
    """Through the differentiable rollout, the gait genome's gradient matches central differences of the fitness."""
    from crawlies.creatures.library import builtin_creature
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.kernels.gradient.simulator import GradientSettings
    from crawlies.kernels.tasks import Task
    from crawlies.optim.parameter_problem import CpgParameterProblem

    evaluator = Evaluator(builtin_creature("biped-2d"), Task("walk"), seconds=0.15, device="cpu", threads=1)
    problem = CpgParameterProblem(evaluator, controller="gait", settings=GradientSettings())  # the exact gradient
    names = problem.layout.names
    rng = np.random.default_rng(3)  # seed 0 draws a point next to a contact switch, where differences mislead
    # Small amplitudes and mid offsets keep the commands off the ±1 clamp, where the gradient is zero.
    x = np.array([rng.uniform(0.2, 0.35) if n.endswith("amplitude") else rng.uniform(0.45, 0.55)
                  if n.endswith("offset") else rng.random() for n in names])[None]
    assert gradient_error(problem, x) < 0.05
