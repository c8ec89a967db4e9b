"""Morphology-specialised forward rollout: one generated kernel per creature, one thread per world.

For a population that shares one morphology (every evaluation batch), the element tables are the same
for every world, so they need not be read from memory at all. :func:`unrolled_kernel` writes a Warp
kernel for one :class:`~crawlies.creatures.spec.CreatureSpec` in which every spring, angular spring,
claw and node is a line of straight-line code with its parameters as literals, and every node's position,
velocity and force, every muscle's natural length and every channel command lives in a local variable
(registers) for the whole rollout. Per step the only memory traffic left is the controller's.

The code it writes calls the same ``@wp.func``'s as the fused backend — the force laws
(:mod:`~crawlies.kernels.physics`), the step's shared pieces (:mod:`~crawlies.kernels.step`: muscle lag,
control clock, work, failure bound) and the controllers (:mod:`~crawlies.kernels.control`) — in the same
order, forces accumulated spring by spring, node by node, so on the CPU it gives bit-identical results to
:mod:`~crawlies.kernels.backends.fused` (a test checks this for every built-in and every controller kind),
and the same failure flags.

The price is a compile per morphology (cached by Warp on disk, keyed by the generated source).
"""

from __future__ import annotations

import hashlib
import linecache
import sys
import threading
import types
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from crawlies.creatures.spec import CreatureSpec
from crawlies.kernels.backends.contract import Recording, no_frames
from crawlies.kernels.control import (
    CONTROL_CPG,
    CONTROL_NONE,
    CONTROL_OPCODES,
    CONTROL_TABLE,
    CONTROL_TREES,
    Control,
)
from crawlies.kernels.model import CompiledModel, _spec_arrays
from crawlies.kernels.physics import SimParams, State

RECORDS_FULL = False

CONTROL_KINDS = (CONTROL_NONE, CONTROL_TABLE, CONTROL_CPG, CONTROL_OPCODES, CONTROL_TREES)
_KERNELS: dict[str, object] = {}
_LOCK = threading.RLock()


#: Springs + angular springs + claws above which "auto" paths do not generate an unrolled kernel: its
#: compile time grows faster than linearly (docs/performance.md), while the generic kernels need none.
#: ``path="unrolled"`` still builds it for any size.
MAX_UNROLLED_ELEMENTS = 128


#: Extra ``@wp.kernel`` options for the generated kernels (CUDA tuning experiments, e.g.
#: ``{"launch_bounds": (64, 8)}`` or ``{"cuda_max_registers": 128}``); part of the kernel's identity.
KERNEL_OPTIONS: dict[str, object] = {}


def suits(spec: CreatureSpec) -> bool:
    """Whether automatic path choice should use the unrolled kernel for ``spec``."""
    return spec.spring_count + len(spec.angular_springs) + len(spec.claws) <= MAX_UNROLLED_ELEMENTS


def _f(x: float) -> str:
    """A float32 literal: the shortest decimal that parses back to exactly np.float32(x)."""
    v = np.float32(x)
    if not np.isfinite(v):
        raise ValueError(f"unrolled kernel: non-finite creature parameter {x!r}")
    return repr(float(v))


def _cap(x: float) -> str:
    """A force or torque cap: a float32 literal, or ``wp.inf`` for none."""
    return "wp.inf" if np.float32(x) == np.inf else _f(x)


def _v(x) -> str:
    return f"wp.vec3({_f(x[0])}, {_f(x[1])}, {_f(x[2])})"


