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
        # Contact feedback reads the feet from the state arrays (which foot is data, not code): store them first.
        lines.append("if c.cpg_feedback_on != 0:")
        lines += [f"    s.node_q[n0 + {i}] = q{i}" for i in range(node_count)]
        lines += [f"    cmd{j} = cpg_feedback_command(m, c, s, p, w, ch0 + {j}, t)" for j in range(nch)]
        lines.append("else:")
        lines += [f"    cmd{j} = wp.clamp(cpg_command(c, ch0 + {j}, t), -1.0, 1.0)" for j in range(nch)]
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


@dataclass(frozen=True)
class _Body:
    """The numbers of one creature that the generated source is written from (local element indices)."""

    arrays: dict[str, np.ndarray]  # _spec_arrays(spec)
    node_count: int
    dims: int
    channel_count: int
    total_mass: float  # [kg]

    @classmethod
    def of(cls, spec: CreatureSpec) -> _Body:
        return cls(_spec_arrays(spec), spec.node_count, int(spec.dims), spec.channel_count, spec.total_mass)

    @property
    def claw_count(self) -> int:
        return len(self.arrays["claw"])

    @property
    def muscles(self) -> list[int]:
        """Local indices of the springs with a channel (their natural length lives in ``nat<i>``)."""
        springs = self.arrays["spring"]
        return [i for i in range(len(springs)) if springs[i, 5] >= 0]


def _indented(lines: list[str], indent: int) -> list[str]:
    """``lines`` moved ``indent`` spaces right (a block of the generated kernel)."""
    return [" " * indent + line for line in lines]


def _header_lines(name: str) -> list[str]:
    """The module's imports and the kernel's decorator and signature."""
    extra = "".join(f", {k}={v!r}" for k, v in sorted(KERNEL_OPTIONS.items()))
    # The source names no creature: nothing from a (shared) creature file other than numbers reaches it.
    return [
        '"""Generated by crawlies.kernels.backends.unrolled: do not edit."""',
        "import warp as wp",
        "from crawlies.kernels.control import (Control, cpg_command, cpg_feedback_command, eval_controller,",
        "                                      opcode_advance, opcode_command, table_command)",
        "from crawlies.kernels.model import Model",
        "from crawlies.kernels.physics import (SimParams, State, angular_force, claw_force, integrate_node,",
        "                                      spring_force)",
        "from crawlies.kernels.step import (add_work, control_due, control_time, frame_after, muscle_natural_next,",
        "                                   muscle_power, node_in_bounds, torque_power, world_fails)",
        "",
        "",
        f"@wp.kernel(enable_backward=False{extra})",
        f"def {name}(m: Model, c: Control, s: State, p: SimParams, step0: int, steps: int,",
        "        rec_q: wp.array2d(dtype=wp.vec3), rec_every: int):",
    ]


