"""Buffers and launch sequences of the differentiable rollout (used by :mod:`crawlies.kernels.gradient.simulator`).

:class:`DiffBuffers` holds one segment of per-step histories (values and adjoints) and the checkpoints
of a batch. :class:`SegmentLaunches` runs a segment's kernels forward and their adjoints in reverse.

Three engines run the same forward launches. ``"replay"`` (default) records each launch once as a
``warp.Launch`` and replays it with only the row and step arguments changed: per launch that costs a
few µs of Python instead of the ~100 µs a ``wp.Tape`` spends rebuilding struct adjoints on every
recorded launch. Its reverse pass launches the hand-written adjoints of
:mod:`crawlies.kernels.gradient.adjoints` (springs, CPG commands, and integration with the forward contact
law on flat ground) and Warp's generated adjoints for the rest. ``"replay-generated"`` replays the
same way with Warp's generated adjoint of every kernel (built once by ``wp.Tape.get_adjoint``).
``"tape"`` records the segment on a ``wp.Tape`` and calls ``backward()`` — the reference the tests
compare the others with.

With ``graphs`` the replay engines capture each segment's forward launches, and its reverse launches, into
a Warp graph the first time that segment runs (``wp.ScopedCapture``: a CUDA graph on the GPU, a recorded
command stream replayed in C++ on the CPU) and launch the graph from then on: one launch per segment and
direction instead of one per kernel and step, which is what kept the GPU path launch-bound. A graph keeps
the arguments it was captured with, so :class:`SegmentLaunches` must outlive its graphs with the same
arrays: :class:`crawlies.kernels.gradient.simulator.DiffSimulator` keeps one per batch layout and copies each new
batch's controller into its arrays.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import warp as wp

from crawlies.kernels.control import CONTROL_CPG, CONTROL_OPCODES, Control
from crawlies.kernels.gradient import adjoints as da
from crawlies.kernels.gradient import step_kernels as dk
from crawlies.kernels.model import CompiledModel
from crawlies.kernels.physics import SimParams

ENGINES = ("replay", "replay-generated", "tape")
NEVER_FAILED = 2**31 - 1
#: Histories whose adjoint is carried from one segment into the previous one.
CARRIED = ("q", "qd", "natural", "anchor")


class DiffBuffers:
    """One segment of histories for a compiled batch, plus its checkpoints.

    Row j of ``q``, ``qd`` (node_count,) [m, m/s], ``natural`` (spring_count,) [m], ``anchor`` (claw
    grip points [m]), ``grip`` and ``com_sum`` (Σ mass · y per world [kg m]) is the state after j steps
    of the segment; row j of ``force`` [N], ``command`` and ``power`` [W] belongs to step j.
    """

    def __init__(self, cm: CompiledModel, segment_steps: int, segment_count: int) -> None:
        d = cm.device
        self.cm = cm
        self.segment_steps = segment_steps

        def owner(family: str) -> wp.array:
            counts = np.diff(cm.starts[family])
            return wp.array(np.repeat(np.arange(cm.world_count), counts).astype(np.int32), dtype=wp.int32, device=d)

        self.node_world, self.spring_world = owner("node"), owner("spring")
        self.angular_world, self.claw_world, self.channel_world = owner("angular"), owner("claw"), owner("channel")
        rows, n, k = segment_steps + 1, cm.node_count, max(cm.claw_count, 1)
        c, w = max(cm.channel_count, 1), cm.world_count

        def hist(count: int, cols: int, dtype=wp.float32, grad: bool = True) -> wp.array:
            return wp.zeros((count, cols), dtype=dtype, device=d, requires_grad=grad)

        self.q, self.qd = hist(rows, n, wp.vec3), hist(rows, n, wp.vec3)
        self.natural = hist(rows, cm.spring_count)
        self.anchor, self.grip = hist(rows, k, wp.vec3), hist(rows, k, wp.int32, False)
        self.com_sum = hist(rows, w)
        self.force, self.command = hist(segment_steps, n, wp.vec3), hist(segment_steps, c)
        self.power = hist(segment_steps, w)
        self.failed_step = wp.full(w, NEVER_FAILED, dtype=wp.int32, device=d)
        self.checkpoints = {
            name: wp.zeros((segment_count + 1, getattr(self, name).shape[1]), dtype=getattr(self, name).dtype,
                           device=d)
            for name in (*CARRIED, "grip")
        }
        self.carried_adjoint = {name: wp.zeros_like(getattr(self, name)[0]) for name in CARRIED}

    def reset(self) -> None:
        """Checkpoint 0 := the rest pose (zero velocity, relaxed muscles, claws open); no world failed."""
        m = self.cm.model
        self.checkpoints["q"][0].assign(m.node_rest)
        self.checkpoints["natural"][0].assign(m.spring_rest_length)
        for name in ("qd", "anchor", "grip"):
            self.checkpoints[name][0].zero_()
        self.failed_step.fill_(NEVER_FAILED)

    def load(self, k: int) -> None:
        """Row 0 := checkpoint k; zero the accumulated rows."""
        for name, ck in self.checkpoints.items():
            wp.copy(getattr(self, name)[0], ck[k])
        for a in (self.force, self.power, self.com_sum):
            a.zero_()

    def store(self, k: int, row: int) -> None:
        """Checkpoint k := row ``row``."""
        for name, ck in self.checkpoints.items():
            wp.copy(ck[k], getattr(self, name)[row])

    def zero_adjoints(self) -> None:
        for name in (*CARRIED, "com_sum", "force", "command", "power"):
            getattr(self, name).grad.zero_()

    def hold_carried_adjoint(self) -> None:
        """Keep row 0's adjoints: they seed the last row of the previous segment."""
        for name in CARRIED:
            wp.copy(self.carried_adjoint[name], getattr(self, name).grad[0])

    def seed_carried_adjoint(self, row: int) -> None:
        for name in CARRIED:
            wp.copy(getattr(self, name).grad[row], self.carried_adjoint[name])


