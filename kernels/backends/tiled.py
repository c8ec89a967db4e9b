"""GPU-native forward rollout: one thread block per world, one thread per node.

Each step, the block shares its nodes' positions and velocities through tiles (shared memory); every
thread then *gathers* the springs and angular springs incident to its node and sums their forces on it
— each spring is evaluated by both its end threads, so no atomics are needed — and integrates its own
node. Channel commands are computed by one thread per channel and shared the same way. One block-wide
reduction per step gives the COM height (fitness) and the failure count, so a failed world stops as a
whole. State stays in registers for the whole rollout; only the final state is written back.

The physics is the same ``@wp.func`` force laws the fused backend uses, and the step's shared pieces
(:mod:`crawlies.kernels.step`: muscle lag, control clock, sensors, work, failure bound); a test checks
both give the same final state. On the CPU, Warp runs one thread per block, so this backend is CUDA-only
(the CPU keeps :mod:`crawlies.kernels.backends.fused`; tests run it under ``wp.config.enable_cpu_blocks``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from crawlies.creatures.spec import CreatureSpec
from crawlies.kernels.backends.contract import Recording, no_frames
from crawlies.kernels.control import (
    Control,
    channel_command,
    cpg_lag_next,
    cpg_lagged_command,
    opcode_advance,
    opcode_command,
)
from crawlies.kernels.model import CompiledModel, Model
from crawlies.kernels.physics import SimParams, State, angular_force, claw_force, integrate_node, spring_force
from crawlies.kernels.step import (
    add_work,
    angular_sensor,
    body_tilt,
    claw_sensor,
    control_due,
    control_time,
    foot_load,
    frame_after,
    muscle_natural_next,
    muscle_power,
    node_in_bounds,
    spring_sensor,
    torque_power,
    world_fails,
)

wp.set_module_options({"enable_backward": False})

RECORDS_FULL = False

#: Default layout of :func:`build_incidence` (its ``split`` argument): ``True`` split, ``False`` gather,
#: ``None`` chosen per population by :func:`auto_split`.
SPLIT: bool | None = None
#: Wave model of the automatic layout (:func:`auto_split`). The kernels' register use lets an SM hold
#: ``RESIDENT_LANES_PER_SM`` of their threads, so blocks run in waves of ``RESIDENT_LANES_PER_SM / block
#: threads × SMs``, each about as long as the first. A split world takes a block to itself, four gather worlds
#: share one, so the split layout wins while it needs fewer than :data:`GATHER_WAVE_RATIO` waves per gather
#: wave (the ratio of their wave times); populations whose split worlds take under :data:`SPLIT_GATHER_RATIO` ×
#: the gather lanes always take it. The sweeps these numbers come from are in benchmarks/sim-gpu.md.
RESIDENT_LANES_PER_SM = 256
GATHER_WAVE_RATIO = 2.65
SPLIT_GATHER_RATIO = 4
#: SMs of the GPU the wave model was measured on; also what a CPU (blocks emulated) is taken to have.
REFERENCE_SM_COUNT = 132
#: Most lanes a world may take: CUDA's limit on threads per block.
MAX_LANES = 1024


def _lanes(width: int) -> int:
    """Lanes per world for a world whose widest per-lane list has ``width`` entries: the next power of two."""
    return 1 << max(width - 1, 1).bit_length()


def waves(world_count: int, lanes: int, sm_count: int = REFERENCE_SM_COUNT, block_dim: int = 64) -> int:
    """How many waves of resident blocks ``world_count`` worlds of ``lanes`` lanes take on ``sm_count`` SMs
    (blocks of ``max(lanes, block_dim)`` threads, as :func:`build_incidence` lays them out)."""
    threads = max(lanes, block_dim)
    blocks = -(-world_count // (threads // lanes))
    per_wave = max(RESIDENT_LANES_PER_SM // threads, 1) * max(sm_count, 1)
    return -(-blocks // per_wave)


def auto_split(world_count: int, split_lanes: int, gather_lanes: int, sm_count: int = REFERENCE_SM_COUNT,
               block_dim: int = 64) -> bool:
    """Whether the split layout is the faster for ``world_count`` worlds of ``split_lanes`` lanes each (split)
    or ``gather_lanes`` (gather) on a GPU of ``sm_count`` SMs: yes unless split worlds are at least
    :data:`SPLIT_GATHER_RATIO` times as wide and take :data:`GATHER_WAVE_RATIO` times as many :func:`waves`
    or more."""
    if split_lanes < SPLIT_GATHER_RATIO * gather_lanes:
        return True
    split_waves = waves(world_count, split_lanes, sm_count, block_dim)
    return split_waves < GATHER_WAVE_RATIO * waves(world_count, gather_lanes, sm_count, block_dim)


def _sm_count(device) -> int:
    return int(getattr(wp.get_device(device), "sm_count", 0) or REFERENCE_SM_COUNT)


def suits(spec: CreatureSpec) -> bool:
    """Whether the tiled kernel can run ``spec`` (one lane per node and per channel fits a block)."""
    return _lanes(max(spec.node_count, spec.channel_count)) <= MAX_LANES


@wp.struct
class Incidence:
    """Per-node gather lists (CSR over global nodes) and per-entry muscle state."""

    spring_start: wp.array(dtype=wp.int32)  # (node_count + 1,)
    spring_index: wp.array(dtype=wp.int32)  # global spring
    spring_sign: wp.array(dtype=wp.float32)  # +1: this node is the spring's a end, -1: its b end
    spring_natural: wp.array(dtype=wp.float32)  # this entry's copy of the natural length [m]
    angular_start: wp.array(dtype=wp.int32)  # (node_count + 1,)
    angular_index: wp.array(dtype=wp.int32)
    angular_role: wp.array(dtype=wp.int32)  # 0: arm end a, 1: vertex b, 2: arm end c
    node_claw: wp.array(dtype=wp.int32)  # claw on this node, -1 if none
    shared_params: int  # 1: every world shares world 0's morphology, whose element arrays are read for all
    entries_per_world: int  # template: muscle-state entries per world (spring_natural is (W * entries,))


@dataclass
class TiledModel:
    cm: CompiledModel
    incidence: Incidence
    block_dim: int
    stride: int  # lanes per world
    rest_natural: wp.array  # initial value of incidence.spring_natural, restored before every rollout
    split: bool = False  # elements spread over lanes (see build_incidence)
    angular: bool = True  # some world has angular springs (else the kernel is compiled without them)


def build_incidence(cm: CompiledModel, *, block_dim: int = 64, split: bool | None = None) -> TiledModel:
    """Gather lists for every node, and the block layout: each world gets the next power of two lanes
    at or above max(nodes, channels), and ``block_dim / stride`` worlds share a block.

    ``split``: lane j also evaluates spring j and angular spring j of its world (the world gets lanes
    for its widest element list) and keeps that muscle's natural length in a register; each node
    lane then sums its elements' forces from shared memory instead of evaluating every incident
    spring itself, so a step's critical path is one spring and one angular spring, not a node's
    whole neighbourhood. ``None``: :data:`SPLIT`, and where that is ``None`` too, :func:`auto_split` for
    this population on this device. A world with more springs than :data:`MAX_LANES` takes the gather
    layout.

    Raises:
        ValueError: a world has more nodes or channels than :data:`MAX_LANES` (see :func:`suits`).

    When every world has the same morphology, the lists cover world 0 only and every world reads world
    0's element parameters: a few kilobytes that stay in cache, instead of a copy per world streamed from
    memory every step.
    """
    m, d = cm.model, cm.device
    template = all(s is cm.specs[0] or s == cm.specs[0] for s in cm.specs)
    nodes = cm.specs[0].node_count if template else cm.node_count
    springs = cm.specs[0].spring_count if template else cm.spring_count
    angulars = len(cm.specs[0].angular_springs) if template else cm.angular_count
    claws = len(cm.specs[0].claws) if template else cm.claw_count
    a, b = m.spring_a.numpy()[:springs], m.spring_b.numpy()[:springs]
    rest = m.spring_rest_length.numpy()[:springs]
    ends = np.concatenate([a, b])
    order = np.argsort(ends, kind="stable")
    spring_index = np.concatenate([np.arange(len(a)), np.arange(len(b))])[order]
    sign = np.concatenate([np.ones(len(a)), -np.ones(len(b))])[order]
    spring_start = np.concatenate([[0], np.cumsum(np.bincount(ends, minlength=nodes))])
    aa, ab, ac = (x.numpy()[:angulars] for x in (m.angular_a, m.angular_b, m.angular_c))
    aends = np.concatenate([aa, ab, ac])
    aorder = np.argsort(aends, kind="stable")
    angular_index = np.tile(np.arange(angulars), 3)[aorder]
    role = np.repeat(np.arange(3), angulars)[aorder]
    angular_start = np.concatenate([[0], np.cumsum(np.bincount(aends, minlength=nodes))])
    node_claw = np.full(nodes, -1)
    node_claw[m.claw_node.numpy()[:claws]] = np.arange(claws)
    natural = rest[spring_index]
    if template:
        natural = np.tile(natural, cm.world_count)

    inc = Incidence()
    inc.spring_start = wp.array(spring_start.astype(np.int32), dtype=wp.int32, device=d)
    inc.spring_index = wp.array(spring_index.astype(np.int32), dtype=wp.int32, device=d)
    inc.spring_sign = wp.array(sign.astype(np.float32), dtype=wp.float32, device=d)
    inc.spring_natural = wp.array(natural.astype(np.float32), dtype=wp.float32, device=d)
    inc.angular_start = wp.array(angular_start.astype(np.int32), dtype=wp.int32, device=d)
    inc.angular_index = wp.array(np.maximum(angular_index, 0).astype(np.int32), dtype=wp.int32, device=d)
    inc.angular_role = wp.array(role.astype(np.int32), dtype=wp.int32, device=d)
    inc.node_claw = wp.array(node_claw.astype(np.int32), dtype=wp.int32, device=d)
    inc.shared_params = int(template)
    inc.entries_per_world = int(len(spring_index)) if template else 0
    widest = max(max(s.node_count, s.channel_count) for s in cm.specs)
    if _lanes(widest) > MAX_LANES:
        raise ValueError(f"tiled kernel: a world needs one lane per node and per channel, at most {MAX_LANES}; "
                         f"got {widest} (use the fused or unrolled path)")
    split = SPLIT if split is None else bool(split)
    elements = max(max(s.spring_count, len(s.angular_springs)) for s in cm.specs)
    if split is None:
        split = auto_split(cm.world_count, _lanes(max(widest, elements)), _lanes(widest), _sm_count(d), block_dim)
    if split and _lanes(max(widest, elements)) > MAX_LANES:
        split = False  # more springs than a block has lanes: every node gathers its own springs instead
    if split:
        widest = max(widest, elements)
    stride = _lanes(widest)
    block_dim = max(stride, block_dim)
    angular = any(len(s.angular_springs) > 0 for s in cm.specs)
    return TiledModel(cm, inc, block_dim, stride, wp.clone(inc.spring_natural), split, angular)


@wp.func
def angular_add(f: wp.vec3, role: int, fa: wp.vec3, fc: wp.vec3):
    """``f`` plus an angular spring's force on its arm end a (role 0), vertex b (1) or arm end c (2)."""
    if role == 0:
        return f + fa
    if role == 1:
        return f - fa - fc
    return f + fc


