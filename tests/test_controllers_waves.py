"""Wave op-codes (an actuator group, optionally phase-shifted along it and with an antagonist write): device
commands match the plain-Python reference, their semantics by hand, validation, JSON format 2 and reading
format-1 files, and the GA's regroup mutation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from crawlies.creatures import CreatureBuilder
from crawlies.kernels.opcode_compile import opcode_tables
from crawlies.kernels.options import SimOptions
from crawlies.kernels.simulate import simulate
from crawlies.optim import operators as ops
from crawlies.optim.genomes import (
    CONTROLLER_FORMAT_VERSION,
    OP_CLOSE,
    OP_CONTRACT,
    OP_EXTEND,
    OP_NOTHING,
    OP_WAVE_CONTRACT,
    OP_WAVE_EXTEND,
    WAVE_KINDS,
    Op,
    OpcodeConfig,
    OpcodeProgram,
    program_from_dict,
    program_to_dict,
    wave_strides,
)

DT = SimOptions().dt
COMMAND_ATOL = 1e-5  # float32 device commands vs the float64 reference


def _ladder(cells: int = 3):
    """A 2D ladder of ``cells`` cells: bone rungs and diagonals, two muscle rails (2·cells muscles), a claw."""
    b = CreatureBuilder(2, "ladder")
    bottom = [b.node((0.1 * i, 0.03), radius=0.03, mass=0.1) for i in range(cells + 1)]
    top = [b.node((0.1 * i, 0.1), radius=0.03, mass=0.1) for i in range(cells + 1)]
    for i in range(cells + 1):
        b.bone(bottom[i], top[i])
    for i in range(cells):
        b.bone(bottom[i], top[i + 1])
        b.muscle(bottom[i], bottom[i + 1])
        b.muscle(top[i], top[i + 1])
    b.claw(bottom[0], strength=1e4)
    return b.build()


def _keep(times: np.ndarray, program: OpcodeProgram, margin: float = 3 * DT) -> np.ndarray:
    """Frames away from every slot boundary (where float32 and float64 time may disagree)."""
    phase = np.mod(times[:, None], program.period) - program.slot_starts()[None, :]
    near = (np.abs(phase) < margin) | (np.abs(phase - program.period) < margin)
    return ~near.any(axis=1)


def _check_device(spec, programs, device, seconds=2.5):
    trajs = simulate([spec] * len(programs), controls=programs, seconds=seconds, record_every=1, device=device)
    for program, traj in zip(programs, trajs, strict=True):
        times = (np.arange(1, traj.frame_count) - 1) * DT
        keep = _keep(times, program)
        n_act, n_claw = spec.actuator_count, len(spec.claws)
        expected = np.array([program.commands_at(t, n_act, n_claw) for t in times[keep]])
        np.testing.assert_allclose(traj.muscle_command[1:][keep], expected[:, :n_act], atol=COMMAND_ATOL)


def test_wave_ops_match_reference_on_device(device):
    """Every wave variant — group at once, shifts ±1/±2, holds, strides wrapping the actuator count — and
    single ops mixed in give the reference commands over several loops."""
    spec = _ladder()
    program = OpcodeProgram(
        (
            Op(OP_WAVE_CONTRACT, 1, 0.8, 0.13, stride=2, count=3, shift=1, hold=2),
            Op(OP_EXTEND, 0, 0.5, 0.11),
            Op(OP_WAVE_EXTEND, 5, 0.6, 0.17, stride=4, count=6, shift=-2),
            Op(OP_NOTHING, 0, 0.0, 0.09),
            Op(OP_WAVE_CONTRACT, 2, 1.0, 0.12, stride=1, count=4, shift=0, hold=5),
            Op(OP_CLOSE, 0, 1.0, 0.1),
            Op(OP_CONTRACT, 3, 0.3, 0.14),
        )
    )
    program.validate(spec.actuator_count, 1)
    _check_device(spec, [program], device)


@pytest.mark.parametrize("seed", range(3))
def test_random_wave_programs_match_reference_on_device(device, seed):
    """Random programs drawn with waves likely (several worlds at once) match the reference away from slot edges."""
    spec = _ladder()
    rng = np.random.default_rng(seed)
    config = OpcodeConfig(min_ops=2, max_ops=9, min_duration=0.03, max_duration=0.3, wave_weight=4.0, max_hold=9)
    programs = [OpcodeProgram.random(rng, spec.actuator_count, 1, config) for _ in range(6)]
    assert any(op.kind in WAVE_KINDS for p in programs for op in p.ops)
    _check_device(spec, programs, device)


def test_wave_semantics_by_hand():
    """Member k of a wave at slot i is written at slot (i + k·shift) mod n, its opposite hold slots later;
    every loop writes the same slots (wrapped writes too), the first from zero, later ones from the previous
    loop's end."""
    program = OpcodeProgram(
        (
            Op(OP_WAVE_CONTRACT, 1, 0.5, 0.1, stride=2, count=3, shift=1, hold=2),  # muscles 1, 3, 0 (mod 5)
            Op(OP_NOTHING, 0, 0.0, 0.1),
            Op(OP_NOTHING, 0, 0.0, 0.1),
            Op(OP_EXTEND, 2, 0.25, 0.1),
        )
    )
    first, steady = opcode_tables(program, 5, 0)
    m = 0.5
    np.testing.assert_allclose(
        first,
        [
            [m, -m, 0, 0, 0],  # slot 0: member 0 (muscle 1) contracts; member 2's release wraps to slot 4 ≡ 0
            [m, -m, 0, -m, 0],  # slot 1: member 1 (muscle 3)
            [-m, m, 0, -m, 0],  # slot 2: member 2 (muscle 0); member 0 released (hold 2)
            [-m, m, 0.25, m, 0],  # slot 3: member 1 released; the extend op
        ],
    )
    np.testing.assert_allclose(
        steady,
        [
            [m, -m, 0.25, m, 0],
            [m, -m, 0.25, -m, 0],
            [-m, m, 0.25, -m, 0],
            [-m, m, 0.25, m, 0],
        ],
    )
    t = np.array([0.05, 0.15, 0.25, 0.35, 0.45, 0.55, 1.05])
    rows = [first[0], first[1], first[2], first[3], steady[0], steady[1], steady[2]]
    for ti, row in zip(t, rows, strict=True):
        np.testing.assert_allclose(program.commands_at(ti, 5, 0), row)