#: Kernel arguments that change from launch to launch, filled in per step / segment.
_PER_LAUNCH = ("row", "step", "start", "rows")


def _per_launch_index(kernel) -> dict[str, int]:
    """Kernel argument index of each of :data:`_PER_LAUNCH` that the kernel takes."""
    return {a.label: i for i, a in enumerate(kernel.adj.args) if a.label in _PER_LAUNCH}


@dataclass
class _Call:
    """One kernel launch with ``row`` / ``step`` / ``start`` arguments filled in per step.

    ``adjoint_kernel`` (with ``adjoint_dim`` and ``adjoint_inputs``): a hand-written reverse pass of
    :mod:`crawlies.kernels.gradient.adjoints` the replay engine launches instead of Warp's generated adjoint.
    """

    kernel: wp.Kernel
    dim: tuple[int, ...]
    inputs: list
    outputs: list
    per_step: bool
    adjoint_kernel: wp.Kernel | None = None
    adjoint_dim: tuple[int, ...] = ()
    adjoint_inputs: list | None = None
    forward: wp.Launch | None = None
    adjoint: wp.Launch | None = None

    def __post_init__(self) -> None:
        self.index = _per_launch_index(self.kernel)
        self.adjoint_index = _per_launch_index(self.adjoint_kernel or self.kernel)

    def arguments(self, row: int, step: int) -> list:
        values = {"row": row, "step": step, "start": step}
        names = [a.label for a in self.kernel.adj.args[: len(self.inputs)]]
        return [values[name] if name in values else a for name, a in zip(names, self.inputs, strict=True)]