def _make_rollout_tiled(split: bool, angular: bool):
    """The block-per-world kernel for one layout (``split``: see :func:`build_incidence`), with or without
    angular springs; the code not taken is left out at code generation (``wp.static``), so each variant
    compiles alone and a population without angular springs spends no step on them.

    The kernel is one long function on purpose. Each step is a sequence of block-wide ``wp.tile`` collectives
    (positions, velocities, grips; commands; the split lanes' forces; the per-world sums) that every thread
    of the block must reach in the same order, with per-lane work between them, and each lane's state — its
    node, claw, muscle length, op-code slot, CPG lag, power, COM maximum, frozen flag and the split lane's
    element parameters, loaded once before the loop — stays in registers across those barriers for all
    steps. A ``@wp.func`` per phase would take that state and the step's tiles by value and hand the
    changed part back as a tuple every step, which hides the barrier order that correctness depends on
    instead of making it clearer.
    """

    @wp.kernel(module="unique", enable_backward=False)
    def _rollout_tiled(
        m: Model,
        c: Control,
        s: State,
        p: SimParams,
        inc: Incidence,
        steps: int,
        stride: int,
        rec_q: wp.array2d(dtype=wp.vec3),
        rec_every: int,
    ):
        block, lane = wp.tid()
        # `stride` lanes per world: a block holds block_dim / stride worlds side by side.
        slot = lane / stride
        local = lane - slot * stride
        base = slot * stride  # this world's first lane in the block's tiles
        w = wp.min(block * (wp.block_dim() / stride) + slot, m.world_node_start.shape[0] - 2)
        live = block * (wp.block_dim() / stride) + slot < m.world_node_start.shape[0] - 1
        n0 = m.world_node_start[w]
        nn = m.world_node_start[w + 1] - n0
        chan0 = m.world_channel_start[w]
        nch = m.world_channel_start[w + 1] - chan0
        dims = m.world_dims[w]
        active = live and local < nn
        node = n0 + wp.min(local, nn - 1)
        # Element parameters come from the "parameter world": world 0 for a template population.
        tw = w * (1 - inc.shared_params)
        pn0 = m.world_node_start[tw]
        pnode = pn0 + wp.min(local, nn - 1)
        nat0 = w * inc.entries_per_world
        q = s.node_q[node]
        qd = s.node_qd[node]
        mass = m.node_mass[pnode]
        radius = m.node_radius[pnode]
        friction = m.node_friction[pnode]
        claw = inc.node_claw[pnode]
        claw_state = claw - m.world_claw_start[tw] + m.world_claw_start[w]
        anchor = wp.vec3(0.0)
        grip = int(0)
        power = float(0.0)
        com_max = s.world_com_max_y[w]
        height = float(0.0)
        command = float(0.0)
        # Contact feedback of a CPG: this lane's channel's phase lag (see control.cpg_lag_next), in a register.
        feedback = c.kind == 2 and c.cpg_feedback_on != 0 and live and local < nch
        cpg_lag = float(0.0)
        if feedback:
            cpg_lag = s.channel_lag[chan0 + local]
        frozen = int(0)
        failed_step = int(-1)
        # split: this lane's spring and angular spring (local index `local`), from the parameter world.
        ps0 = m.world_spring_start[tw]
        ns = m.world_spring_start[w + 1] - m.world_spring_start[w]
        pa0 = m.world_angular_start[tw]
        na = m.world_angular_start[w + 1] - m.world_angular_start[w]
        own_spring = wp.static(split) and live and local < ns
        own_angular = wp.static(split) and live and local < na
        si = ps0 + wp.min(local, wp.max(ns - 1, 0))
        ai = pa0 + wp.min(local, wp.max(na - 1, 0))
        spring_state = m.world_spring_start[w] + wp.min(local, wp.max(ns - 1, 0))
        own_natural = float(0.0)
        # The split lane's element parameters, loaded once: in the step loop they would be reloaded every
        # step (the compiler cannot hoist loads across the tiles' barriers), on the step's critical path.
        own_ch = int(-1)
        own_rest = float(1.0)
        own_min = float(1.0)
        own_max = float(1.0)
        own_tc = float(1.0)
        own_k = float(0.0)
        own_d = float(0.0)
        own_cap = float(0.0)
        own_la = int(0)
        own_lb = int(0)
        if own_spring:
            own_natural = s.spring_natural[spring_state]
            own_ch = m.spring_channel[si]
            own_rest = m.spring_rest_length[si]
            own_min = m.spring_min_ratio[si]
            own_max = m.spring_max_ratio[si]
            own_tc = m.spring_time_constant[si]
            own_k = m.spring_stiffness[si]
            own_d = m.spring_damping[si]
            own_cap = m.spring_max_force[si]
            own_la = base + m.spring_a[si] - pn0
            own_lb = base + m.spring_b[si] - pn0
        ang_ch = int(-1)
        ang_target = float(0.0)
        ang_range = float(0.0)
        ang_k = float(0.0)
        ang_d = float(0.0)
        ang_cap = float(0.0)
        ang_la = int(0)
        ang_lb = int(0)
        ang_lc = int(0)
        if own_angular:
            ang_ch = m.angular_channel[ai]
            ang_target = m.angular_target[ai]
            ang_range = m.angular_range[ai]
            ang_k = m.angular_stiffness[ai]
            ang_d = m.angular_damping[ai]
            ang_cap = m.angular_max_torque[ai]
            ang_la = base + m.angular_a[ai] - pn0
            ang_lb = base + m.angular_b[ai] - pn0
            ang_lc = base + m.angular_c[ai] - pn0
        # Op-codes: the slot is advanced from the last control step's (opcode_advance) and the command
        # reloaded only when it changes.
        op0 = int(0)
        op_count = int(0)
        if c.kind == 3:
            op0 = c.op_world_start[w]
            op_count = c.op_world_start[w + 1] - op0
        op_slot = int(0)
        op_loop = float(-1.0)
        op_last_slot = int(-1)
        op_last_later = bool(False)
        # This node's gather lists (loop bounds loaded once, not every step).
        sp_lo = inc.spring_start[pnode]
        sp_hi = inc.spring_start[pnode + 1]
        an_lo = inc.angular_start[pnode]
        an_hi = inc.angular_start[pnode + 1]
        if rec_every > 0 and active:
            rec_q[0, node] = q
        # The trees' height sensor before the first step, from the state and written as the fused kernel's
        # body_sensors writes it (a node-by-node multiply-add, which the compiler fuses the same way): at rest
        # it is a rounding error, not 0, and a tree branching on its sign must branch as the fused kernel does.
        tq0 = wp.tile(q, preserve_type=True)
        com0 = float(0.0)
        for j in range(nn):
            com0 += m.node_mass[pn0 + j] * tq0[base + j][1]
        height = com0 / m.world_mass[w] - m.world_rest_com[w][1]
        for step in range(steps):
            tq = wp.tile(q, preserve_type=True)
            tqd = wp.tile(qd, preserve_type=True)
            tgrip = wp.tile(grip)
            # Channels: lane `local` owns channel chan0 + local. A block's empty world slots (past the last
            # world) stand in for the last world, so they must not run its trees: the interpreter's stack is in
            # global memory, one per channel, and two lanes pushing to it at once corrupt each other.
            if control_due(p, step) and c.kind != 0 and live and local < nch:
                t = control_time(p, step)
                ratio = float(1.0)
                contact = float(0.0)
                tilt = float(0.0)
                if c.kind == 4:
                    g = chan0 + local
                    e = m.channel_element[g]
                    kind = m.channel_kind[g]
                    if kind == 0:
                        sa = m.spring_a[e]
                        sb = m.spring_b[e]
                        ratio, contact = spring_sensor(p, tq[base + sa - n0], tq[base + sb - n0],
                                                       m.spring_rest_length[e], m.node_radius[sa], m.node_radius[sb])
                    elif kind == 1:
                        aa = m.angular_a[e]
                        ac = m.angular_c[e]
                        ratio = angular_sensor(tq[base + aa - n0], tq[base + ac - n0], m.node_rest[aa], m.node_rest[ac])
                    else:
                        cn = m.claw_node[e]
                        ratio, contact = claw_sensor(p, tq[base + cn - n0], m.node_radius[cn], tgrip[base + cn - n0])
                    tilt = body_tilt(tq[base + m.world_head_node[w] - n0], tq[base + m.world_tail_node[w] - n0],
                                     m.world_rest_tilt[w])
                if c.kind == 3:
                    op_slot, op_loop = opcode_advance(c, w, op0, op_count, t, op_slot, op_loop)
                    later = op_loop >= 1.0
                    if op_slot != op_last_slot or later != op_last_later:
                        op_last_slot = op_slot
                        op_last_later = later
                        command = wp.clamp(opcode_command(c, w, int(local), nch, op_slot, later), -1.0, 1.0)
                elif feedback:
                    g = chan0 + local
                    foot = c.cpg_foot[g]
                    if foot >= 0:
                        load = foot_load(p, tq[base + foot - n0], m.node_radius[foot], m.node_mass[foot],
                                         m.world_mass[w])
                        cpg_lag = cpg_lag_next(c, g, t, cpg_lag, load, p)
                    command = wp.clamp(cpg_lagged_command(c, g, t, cpg_lag), -1.0, 1.0)
                else:
                    command = channel_command(m, c, w, chan0 + local, t, 0, False, ratio, contact, height, tilt)
            tcmd = wp.tile(command)

            f = wp.vec3(0.0)
            if wp.static(split):
                fs = wp.vec3(0.0)
                if own_spring:
                    if own_ch >= 0:
                        own_natural = muscle_natural_next(
                            own_natural, tcmd[base + own_ch], own_rest, own_min, own_max, own_tc, p.dt
                        )
                    fs, rel_v = spring_force(
                        tq[own_la], tq[own_lb], tqd[own_la], tqd[own_lb], own_natural, own_k, own_d, own_cap
                    )
                    if own_ch >= 0:
                        power += muscle_power(fs, rel_v)
                tfs = wp.tile(fs, preserve_type=True)
                if active:
                    for k in range(sp_lo, sp_hi):
                        f = f + tfs[base + inc.spring_index[k] - ps0] * inc.spring_sign[k]
                if wp.static(angular):
                    fa = wp.vec3(0.0)
                    fc = wp.vec3(0.0)
                    if own_angular:
                        target = ang_target
                        if ang_ch >= 0:
                            target = target + tcmd[base + ang_ch] * ang_range
                        fa, fc, pw = angular_force(
                            tq[ang_la],
                            tq[ang_lb],
                            tq[ang_lc],
                            tqd[ang_la],
                            tqd[ang_lb],
                            tqd[ang_lc],
                            target,
                            ang_k,
                            ang_d,
                            ang_cap,
                            dims,
                        )
                        if ang_ch >= 0:
                            power += torque_power(pw)
                    tfa = wp.tile(fa, preserve_type=True)
                    tfc = wp.tile(fc, preserve_type=True)
                    if active:
                        for k in range(an_lo, an_hi):
                            la = base + inc.angular_index[k] - pa0
                            f = angular_add(f, inc.angular_role[k], tfa[la], tfc[la])
            elif active:
                for k in range(sp_lo, sp_hi):
                    i = inc.spring_index[k]
                    natural = inc.spring_natural[nat0 + k]
                    ch = m.spring_channel[i]
                    if ch >= 0:
                        natural = muscle_natural_next(
                            natural,
                            tcmd[base + ch],
                            m.spring_rest_length[i],
                            m.spring_min_ratio[i],
                            m.spring_max_ratio[i],
                            m.spring_time_constant[i],
                            p.dt,
                        )
                        inc.spring_natural[nat0 + k] = natural
                    la = base + m.spring_a[i] - pn0
                    lb = base + m.spring_b[i] - pn0
                    fa, rel_v = spring_force(
                        tq[la], tq[lb], tqd[la], tqd[lb], natural, m.spring_stiffness[i], m.spring_damping[i],
                        m.spring_max_force[i],
                    )
                    f = f + fa * inc.spring_sign[k]
                    if ch >= 0:
                        power += 0.5 * muscle_power(fa, rel_v)  # each end's lane adds half
                if wp.static(angular):
                    for k in range(an_lo, an_hi):
                        i = inc.angular_index[k]
                        role = inc.angular_role[k]
                        target = m.angular_target[i]
                        ch = m.angular_channel[i]
                        if ch >= 0:
                            target = target + tcmd[base + ch] * m.angular_range[i]
                        la = base + m.angular_a[i] - pn0
                        lb = base + m.angular_b[i] - pn0
                        lc = base + m.angular_c[i] - pn0
                        fa, fc, pw = angular_force(
                            tq[la],
                            tq[lb],
                            tq[lc],
                            tqd[la],
                            tqd[lb],
                            tqd[lc],
                            target,
                            m.angular_stiffness[i],
                            m.angular_damping[i],
                            m.angular_max_torque[i],
                            dims,
                        )
                        f = angular_add(f, role, fa, fc)
                        if ch >= 0:
                            power += torque_power(pw) / 3.0  # each of the three nodes' lanes adds a third
            if active and claw >= 0:
                closed = tcmd[base + m.claw_channel[claw]] > 0.0
                fcl, anchor, grip = claw_force(p, q, qd, anchor, grip, closed, radius, m.claw_stiffness[claw],
                                               m.claw_damping[claw], m.claw_strength[claw])
                f = f + fcl
            q_new, qd_new = integrate_node(p, q, qd, f, mass, radius, friction, dims)
            bad = float(0.0)
            my = float(0.0)
            if active:
                my = mass * q_new[1]
                if not node_in_bounds(p, q_new, qd_new):
                    bad = 1.0
            # Per-world sums by gathering the world's lanes from shared memory (worlds share the block).
            tsum = wp.tile(wp.vec2(my, bad), preserve_type=True)
            total = wp.vec2(0.0)
            for j in range(nn):
                total = total + tsum[base + j]
            if frozen == 0:
                if world_fails(total[1] > 0.0, total[0]):
                    frozen = 1
                    failed_step = step
                else:
                    q = q_new
                    qd = qd_new
                    com_y = total[0] / m.world_mass[w]
                    com_max = wp.max(com_max, com_y)
                    height = com_y - m.world_rest_com[w][1]
            # A failed world is frozen, so its later frames repeat its last good state (as the fused kernel's).
            frame = frame_after(step, rec_every)
            if frame >= 0 and active:
                rec_q[frame, node] = q

        tpow = wp.tile(power)
        if feedback:
            s.channel_lag[chan0 + local] = cpg_lag
        if own_spring:
            s.spring_natural[spring_state] = own_natural
        if wp.static(not split):
            if active:  # each spring's natural length, from its entry at its first end (both ends hold the same)
                for k in range(sp_lo, sp_hi):
                    if inc.spring_sign[k] > 0.0:
                        s.spring_natural[m.world_spring_start[w] + inc.spring_index[k] - ps0] = inc.spring_natural[
                            nat0 + k
                        ]
        if active:
            s.node_q[node] = q
            s.node_qd[node] = qd
            if claw >= 0:
                s.claw_grip[claw_state] = grip
                s.claw_anchor[claw_state] = anchor
        if live and local == 0:
            work = float(0.0)
            for j in range(stride):
                work += tpow[base + j]
            s.world_work[w] = add_work(s.world_work[w], work, p)
            s.world_com_max_y[w] = com_max
            if frozen != 0:
                s.world_failed[w] = 1
                s.world_failed_step[w] = failed_step

    return _rollout_tiled