def _controller_lines(kind: int, nch: int, node_count: int, claw_count: int) -> list[str]:
    """Per control step: the channel commands into cmd0.. for controller ``kind`` (Control.kind)."""
    lines = ["t = control_time(p, step)"]
    if kind == CONTROL_TABLE:
        lines += [f"cmd{j} = wp.clamp(table_command(c, w, {j}, {nch}, t), -1.0, 1.0)" for j in range(nch)]
    elif kind == CONTROL_CPG:
        lines += [f"cmd{j} = wp.clamp(cpg_command(c, ch0 + {j}, t), -1.0, 1.0)" for j in range(nch)]
    elif kind == CONTROL_OPCODES:
        # opcode_slot's answer, advanced from the last step's slot (opcode_advance).
        lines += [
            "op_slot, op_loop = opcode_advance(c, w, op0, op_count, t, op_slot, op_loop)",
            "later = op_loop >= 1.0",
            # Commands only change when the slot (or first loop -> later loops) does: reload only then.
            "if op_slot != op_last_slot or later != op_last_later:",
            "    op_last_slot = op_slot",
            "    op_last_later = later",
        ]
        lines += [
            f"    cmd{j} = wp.clamp(opcode_command(c, w, {j}, {nch}, op_slot, later), -1.0, 1.0)" for j in range(nch)
        ]
    elif kind == CONTROL_TREES:
        # Expression trees read their sensors from the state arrays: store what they read first.
        lines += [f"s.node_q[n0 + {i}] = q{i}" for i in range(node_count)]
        lines += [f"s.claw_grip[k0 + {k}] = grip{k}" for k in range(claw_count)]
        lines.append("eval_controller(m, c, s, p, w, t)")
        lines += [f"cmd{j} = s.channel_command[ch0 + {j}]" for j in range(nch)]
    return lines