def _load_lines(body: _Body, kind: int) -> list[str]:
    """The kernel's prologue: the world's state into locals, frame 0 recorded, and the step loop opened."""
    nodes = range(body.node_count)
    lines = [
        "w = wp.tid()",
        "n0 = m.world_node_start[w]",
        "s0 = m.world_spring_start[w]",
        "k0 = m.world_claw_start[w]",
        "ch0 = m.world_channel_start[w]",
    ]
    for i in nodes:
        lines += [f"q{i} = s.node_q[n0 + {i}]", f"v{i} = s.node_qd[n0 + {i}]"]
    lines += [f"nat{i} = s.spring_natural[s0 + {i}]" for i in body.muscles]
    for k in range(body.claw_count):
        lines += [f"anc{k} = s.claw_anchor[k0 + {k}]", f"grip{k} = s.claw_grip[k0 + {k}]"]
    lines += [f"cmd{j} = s.channel_command[ch0 + {j}]" for j in range(body.channel_count)]
    lines += [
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
        lines += ["op0 = c.op_world_start[w]", "op_count = c.op_world_start[w + 1] - op0"]
    # Recording node positions (frame f = after f * rec_every steps), as the fused kernel's Recorder does.
    lines.append("if rec_every > 0 and step0 == 0:")
    lines += [f"    rec_q[0, n0 + {i}] = q{i}" for i in nodes]
    lines += ["if failed == 0:", "    for k in range(steps):", "        step = step0 + k"]
    return lines


def _step_lines(body: _Body, kind: int) -> list[str]:
    """One step of the loop: controller, forces element by element, integration, failure test, recording."""
    lines: list[str] = []
    if kind != CONTROL_NONE:
        lines.append("if control_due(p, step):")
        lines += _indented(_controller_lines(kind, body.channel_count, body.node_count, body.claw_count), 4)
    lines += [f"f{i} = wp.vec3(0.0)" for i in range(body.node_count)]
    lines.append("power = float(0.0)")
    lines += _spring_lines(body.arrays["spring"])
    lines += _angular_lines(body.arrays["angular"], body.dims)
    lines += _claw_lines(body.arrays["claw"], body.arrays["node_radius"])
    lines.append("work = add_work(work, power, p)")
    lines += _integration_lines(body)
    lines += ["frame = frame_after(step, rec_every)", "if frame >= 0:"]
    lines += [f"    rec_q[frame, n0 + {i}] = q{i}" for i in range(body.node_count)]
    return lines


def _spring_lines(springs: np.ndarray) -> list[str]:
    """Each spring's force on its two nodes; a muscle first advances its natural length and adds its power."""
    lines: list[str] = []
    for i, (ia, ib, rest, k, d, ch, lo, hi, tau, cap) in enumerate(springs):
        ia, ib, ch = int(ia), int(ib), int(ch)
        natural = _f(rest)
        if ch >= 0:
            lines.append(
                f"nat{i} = muscle_natural_next(nat{i}, cmd{ch}, {_f(rest)}, {_f(lo)}, {_f(hi)}, {_f(tau)}, p.dt)"
            )
            natural = f"nat{i}"
        lines += [
            f"fa, rv = spring_force(q{ia}, q{ib}, v{ia}, v{ib}, {natural}, {_f(k)}, {_f(d)}, {_cap(cap)})",
            f"f{ia} = f{ia} + fa",
            f"f{ib} = f{ib} - fa",
        ]
        if ch >= 0:
            lines.append("power += muscle_power(fa, rv)")
    return lines


def _angular_lines(angulars: np.ndarray, dims: int) -> list[str]:
    """Each angular spring's forces on its three nodes; an actuated one's target moves with its command."""
    lines: list[str] = []
    for ia, ib, ic, target, k, d, rng, ch, cap in angulars:
        ia, ib, ic, ch = int(ia), int(ib), int(ic), int(ch)
        tgt = _f(target)
        if ch >= 0:
            tgt = f"{_f(target)} + wp.clamp(cmd{ch}, -1.0, 1.0) * {_f(rng)}"
        lines += [
            f"fa, fc, pw = angular_force(q{ia}, q{ib}, q{ic}, v{ia}, v{ib}, v{ic}, {tgt}, {_f(k)}, {_f(d)}, "
            f"{_cap(cap)}, {dims})",
            f"f{ia} = f{ia} + fa",
            f"f{ic} = f{ic} + fc",
            f"f{ib} = f{ib} - (fa + fc)",
        ]
        if ch >= 0:
            lines.append("power += torque_power(pw)")
    return lines


def _claw_lines(claws: np.ndarray, radius: np.ndarray) -> list[str]:
    """Each claw's grip force on its node (``radius``: every node's, [m])."""
    lines: list[str] = []
    for j, (node, strength, k, d, ch) in enumerate(claws):
        node, ch = int(node), int(ch)
        lines += [
            f"fcl, anc{j}, grip{j} = claw_force(p, q{node}, v{node}, anc{j}, grip{j}, cmd{ch} > 0.0, "
            f"{_f(radius[node])}, {_f(k)}, {_f(d)}, {_f(strength)})",
            f"f{node} = f{node} + fcl",
        ]
    return lines


def _integration_lines(body: _Body) -> list[str]:
    """Every node integrated and kept only in bounds; the world failed (loop left) or its COM height kept."""
    mass, radius, friction = body.arrays["node_mass"], body.arrays["node_radius"], body.arrays["node_friction"]
    lines = ["out = bool(False)", "com_y = float(0.0)"]
    for i in range(body.node_count):
        lines += [
            f"nq, nv = integrate_node(p, q{i}, v{i}, f{i}, {_f(mass[i])}, {_f(radius[i])}, {_f(friction[i])}, "
            f"{body.dims})",
            "if node_in_bounds(p, nq, nv):",
            f"    q{i} = nq",
            f"    v{i} = nv",
            f"    com_y += {_f(mass[i])} * nq[1]",
            "else:",
            "    out = True",
        ]
    lines += [
        "if world_fails(out, com_y):",
        "    failed = 1",
        "    failed_step = step",
        "    break",
        f"com_max = wp.max(com_max, com_y / {_f(body.total_mass)})",
    ]
    return lines


def _frozen_frame_lines(body: _Body) -> list[str]:
    """A failed world is frozen: its remaining frames repeat the last state."""
    lines = [
        "if rec_every > 0 and failed != 0:",
        "    for fr in range((failed_step + rec_every) / rec_every, rec_q.shape[0]):",
    ]
    lines += [f"        rec_q[fr, n0 + {i}] = q{i}" for i in range(body.node_count)]
    return lines


def _write_back_lines(body: _Body, kind: int) -> list[str]:
    """The locals back into the state arrays (commands too, unless none or the trees wrote them)."""
    lines: list[str] = []
    for i in range(body.node_count):
        lines += [f"s.node_q[n0 + {i}] = q{i}", f"s.node_qd[n0 + {i}] = v{i}"]
    lines += [f"s.spring_natural[s0 + {i}] = nat{i}" for i in body.muscles]
    for k in range(body.claw_count):
        lines += [f"s.claw_anchor[k0 + {k}] = anc{k}", f"s.claw_grip[k0 + {k}] = grip{k}"]
    if kind not in (CONTROL_NONE, CONTROL_TREES):
        lines += [f"s.channel_command[ch0 + {j}] = cmd{j}" for j in range(body.channel_count)]
    lines += [
        "s.world_work[w] = work",
        "s.world_com_max_y[w] = com_max",
        "s.world_failed[w] = failed",
        "s.world_failed_step[w] = failed_step",
    ]
    return lines


def kernel_source(spec: CreatureSpec, name: str, kind: int = CONTROL_CPG) -> str:
    """Python source of the specialised rollout kernel ``name`` for ``spec`` driven by controller
    ``kind`` (a :class:`~crawlies.kernels.control.Control` kind).

    The kernel is a prologue (state into locals), the step loop (two levels deeper: inside ``if failed == 0``
    and ``for k in range(steps)``), the frozen world's remaining frames, and the write-back.
    """
    if kind not in CONTROL_KINDS:
        raise ValueError(f"unrolled kernel: unknown controller kind {kind!r}")
    body = _Body.of(spec)
    lines = _header_lines(name)
    lines += _indented(_load_lines(body, kind), 4)
    lines += _indented(_step_lines(body, kind), 12)
    lines += _indented(_frozen_frame_lines(body), 4)
    lines += _indented(_write_back_lines(body, kind), 4)
    return "\n".join(lines) + "\n"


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