_KERNELS: dict[tuple[bool, bool], object] = {}


def _kernel(split: bool, angular: bool):
    if (split, angular) not in _KERNELS:
        _KERNELS[split, angular] = _make_rollout_tiled(split, angular)
    return _KERNELS[split, angular]


def prepare(cm: CompiledModel, *, block_dim: int = 64, split: bool | None = None) -> TiledModel:
    """The incidence lists and block layout of ``cm`` (:func:`build_incidence`)."""
    return build_incidence(cm, block_dim=block_dim, split=split)


def rollout(
    model: TiledModel,
    control: Control,
    params: SimParams,
    state: State,
    steps: int,
    *,
    record: Recording | None = None,
) -> State:
    """Advance every world of ``state`` by ``steps`` steps with the block-per-world kernel (CUDA; see the backend
    contract). ``record``: node positions only."""
    cm = model.cm
    if steps < 0:
        raise ValueError(f"steps: expected >= 0, got {steps}")
    rec = [no_frames(cm.device), 0]
    if record is not None:
        record.check(cm, steps, full_allowed=RECORDS_FULL, backend="tiled")
        rec = [record.node_q, int(record.every)]
    wp.copy(model.incidence.spring_natural, model.rest_natural)
    per_block = model.block_dim // model.stride
    wp.launch_tiled(
        _kernel(model.split, model.angular),
        dim=[-(-cm.world_count // per_block)],
        inputs=[cm.model, control, state, params, model.incidence, steps, model.stride, *rec],
        block_dim=model.block_dim,
        device=cm.device,
    )
    return state