def test_single_op_programs_compile_as_before():
    """Programs without wave ops: each op writes only its own slot (the format-1 semantics)."""
    program = OpcodeProgram((Op(OP_CONTRACT, 1, 0.3, 0.1), Op(OP_CLOSE, 0, 1.0, 0.2), Op(OP_EXTEND, 0, 0.7, 0.1)))
    assert program.slot_writes(2) == [[(1, -0.3)], [(2, 1.0)], [(0, 0.7)]]


@pytest.mark.parametrize(
    ("op", "field"),
    [
        (Op(OP_WAVE_CONTRACT, 0, 0.5, 0.1, stride=0, count=2), "stride"),
        (Op(OP_WAVE_CONTRACT, 0, 0.5, 0.1, count=7), "count"),
        (Op(OP_WAVE_EXTEND, 0, 0.5, 0.1, count=0), "count"),
        (Op(OP_WAVE_EXTEND, 0, 0.5, 0.1, count=2, shift=3), "shift"),
        (Op(OP_WAVE_EXTEND, 0, 0.5, 0.1, count=2, hold=13), "hold"),
        (Op(OP_WAVE_EXTEND, 6, 0.5, 0.1, count=2), "target"),
        (Op(OP_CONTRACT, 0, 0.5, 0.1, count=2), "stride, count, shift, hold"),
        (Op(7, 0, 0.5, 0.1), "kind"),
    ],
)
def test_validation_names_the_bad_group_field(op, field):
    """Out-of-range wave genes, and group genes on a single-channel op, are rejected naming the field."""
    program = OpcodeProgram((op, Op(OP_NOTHING, 0, 0.0, 0.1)))
    with pytest.raises(ValueError, match=f"op 0: {field}"):
        program.validate(6, 1)


def test_json_round_trip_and_format_1_files():
    """Format-2 dicts round-trip exactly through JSON; format-1 files (4-entry ops) still load; format 1 with
    wave entries and unknown versions are rejected."""
    rng = np.random.default_rng(3)
    config = OpcodeConfig(wave_weight=3.0)
    for _ in range(20):
        program = OpcodeProgram.random(rng, 6, 2, config)
        d = json.loads(json.dumps(program_to_dict(program)))
        assert d["format_version"] == CONTROLLER_FORMAT_VERSION == 2
        assert program_from_dict(d) == program
    old = {"format_version": 1, "kind": "opcodes", "ops": [[1, 2, 0.5, 0.2], [3, 0, 1.0, 0.1], [0, 0, 0.0, 0.3]]}
    assert program_from_dict(old) == OpcodeProgram(
        (Op(OP_CONTRACT, 2, 0.5, 0.2), Op(OP_CLOSE, 0, 1.0, 0.1), Op(OP_NOTHING, 0, 0.0, 0.3))
    )
    wave_in_v1 = {"format_version": 1, "kind": "opcodes", "ops": [[5, 0, 0.5, 0.2, 1, 2, 1, 0]]}
    with pytest.raises(ValueError, match=r"f\.json: controller \(opcodes\): op 0: expected a list of 4 numbers"):
        program_from_dict(wave_in_v1, source="f.json")
    with pytest.raises(ValueError, match="format_version"):
        program_from_dict({**old, "format_version": 4})