def kernel_source(spec: CreatureSpec, name: str, kind: int = CONTROL_CPG) -> str:
    """Python source of the specialised rollout kernel ``name`` for ``spec`` driven by controller
    ``kind`` (a :class:`~crawlies.kernels.control.Control` kind)."""
    if kind not in CONTROL_KINDS:
        raise ValueError(f"unrolled kernel: unknown controller kind {kind!r}")
    a = _spec_arrays(spec)
    n = spec.node_count
    dims = int(spec.dims)
    springs, angulars, claws = a["spring"], a["angular"], a["claw"]
    nch = spec.channel_count
    muscles = [i for i in range(len(springs)) if springs[i, 5] >= 0]
    nodes = range(n)
    out: list[str] = []
    emit = out.append

    def block(lines: list[str], indent: int) -> None:
        out.extend(" " * indent + line for line in lines)

    # The source names no creature: nothing from a (shared) creature file other than numbers reaches it.
    emit('"""Generated by crawlies.kernels.backends.unrolled: do not edit."""')
    emit("import warp as wp")
    emit("from crawlies.kernels.control import (Control, cpg_command, eval_controller, opcode_advance,")
    emit("                                      opcode_command, table_command)")
    emit("from crawlies.kernels.model import Model")
    emit("from crawlies.kernels.physics import (SimParams, State, angular_force, claw_force, integrate_node,")
    emit("                                      spring_force)")
    emit("from crawlies.kernels.step import (add_work, control_due, control_time, frame_after, muscle_natural_next,")
    emit("                                   muscle_power, node_in_bounds, torque_power, world_fails)")
    emit("")
    emit("")
    extra = "".join(f", {k}={v!r}" for k, v in sorted(KERNEL_OPTIONS.items()))
    emit(f"@wp.kernel(enable_backward=False{extra})")
    emit(f"def {name}(m: Model, c: Control, s: State, p: SimParams, step0: int, steps: int,")
    emit("        rec_q: wp.array2d(dtype=wp.vec3), rec_every: int):")
    body: list[str] = [
        "w = wp.tid()",
        "n0 = m.world_node_start[w]",
        "s0 = m.world_spring_start[w]",
        "k0 = m.world_claw_start[w]",
        "ch0 = m.world_channel_start[w]",
    ]
    for i in nodes:
        body += [f"q{i} = s.node_q[n0 + {i}]", f"v{i} = s.node_qd[n0 + {i}]"]
    for i in muscles:
        body.append(f"nat{i} = s.spring_natural[s0 + {i}]")
    for k in range(len(claws)):
        body += [f"anc{k} = s.claw_anchor[k0 + {k}]", f"grip{k} = s.claw_grip[k0 + {k}]"]
    for j in range(nch):
        body.append(f"cmd{j} = s.channel_command[ch0 + {j}]")
    body += [
        "work = s.world_work[w]",
        "com_max = s.world_com_max_y[w]",
        "failed = s.world_failed[w]",
        "failed_step = s.world_failed_step[w]",
        "op0 = int(0)",
        "op_count = int(0)",
        "op_slot = int(0)",
        "op_loop = float(-1.0)",
        "op_last_slot = int(-1)",
        "op_last_later = bool(False)",
    ]
    if kind == CONTROL_OPCODES:
        body += ["op0 = c.op_world_start[w]", "op_count = c.op_world_start[w + 1] - op0"]
    # Recording node positions (frame f = after f * rec_every steps), as the fused kernel's Recorder does.
    body.append("if rec_every > 0 and step0 == 0:")
    body += [f"    rec_q[0, n0 + {i}] = q{i}" for i in nodes]
    body += [
        "if failed == 0:",
        "    for k in range(steps):",
        "        step = step0 + k",
    ]
    loop: list[str] = []
    if kind != CONTROL_NONE:
        loop.append("if control_due(p, step):")
        loop += ["    " + line for line in _controller_lines(kind, nch, n, len(claws))]
    loop += [f"f{i} = wp.vec3(0.0)" for i in nodes]
    loop.append("power = float(0.0)")
    for i, (ia, ib, rest, k, d, ch, lo, hi, tau, cap) in enumerate(springs):
        ia, ib, ch = int(ia), int(ib), int(ch)
        natural = _f(rest)
        if ch >= 0:
            loop.append(
                f"nat{i} = muscle_natural_next(nat{i}, cmd{ch}, {_f(rest)}, {_f(lo)}, {_f(hi)}, {_f(tau)}, p.dt)"
            )
            natural = f"nat{i}"
        loop += [
            f"fa, rv = spring_force(q{ia}, q{ib}, v{ia}, v{ib}, {natural}, {_f(k)}, {_f(d)}, {_cap(cap)})",
            f"f{ia} = f{ia} + fa",
            f"f{ib} = f{ib} - fa",
        ]
        if ch >= 0:
            loop.append("power += muscle_power(fa, rv)")
    for ia, ib, ic, target, k, d, rng, ch, cap in angulars:
        ia, ib, ic, ch = int(ia), int(ib), int(ic), int(ch)
        tgt = _f(target)
        if ch >= 0:
            tgt = f"{_f(target)} + wp.clamp(cmd{ch}, -1.0, 1.0) * {_f(rng)}"
        loop += [
            f"fa, fc, pw = angular_force(q{ia}, q{ib}, q{ic}, v{ia}, v{ib}, v{ic}, {tgt}, {_f(k)}, {_f(d)}, "
            f"{_cap(cap)}, {dims})",
            f"f{ia} = f{ia} + fa",
            f"f{ic} = f{ic} + fc",
            f"f{ib} = f{ib} - (fa + fc)",
        ]
        if ch >= 0:
            loop.append("power += torque_power(pw)")
    radius = a["node_radius"]
    for j, (node, strength, k, d, ch) in enumerate(claws):
        node, ch = int(node), int(ch)
        loop += [
            f"fcl, anc{j}, grip{j} = claw_force(p, q{node}, v{node}, anc{j}, grip{j}, cmd{ch} > 0.0, "
            f"{_f(radius[node])}, {_f(k)}, {_f(d)}, {_f(strength)})",
            f"f{node} = f{node} + fcl",
        ]
    loop += [
        "work = add_work(work, power, p)",
        "out = bool(False)",
        "com_y = float(0.0)",
    ]
    mass, friction = a["node_mass"], a["node_friction"]
    for i in nodes:
        loop += [
            f"nq, nv = integrate_node(p, q{i}, v{i}, f{i}, {_f(mass[i])}, {_f(radius[i])}, {_f(friction[i])}, {dims})",
            "if node_in_bounds(p, nq, nv):",
            f"    q{i} = nq",
            f"    v{i} = nv",
            f"    com_y += {_f(mass[i])} * nq[1]",
            "else:",
            "    out = True",
        ]
    loop += [
        "if world_fails(out, com_y):",
        "    failed = 1",
        "    failed_step = step",
        "    break",
        f"com_max = wp.max(com_max, com_y / {_f(spec.total_mass)})",
        "frame = frame_after(step, rec_every)",
        "if frame >= 0:",
    ]
    loop += [f"    rec_q[frame, n0 + {i}] = q{i}" for i in nodes]
    block(body, 4)
    block(loop, 12)
    # A failed world is frozen: its remaining frames repeat the last state.
    after = [
        "if rec_every > 0 and failed != 0:",
        "    for fr in range((failed_step + rec_every) / rec_every, rec_q.shape[0]):",
    ]
    after += [f"        rec_q[fr, n0 + {i}] = q{i}" for i in nodes]
    block(after, 4)
    tail: list[str] = []
    for i in nodes:
        tail += [f"s.node_q[n0 + {i}] = q{i}", f"s.node_qd[n0 + {i}] = v{i}"]
    for i in muscles:
        tail.append(f"s.spring_natural[s0 + {i}] = nat{i}")
    for k in range(len(claws)):
        tail += [f"s.claw_anchor[k0 + {k}] = anc{k}", f"s.claw_grip[k0 + {k}] = grip{k}"]
    if kind not in (CONTROL_NONE, CONTROL_TREES):
        tail += [f"s.channel_command[ch0 + {j}] = cmd{j}" for j in range(nch)]
    tail += [
        "s.world_work[w] = work",
        "s.world_com_max_y[w] = com_max",
        "s.world_failed[w] = failed",
        "s.world_failed_step[w] = failed_step",
    ]
    block(tail, 4)
    return "\n".join(out) + "\n"