class SegmentLaunches:
    """The kernels of one segment for a batch, a controller and settings, run forward or in reverse."""

    def __init__(self, b: DiffBuffers, control: Control, params: SimParams, params_no_contact: SimParams,
                 temperature: float, contact_width: float, engine: str, *, adjoint: bool = True,
                 graphs: bool = False) -> None:
        if engine not in ENGINES:
            raise ValueError(f"engine: expected one of {ENGINES}, got {engine!r}")
        cm, m = b.cm, b.cm.model
        self.engine, self.b, self.device = engine, b, cm.device
        #: Captured graphs by (direction, start step, length); ``None``: launch kernel by kernel.
        self.graphs: dict[tuple[str, int, int], wp.Graph] | None = {} if graphs and engine != "tape" else None
        self.calls: list[_Call] = []
        if cm.channel_count:
            self._add(dk.commands_kernel, (b.segment_steps, cm.channel_count),
                      [m, b.channel_world, control, params, float(temperature), 0], [b.command], per_step=False,
                      adjoint=self._commands_adjoint(b, control, params, temperature) if adjoint else None)
        self._add(dk.springs_kernel, (cm.spring_count,), [m, b.spring_world, params, b.q, b.qd, b.command, 0],
                  [b.natural, b.force, b.power], adjoint=self._springs_adjoint(b, params) if adjoint else None)
        if cm.angular_count:
            self._add(dk.angular_kernel, (cm.angular_count,), [m, b.angular_world, b.q, b.qd, b.command, 0],
                      [b.force, b.power])
        if cm.claw_count:
            self._add(dk.claws_kernel, (cm.claw_count,), [m, b.claw_world, params, b.q, b.qd, b.command, 0],
                      [b.grip, b.anchor, b.force])
        custom_integrate = adjoint and contact_width == 0.0 and params.terrain_kind == 0
        self._add(dk.integrate_kernel, (cm.node_count,),
                  [m, b.node_world, params, params_no_contact, float(contact_width), 0, b.force, 0],
                  [b.q, b.qd, b.com_sum, b.failed_step],
                  adjoint=self._integrate_adjoint(b, params) if custom_integrate else None)
        self._tape: wp.Tape | None = None
        if engine != "tape":
            adjoints = wp.Tape()
            for call in self.calls:
                args = call.arguments(0, 0)
                call.forward = wp.launch(call.kernel, dim=call.dim, inputs=args, outputs=call.outputs,
                                         device=self.device, record_cmd=True)
                if adjoint and call.adjoint_kernel is not None:
                    call.adjoint = wp.launch(call.adjoint_kernel, dim=call.adjoint_dim, inputs=call.adjoint_inputs,
                                             device=self.device, record_cmd=True)
                elif adjoint:
                    call.adjoint = wp.launch(
                        call.kernel, dim=call.dim, inputs=args, outputs=call.outputs, device=self.device,
                        adj_inputs=[adjoints.get_adjoint(a) for a in args],
                        adj_outputs=[adjoints.get_adjoint(a) for a in call.outputs], adjoint=True, record_cmd=True,
                    )

    def _add(self, kernel, dim, inputs, outputs, *, per_step: bool = True, adjoint: tuple | None = None) -> None:
        """``adjoint``: (kernel, dim, inputs) of a hand-written reverse pass for the replay engine."""
        custom = adjoint if adjoint is not None and self.engine == "replay" else (None, (), None)
        self.calls.append(_Call(kernel, dim, inputs, outputs, per_step, *custom))

    @staticmethod
    def _springs_adjoint(b: DiffBuffers, params: SimParams) -> tuple:
        m = b.cm.model
        inputs = [m.spring_a, m.spring_b, m.spring_channel, m.spring_rest_length, m.spring_stiffness, m.spring_damping,
                  m.spring_min_ratio, m.spring_max_ratio, m.spring_time_constant, m.spring_max_force,
                  m.world_channel_start,
                  b.spring_world, float(params.dt), b.q, b.qd, b.command, b.natural, 0, b.force.grad, b.power.grad,
                  b.natural.grad, b.q.grad, b.qd.grad, b.command.grad]
        return da.springs_adjoint_kernel, (b.cm.spring_count,), inputs

    @staticmethod
    def _integrate_adjoint(b: DiffBuffers, params: SimParams) -> tuple:
        m = b.cm.model
        inputs = [m.node_mass, m.node_radius, m.node_friction, m.world_dims, b.node_world, params, 0, b.force, b.q,
                  b.qd, b.failed_step, 0, b.q.grad, b.qd.grad, b.com_sum.grad, b.force.grad]
        return da.integrate_adjoint_kernel, (b.cm.node_count,), inputs

    @staticmethod
    def _commands_adjoint(b: DiffBuffers, control: Control, params: SimParams, temperature: float) -> tuple | None:
        """CPG commands, and op-code commands with smooth slot boundaries; others keep Warp's adjoint."""
        dt, every = float(params.dt), int(params.control_every)
        if control.kind == CONTROL_CPG:
            arrays = [control.cpg_frequency, control.cpg_amplitude, control.cpg_phase, control.cpg_offset]
            inputs = [*arrays, dt, every, 0, 0, b.command.grad, *(a.grad for a in arrays)]
            return da.cpg_commands_adjoint_kernel, (b.cm.channel_count,), inputs
        if control.kind == CONTROL_OPCODES and temperature > 0.0:
            m = b.cm.model
            grads = [control.op_first.grad, control.op_steady.grad, control.op_slot_start.grad, control.op_period.grad]
            inputs = [b.channel_world, m.world_channel_start, control.op_world_start, control.op_period,
                      control.op_slot_start, control.op_table_start, control.op_first, control.op_steady,
                      float(temperature), dt, every, 0, 0, b.command.grad, *grads]
            return da.opcode_commands_adjoint_kernel, (b.cm.channel_count,), inputs
        return None

    def _run(self, call: _Call, launch: wp.Launch | None, row: int, step: int, length: int) -> None:
        if launch is None:  # tape engine
            dim = (length, call.dim[1]) if not call.per_step else call.dim
            wp.launch(call.kernel, dim=dim, inputs=call.arguments(row, step), outputs=call.outputs, device=self.device)
            return
        custom = launch is call.adjoint and call.adjoint_kernel is not None
        values = {"row": row, "step": step, "start": step, "rows": length}
        for name, i in (call.adjoint_index if custom else call.index).items():
            launch.set_param_at_index(i, values[name])
        if not call.per_step and not custom:
            launch.set_dim((length, call.dim[1]))
        launch.launch()

    def _replay(self, graphs: dict[tuple[str, int, int], wp.Graph], key: tuple[str, int, int], body) -> None:
        """Launch the graph of ``key`` in ``graphs`` (``self.graphs``), capturing ``body`` (the launches) into it
        the first time."""
        graph = graphs.get(key)
        if graph is None:
            try:
                with wp.ScopedCapture(device=self.device) as capture:
                    body()  # recorded, not run
            except Exception as exc:  # a driver or Warp build that cannot capture: same launches, one by one
                warnings.warn(f"graph capture failed on {self.device} ({exc}); launching kernel by kernel",
                              RuntimeWarning, stacklevel=3)
                self.graphs = None
                body()
                return
            graph = graphs[key] = capture.graph
        wp.capture_launch(graph)

    def forward(self, start: int, length: int, *, record: bool) -> None:
        """Run ``length`` steps from step ``start`` (rows 0 → length); ``record``: keep what backward needs."""
        if self.graphs is not None:
            self._replay(self.graphs, ("forward", start, length), lambda: self._forward_launches(start, length))
            return
        self._tape = wp.Tape() if (record and self.engine == "tape") else None
        if self._tape is not None:
            self._tape.__enter__()
        try:
            self._forward_launches(start, length)
        finally:
            if self._tape is not None:
                self._tape.__exit__(None, None, None)

    def _forward_launches(self, start: int, length: int) -> None:
        for call in self.calls:
            if not call.per_step:
                self._run(call, call.forward, 0, start, length)
        for j in range(length):
            for call in self.calls:
                if call.per_step:
                    self._run(call, call.forward, j, start + j, length)

    def backward(self, start: int, length: int) -> None:
        """Adjoints of the segment just run forward, from its seeded last row back to row 0."""
        if self.engine == "tape":
            if self._tape is None:
                raise RuntimeError("SegmentLaunches.backward: run forward(..., record=True) first")
            self._tape.backward()
            self._tape = None
            return
        if self.graphs is not None:
            self._replay(self.graphs, ("backward", start, length), lambda: self._backward_launches(start, length))
            return
        self._backward_launches(start, length)

    def _backward_launches(self, start: int, length: int) -> None:
        for j in reversed(range(length)):
            for call in reversed(self.calls):
                if call.per_step:
                    self._run(call, call.adjoint, j, start + j, length)
        for call in self.calls:
            if not call.per_step:
                self._run(call, call.adjoint, 0, start, length)
