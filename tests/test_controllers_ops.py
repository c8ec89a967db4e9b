"""Device controllers match their plain-Python references: op-code slot timing and claws, CPG waveforms,
expression trees over time and constants (hypothesis) and over sensors reconstructed from the trajectory.

Timing convention: the controller runs at the start of step s (time s·dt) on the state of frame s, and
frame s + 1 records the command it wrote. So frame f >= 1 holds the command for time (f − 1)·dt.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crawlies.creatures import CreatureBuilder
from crawlies.kernels.options import SimOptions
from crawlies.kernels.simulate import simulate
from crawlies.optim.genomes import (
    OP_CLOSE,
    OP_CONTRACT,
    OP_EXTEND,
    OP_NOTHING,
    OP_OPEN,
    OPERATORS,
    CpgConfig,
    CpgProgram,
    Op,
    OpcodeConfig,
    OpcodeProgram,
    TreeConfig,
    TreeNode,
    TreeProgram,
)
from crawlies.optim.operators import tree_nodes

DT = SimOptions().dt
#: Float32 device arithmetic vs the float64 reference.
COMMAND_ATOL = 1e-5
CPG_ATOL = 1e-4  # sin of phases up to ~60 rad in float32
TREE_ATOL = 2e-3


def _crawler(*, claw: bool):
    """A small 2D triangle resting on the ground (three muscles), optionally with a claw on its rear foot."""
    b = CreatureBuilder(2, "crawler")
    r = 0.05
    rear, front, top = b.node((0.0, r), radius=r), b.node((0.3, r), radius=r), b.node((0.15, 0.25), mass=0.5)
    b.muscle(rear, front)
    b.muscle(front, top)
    b.muscle(top, rear)
    if claw:
        b.claw(rear, strength=1e4)
    return b.build()


def _command_times(frames: int) -> np.ndarray:
    """Time of the command recorded in each frame >= 1."""
    return (np.arange(1, frames) - 1) * DT


def _away_from_boundaries(times: np.ndarray, program: OpcodeProgram, margin: float = 3 * DT) -> np.ndarray:
    starts, period = program.slot_starts(), program.period
    phase = np.mod(times[:, None], period) - starts[None, :]
    near = np.abs(phase) < margin
    near |= np.abs(phase - period) < margin  # the loop's wrap-around
    return ~near.any(axis=1)


def test_opcode_slots_start_and_end_on_time_over_several_loops(device):
    """Each op-code slot's commands hold from its start to the next slot's start, loop after loop."""
    spec = _crawler(claw=True)
    program = OpcodeProgram((
        Op(OP_CONTRACT, 0, 0.8, 0.21),
        Op(OP_EXTEND, 1, 0.5, 0.33),
        Op(OP_NOTHING, 0, 0.0, 0.17),
        Op(OP_EXTEND, 0, 0.3, 0.12),
        Op(OP_CONTRACT, 2, 1.0, 0.26),
        Op(OP_CLOSE, 0, 1.0, 0.1),
    ))
    traj = simulate(spec, controls=[program], seconds=3.0, record_every=1, device=device)[0]
    times = _command_times(traj.frame_count)
    keep = _away_from_boundaries(times, program)
    expected = np.array([program.commands_at(t, spec.actuator_count, 1)[:3] for t in times[keep]])
    np.testing.assert_allclose(traj.muscle_command[1:][keep], expected, atol=COMMAND_ATOL)
    # the first loop starts relaxed: muscle 2 has not been commanded before its slot at 0.83 s
    assert np.all(traj.muscle_command[1:][times < 0.83 - 3 * DT, 2] == 0.0)


@pytest.mark.parametrize("seed", range(3))
def test_random_opcode_programs_match_reference(device, seed):
    """Random op-code programs (one world each) give the reference commands at every frame away from slot edges."""
    spec = _crawler(claw=False)
    rng = np.random.default_rng(seed)
    config = OpcodeConfig(min_ops=2, max_ops=10, min_duration=0.03, max_duration=0.4)
    programs = [OpcodeProgram.random(rng, spec.actuator_count, 0, config) for _ in range(6)]
    trajs = simulate([spec] * len(programs), controls=programs, seconds=2.0, record_every=1, device=device)
    for program, traj in zip(programs, trajs, strict=True):
        times = _command_times(traj.frame_count)
        keep = _away_from_boundaries(times, program)
        expected = np.array([program.commands_at(t, spec.actuator_count, 0) for t in times[keep]])
        np.testing.assert_allclose(traj.muscle_command[1:][keep], expected, atol=COMMAND_ATOL)


def test_claw_grips_when_closed_and_releases_when_opened(device):
    """A resting claw grips exactly while its op-code command says closed and lets go when opened."""
    spec = _crawler(claw=True)
    program = OpcodeProgram((
        Op(OP_NOTHING, 0, 0.0, 0.2),
        Op(OP_CLOSE, 0, 1.0, 0.35),
        Op(OP_NOTHING, 0, 0.0, 0.15),
        Op(OP_OPEN, 0, 1.0, 0.3),
    ))
    traj = simulate(spec, controls=[program], seconds=2.5, record_every=1, device=device)[0]
    times = _command_times(traj.frame_count)
    keep = _away_from_boundaries(times, program)
    closed = np.array([program.commands_at(t, spec.actuator_count, 1)[spec.actuator_count] > 0 for t in times])
    grip = traj.claw_grip[1:, 0] > 0
    np.testing.assert_array_equal(grip[keep], closed[keep])
    assert closed[keep].any() and not closed[keep].all()
    assert not grip[times < 0.2 - 3 * DT].any()  # open (never commanded) before the first close


def test_cpg_commands_match_reference(device):
    """Random CPG genomes (shared and per-channel frequency) reproduce offset + amplitude · sin(2π f t + phase)."""
    spec = _crawler(claw=False)
    rng = np.random.default_rng(4)
    programs = []
    for shared in (True, False):
        config = CpgConfig(shared_frequency=shared)
        programs += [CpgProgram.from_vector(rng.random(config.dimension(3)), 3, config) for _ in range(3)]
    trajs = simulate([spec] * len(programs), controls=programs, seconds=3.0, record_every=1, device=device)
    for program, traj in zip(programs, trajs, strict=True):
        times = _command_times(traj.frame_count)
        expected = np.array([program.commands_at(t) for t in times])
        np.testing.assert_allclose(traj.muscle_command[1:], expected, atol=CPG_ATOL)


# -- trees -------------------------------------------------------------------------------------------------
def _tree_strategy(max_leaves: int = 12):
    leaf = st.one_of(
        st.just(TreeNode("time")),
        st.floats(-4.0, 4.0, allow_nan=False).map(lambda v: TreeNode("const", round(v, 3))),
    )

    def extend(children):
        ops_by_arity = {1: [], 2: [], 3: []}
        for name, (_, arity) in OPERATORS.items():
            ops_by_arity[arity].append(name)
        return st.one_of(
            *(
                st.tuples(st.sampled_from(names), st.lists(children, min_size=arity, max_size=arity)).map(
                    lambda x: TreeNode(x[0], 0.0, tuple(x[1]))
                )
                for arity, names in ops_by_arity.items()
            )
        )

    limits = TreeConfig()
    return st.recursive(leaf, extend, max_leaves=max_leaves).filter(
        lambda t: t.depth() <= limits.max_depth and t.size() <= limits.max_size
    )


def _leaf_perturbed(tree: TreeNode, rng: np.random.Generator, rel: float) -> TreeNode:
    if tree.op == "const":
        return TreeNode("const", tree.value * (1.0 + rel * rng.standard_normal()) + rel * rng.standard_normal())
    if tree.op == "time":
        # scale time through a multiplication node so the perturbation is per sample, not per tree
        return TreeNode("mul", 0.0, (TreeNode("time"), TreeNode("const", 1.0 + rel * rng.standard_normal())))
    return TreeNode(tree.op, tree.value, tuple(_leaf_perturbed(c, rng, rel) for c in tree.children))


def _largest_intermediate(tree: TreeNode, sensors: dict) -> float:
    own = abs(tree.evaluate(sensors))
    return max([own, *(_largest_intermediate(c, sensors) for c in tree.children)])


def _well_conditioned(tree: TreeNode, t: float, rng: np.random.Generator) -> bool:
    """Whether float32 rounding cannot matter here: moderate intermediates, and tiny input perturbations
    (far larger than float32 rounding) barely move the clipped output (no ifpos/div switch or steep sin)."""
    sensors = {"time": t}
    if not _largest_intermediate(tree, sensors) < 1e4:
        return False
    base = np.clip(tree.evaluate(sensors), -1.0, 1.0)
    for _ in range(3):
        moved = np.clip(_leaf_perturbed(tree, rng, 1e-5).evaluate(sensors), -1.0, 1.0)
        if abs(moved - base) > 1e-3:
            return False
    return True


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(st.lists(_tree_strategy(), min_size=3, max_size=3))
def test_tree_commands_match_reference_over_time_and_constants(trees):
    """Hypothesis trees over time and constants give TreeProgram.commands (clipped) wherever well conditioned."""
    spec = _crawler(claw=False)
    program = TreeProgram(tuple(trees))
    traj = simulate(spec, controls=[program], seconds=0.5, record_every=1, device="cpu")[0]
    rng = np.random.default_rng(0)
    times = _command_times(traj.frame_count)[::7]
    recorded = traj.muscle_command[1::7]
    for t, row in zip(times, recorded, strict=True):
        reference = np.clip(program.commands([{"time": t}] * 3), -1.0, 1.0)
        for k, tree in enumerate(program.trees):
            if _well_conditioned(tree, float(t), rng):
                assert abs(row[k] - reference[k]) <= TREE_ATOL, (tree.to_list(), t, row[k], reference[k])


def test_tree_commands_well_conditioned_examples_are_compared(device):
    """Fixed trees spanning every operator match the reference at every sampled frame (guards the filter)."""
    spec = _crawler(claw=False)
    program = TreeProgram.from_dict({"trees": [
        ["sin", ["mul", "time", 7.0]],
        ["ifpos", ["sub", ["cos", ["mul", "time", 3.0]], 0.2], ["max", -0.4, ["neg", "time"]], ["abs", 0.6]],
        ["div", ["min", ["add", "time", 0.5], 1.5], ["add", 2.0, ["sin", "time"]]],
    ]})
    traj = simulate(spec, controls=[program], seconds=2.0, record_every=1, device=device)[0]
    times = _command_times(traj.frame_count)
    rng = np.random.default_rng(0)
    compared = 0
    for f, t in enumerate(times, start=1):
        reference = np.clip(program.commands([{"time": t}] * 3), -1.0, 1.0)
        for k, tree in enumerate(program.trees):
            if _well_conditioned(tree, float(t), rng):
                assert abs(traj.muscle_command[f, k] - reference[k]) <= TREE_ATOL
                compared += 1
    assert compared > 0.95 * 3 * len(times)


def test_tree_sensors_match_the_trajectory(device):
    """Trees reading own length and body height command what the recorded previous frame implies."""
    spec = _crawler(claw=False)
    program = TreeProgram.from_dict({"trees": [
        ["sin", ["mul", "time", 9.0]],
        ["mul", ["sub", "length", 1.0], 6.0],
        ["add", ["mul", "height", 20.0], ["mul", 0.5, ["cos", ["mul", "time", 5.0]]]],
    ]})
    traj = simulate(spec, controls=[program], seconds=2.0, record_every=1, device=device)[0]
    previous = slice(0, traj.frame_count - 1)
    length_ratio = traj.muscle_length[previous, 1]
    height = traj.com[previous, 1] - spec.rest_com[1]
    times = _command_times(traj.frame_count)
    np.testing.assert_allclose(traj.muscle_command[1:, 1], np.clip(6.0 * (length_ratio - 1.0), -1, 1), atol=1e-4)
    expected = np.clip(20.0 * height + 0.5 * np.cos(5.0 * times), -1, 1)
    np.testing.assert_allclose(traj.muscle_command[1:, 2], expected, atol=1e-4)
    assert np.ptp(length_ratio) > 0.01 and np.ptp(height) > 1e-3  # the sensors actually moved


def test_period_adds_the_slots_left_to_right_as_the_device_compiler_does():
    """period is the last slot end of np.cumsum (what the device tables use), on every Python: 0.1 + 0.2 + 0.3
    is 0.6000000000000001 left to right, while Python 3.12's compensated sum() gives 0.6."""
    program = OpcodeProgram(tuple(Op(OP_NOTHING, 0, 0.0, d) for d in (0.1, 0.2, 0.3)))
    assert program.period == float(np.cumsum([0.1, 0.2, 0.3])[-1]) == 0.6000000000000001
    rng = np.random.default_rng(3)
    for _ in range(50):
        p = OpcodeProgram.random(rng, 7, 2)
        assert p.period == float(np.cumsum([op.duration for op in p.ops])[-1])