def unrolled_kernel(spec: CreatureSpec, kind: int):
    """The specialised kernel for ``spec`` and controller ``kind`` (generated once per process)."""
    probe = kernel_source(spec, "rollout", kind)
    digest = hashlib.sha256(probe.encode()).hexdigest()[:16]
    with _LOCK:
        if digest not in _KERNELS:
            _KERNELS[digest] = _load(spec, digest, kind)
        return _KERNELS[digest]


def _load(spec: CreatureSpec, digest: str, kind: int):
    name = f"rollout_{digest}"
    src = kernel_source(spec, name, kind)
    module_name = f"crawlies.kernels._unrolled_{digest}"
    filename = f"<crawlies-unrolled-{digest}>"
    # Warp reads a kernel's source through inspect/linecache; an entry without mtime is never evicted.
    linecache.cache[filename] = (len(src), None, src.splitlines(keepends=True), filename)
    module = types.ModuleType(module_name)
    module.__file__ = filename
    sys.modules[module_name] = module
    exec(compile(src, filename, "exec"), module.__dict__)
    return getattr(module, name)


@dataclass
class UnrolledModel:
    cm: CompiledModel
    loaded: dict[int, object] = field(default_factory=dict)  # controller kind -> kernel loaded on cm.device

    def kernel(self, kind: int):
        """The kernel for controller ``kind``, compiled and loaded on the model's device (thread-safe)."""
        k = self.loaded.get(kind)
        if k is None:
            k = unrolled_kernel(self.cm.specs[0], kind)  # generating the source costs ~ms: once per kind
            with _LOCK:
                wp.load_module(k.module, device=self.cm.device)
            self.loaded[kind] = k
        return k


def prepare(cm: CompiledModel) -> UnrolledModel:
    """The specialised kernels for a population whose worlds all share one morphology."""
    spec = cm.specs[0]
    if not all(s is spec or s == spec for s in cm.specs):
        raise ValueError("unrolled rollout: every world must share one morphology (use the fused path)")
    return UnrolledModel(cm)


def rollout(
    model: UnrolledModel,
    control: Control,
    params: SimParams,
    state: State,
    steps: int,
    *,
    record: Recording | None = None,
    step0: int = 0,
    block_dim: int | None = None,
) -> State:
    """Advance every world of ``state`` by ``steps`` steps in place (see the backend contract).

    ``record``: node positions only (frame 0 is the start when ``step0`` is 0). ``step0``: the step count
    ``state`` is at (a rollout continued in pieces), for the controller's clock. ``block_dim``: CUDA threads
    per block (default: Warp's); the kernel is register-heavy, so smaller blocks can fit more of them on a
    multiprocessor.
    """
    cm = model.cm
    if steps < 0:
        raise ValueError(f"steps: expected >= 0, got {steps}")
    rec = [no_frames(cm.device), 0]
    if record is not None:
        record.check(cm, step0 + steps, full_allowed=RECORDS_FULL, backend="unrolled")
        rec = [record.node_q, int(record.every)]
    wp.launch(
        model.kernel(control.kind),
        dim=cm.world_count,
        inputs=[cm.model, control, state, params, step0, steps, *rec],
        device=cm.device,
        **({"block_dim": int(block_dim)} if block_dim and cm.device.startswith("cuda") else {}),
    )
    return state


__all__ = [
    "MAX_UNROLLED_ELEMENTS",
    "RECORDS_FULL",
    "UnrolledModel",
    "kernel_source",
    "prepare",
    "rollout",
    "suits",
    "unrolled_kernel",
]
