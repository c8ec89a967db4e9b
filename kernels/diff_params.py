"""Chain rule from the device controller arrays to controller parameters (host side of the gradient).

The differentiable rollout differentiates with respect to the arrays a compiled
:class:`~crawlies.kernels.control.Control` holds (the same arrays the forward path reads): per-channel
CPG frequency/amplitude/phase/offset, and for op-codes the command tables, slot starts and loop
periods. Those are simple functions of the genome, mapped back here:

- a table entry is ±magnitude of the op whose write last set its channel (or a claw's constant ±1),
  replayed from the ops' own writes (``Op.writes``: a wave op writes each group member, possibly in
  other slots, and with ``hold`` the opposite command later), so d/d magnitude_j sums the entries op j
  is the source of, with their signs;
- slot start k is Σ_{j<k} duration_j and the period is Σ_j duration_j.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.spec import CreatureSpec
from crawlies.kernels.controllers import CpgConfig, OpcodeProgram
from crawlies.kernels.model import CompiledModel

#: Row order of a CPG gradient, shape (4, channel_count).
CPG_FIELDS = ("frequency", "amplitude", "phase", "offset")


def cpg_gradients(raw: Mapping[str, NDArray[np.float64]], cm: CompiledModel) -> list[NDArray[np.float64]]:
    """Per world, d fitness / d (frequency [1/Hz], amplitude, phase [1/rad], offset), shape (4, C)."""
    starts = cm.starts["channel"]
    stacked = np.stack([raw[f"cpg_{name}"] for name in CPG_FIELDS])
    return [stacked[:, starts[w] : starts[w + 1]].copy() for w in range(cm.world_count)]


def cpg_vector_gradient(grad: NDArray[np.float64], config: CpgConfig) -> NDArray[np.float64]:
    """d fitness / d genome for the unit-box genome of ``CpgProgram.from_vector`` (inside the box)."""
    g = np.asarray(grad, dtype=np.float64)
    c = g.shape[1]
    span = config.max_frequency - config.min_frequency
    frequency = g[0].sum(keepdims=True) if config.shared_frequency else g[0]
    return np.concatenate([frequency * span, g[1], g[2] * 2.0 * np.pi, g[3] * 2.0])[: config.dimension(c)]


def opcode_table_sources(
    program: OpcodeProgram, actuator_count: int, claw_count: int
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Where each entry of the (first-loop; later-loop) tables comes from, stacked as shape (2, slots, channels).

    Returns:
        source: Index of the op whose magnitude the entry is (-1: a constant).
        sign: -1 or +1 for op-sourced entries (the sign of the write: a contract write is -magnitude, an
            extend write +magnitude, a wave op's antagonist write the opposite of its member's write), else 0.
        constant: The value of constant entries (claws ±1, untouched channels 0).

    The tables of :func:`crawlies.kernels.control.opcode_tables` are ``sign · magnitude[source] + constant``.
    The writes are replayed exactly as ``opcode_tables`` replays them (``OpcodeProgram.slot_writes``: per
    slot, in op order, then member order; the last write to a channel wins), so a wave op is the source of
    every member entry it writes, in its own slot or in the slots its shift and hold send the writes to.
    """
    n_ch = actuator_count + claw_count
    n = len(program.ops)
    # Per slot, (channel, source op, sign, constant) in the order slot_writes applies them.
    writes: list[list[tuple[int, int, float, float]]] = [[] for _ in range(n)]
    for i, op in enumerate(program.ops):
        # The writes of the op at magnitude 1 are the signs d u / d magnitude (contract -1, extend +1, a wave
        # op's antagonist write flipped), in the same slots and order as at any magnitude.
        for slot, channel, u in replace(op, magnitude=1.0).writes(i, n, actuator_count):
            if channel >= actuator_count:  # claws: a constant ±1, whatever the magnitude
                writes[slot].append((channel, -1, 0.0, float(u)))
            else:
                writes[slot].append((channel, i, float(u), 0.0))
    source = np.full((2, n, n_ch), -1, dtype=np.int64)
    sign = np.zeros((2, n, n_ch))
    constant = np.zeros((2, n, n_ch))
    cur_src, cur_sign, cur_const = np.full(n_ch, -1), np.zeros(n_ch), np.zeros(n_ch)
    for loop in range(2):
        for k in range(n):
            for channel, src, sgn, const in writes[k]:
                cur_src[channel], cur_sign[channel], cur_const[channel] = src, sgn, const
            source[loop, k], sign[loop, k], constant[loop, k] = cur_src, cur_sign, cur_const
    return source, sign, constant


def opcode_parameter_gradient(
    program: OpcodeProgram,
    actuator_count: int,
    claw_count: int,
    d_tables: NDArray[np.float64],
    d_slot_start: NDArray[np.float64],
    d_period: float,
) -> NDArray[np.float64]:
    """d fitness / d ``program.parameters()`` (magnitude, duration per op) from the device-array gradients.

    Args:
        d_tables: d fitness / d (first-loop, later-loop) table entries, shape (2, slots, channels).
        d_slot_start: d fitness / d slot start [1/s], shape (slots,).
        d_period: d fitness / d loop period [1/s].
    """
    source, sign, _ = opcode_table_sources(program, actuator_count, claw_count)
    n = len(program.ops)
    d_magnitude = np.zeros(n)
    used = source >= 0
    np.add.at(d_magnitude, source[used], (sign * d_tables)[used])
    # start_k depends on every earlier duration: d/d duration_j = Σ_{k > j} d/d start_k (+ the period's).
    later_starts = np.concatenate([np.cumsum(d_slot_start[::-1])[::-1][1:], [0.0]])
    d_duration = later_starts + d_period
    return np.stack([d_magnitude, d_duration], axis=1).ravel()


def opcode_gradients(
    raw: Mapping[str, NDArray[np.float64]], programs: Sequence[OpcodeProgram], spec: CreatureSpec
) -> list[NDArray[np.float64]]:
    """Per world, d fitness / d ``parameters()`` from the gradients of the compiled op-code arrays."""
    n_ch = spec.channel_count
    out, slot0, row0 = [], 0, 0
    for w, program in enumerate(programs):
        n = len(program.ops)
        tables = np.stack([raw["op_first"][row0 : row0 + n * n_ch], raw["op_steady"][row0 : row0 + n * n_ch]])
        out.append(
            opcode_parameter_gradient(
                program,
                spec.actuator_count,
                len(spec.claws),
                tables.reshape(2, n, n_ch),
                raw["op_slot_start"][slot0 : slot0 + n],
                float(raw["op_period"][w]),
            )
        )
        slot0, row0 = slot0 + n, row0 + n * n_ch
    return out