def test_perturb_program_nudges_only_continuous_parameters_by_about_sigma():
    """Every kind: sigma 0 gives an equal program; sigma 1e-3 keeps kinds, targets and tree shapes, changes the
    continuous parameters by a relative ~1e-3 (never 1e-1), keeps magnitudes in [0, 1]; a bad sigma is an error."""
    from crawlies.optim.genomes import perturb_program

    rng = np.random.default_rng(5)
    programs = [OpcodeProgram.random(rng, 9, 2), TreeProgram.random(rng, 4),
                CpgProgram.from_vector(rng.random(CpgConfig().dimension(5)), 5)]
    for p in programs:
        assert perturb_program(p, np.random.default_rng(0), 0.0) == p
        q = perturb_program(p, np.random.default_rng(1), 1e-3)
        assert q != p and type(q) is type(p)
        if isinstance(p, OpcodeProgram):
            assert [(a.kind, a.target, a.stride, a.count, a.shift, a.hold) for a in p.ops] == [
                (b.kind, b.target, b.stride, b.count, b.shift, b.hold) for b in q.ops]
            old = np.array([[a.magnitude, a.duration] for a in p.ops])
            new = np.array([[b.magnitude, b.duration] for b in q.ops])
            assert ((new[:, 0] >= 0) & (new[:, 0] <= 1)).all()
        elif isinstance(p, TreeProgram):
            assert [t.size() for t in p.trees] == [t.size() for t in q.trees]
            assert [t.depth() for t in p.trees] == [t.depth() for t in q.trees]
            old, new = (np.array([n.value for t in x.trees for _, n in tree_nodes(t) if n.op == "const"])
                        for x in (p, q))
        else:
            old = np.array([p.frequency, p.amplitude])
            new = np.array([q.frequency, q.amplitude])
        rel = np.abs(new - old) / np.maximum(np.abs(old), 1e-12)
        assert rel.max() < 1e-2 and rel.max() > 0
    for bad in (-1e-6, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="sigma"):
            perturb_program(programs[0], rng, bad)