def test_wave_strides_are_divisors():
    """Random wave strides are the proper divisors of the actuator count (1 for a single actuator)."""
    assert wave_strides(16) == [1, 2, 4, 8]
    assert wave_strides(30) == [1, 2, 3, 5, 6, 10, 15]
    assert wave_strides(1) == [1]
    assert wave_strides(7) == [1]


def test_regroup_changes_only_group_genes_and_stays_valid():
    """The regroup mutation keeps kind, magnitude and duration and draws valid group genes."""
    rng = np.random.default_rng(0)
    config = OpcodeConfig()
    op = Op(OP_WAVE_EXTEND, 3, 0.7, 0.2, stride=2, count=4, shift=1, hold=3)
    for _ in range(50):
        new = ops.regroup_op(op, rng, 12, config)
        assert (new.kind, new.magnitude, new.duration) == (op.kind, op.magnitude, op.duration)
        assert ops.op_is_valid(new, 12, 0)
        OpcodeProgram((new,)).validate(12, 0, OpcodeConfig(min_ops=1))


def test_wave_weight_zero_draws_no_waves():
    """wave_weight = 0 restores the single-channel alphabet."""
    rng = np.random.default_rng(1)
    config = OpcodeConfig(wave_weight=0.0)
    programs = [OpcodeProgram.random(rng, 8, 1, config) for _ in range(50)]
    assert not any(op.kind in WAVE_KINDS for p in programs for op in p.ops)


# -- the batched compiler ------------------------------------------------------------------------------------
def _mixed_batch(seed: int, count: int):
    """``count`` random programs (wave ops, claws, nothing ops, negative shifts) over two morphologies."""
    from crawlies.creatures.library import builtin_creature

    rng = np.random.default_rng(seed)
    specs = [_ladder(3), builtin_creature("crab-3d"), _ladder(2)]
    config = OpcodeConfig(min_ops=1, max_ops=12, wave_weight=3.0, max_hold=12)
    worlds = [specs[i] for i in rng.integers(0, len(specs), count)]
    programs = [OpcodeProgram.random(rng, s.actuator_count, len(s.claws), config) for s in worlds]
    return worlds, programs


@pytest.mark.parametrize("fill_loop_slots", [64, 0], ids=["slot-by-slot fill", "accumulate fill"])
@pytest.mark.parametrize("seed", range(4))
def test_batched_opcode_compiler_equals_the_program_loop(seed, fill_loop_slots, monkeypatch):
    """The NumPy batch compiler gives the per-program loop's arrays bit for bit (mixed morphologies), with
    either way of carrying commands forward from slot to slot."""
    import crawlies.kernels.opcode_compile as opcode_compile
    from crawlies.kernels.opcode_compile import opcode_batch_arrays, opcode_loop_arrays

    monkeypatch.setattr(opcode_compile, "_FILL_LOOP_SLOTS", fill_loop_slots)
    worlds, programs = _mixed_batch(seed, 64)
    actuators = np.array([s.actuator_count for s in worlds])
    claws = np.array([len(s.claws) for s in worlds])
    assert any(op.kind in WAVE_KINDS and op.hold for p in programs for op in p.ops)
    assert any(op.kind in WAVE_KINDS and op.shift < 0 for p in programs for op in p.ops)
    batch, loop = opcode_batch_arrays(programs, actuators, claws), opcode_loop_arrays(programs, worlds)
    for got, want in zip(batch, loop, strict=True):
        assert got.shape == want.shape
        np.testing.assert_array_equal(got, want)


def test_batched_opcode_compiler_reports_the_bad_program_as_before():
    """A bad op in world 5 of a batch: the error names the world and the op field, as the loop did."""
    from crawlies.kernels.control import compile_control
    from crawlies.kernels.model import compile_model

    worlds, programs = _mixed_batch(0, 8)
    spec = worlds[5]
    programs[5] = OpcodeProgram((Op(OP_NOTHING, 0, 0.0, 0.1), Op(OP_CONTRACT, spec.actuator_count, 0.5, 0.1)))
    cm = compile_model(worlds, "cpu")
    with pytest.raises(ValueError, match=r"world 5: opcodes: op 1: target"):
        compile_control(cm, programs, 1.0)
    programs[5] = OpcodeProgram((Op(OP_EXTEND, 0, float("nan"), 0.1),))
    with pytest.raises(ValueError, match=r"world 5: opcodes: op 0: magnitude"):
        compile_control(cm, programs, 1.0)
