"""Differentiable rollouts: fitness gradients for a batch of CPG or op-code controllers, with checkpointing.

Gradient interface (what optimizers and NLopt's LD_* algorithms call; see
:mod:`crawlies.optim.parameter_problem`): a continuous problem with ``has_gradient = True`` provides
``evaluate_with_grad(X: (B, D)) -> (fitness (B,), grad (B, D))``, the true fitness from the forward
:class:`~crawlies.kernels.evaluate.Evaluator` and its gradient from :class:`DiffSimulator`, counting
2 rollouts per candidate (forward + backward) in ``problem.rollouts``.

How a gradient is computed. One launch per element family per step (:mod:`crawlies.kernels.gradient.step_kernels`)
reads history row ``j`` and writes row ``j + 1``, so ``wp.Tape`` sees every intermediate state. The
horizon is cut into segments of ``checkpoint_steps``: the forward pass keeps only each segment's
starting state (a checkpoint); the backward pass recomputes one segment at a time from its checkpoint
under a tape, seeds the adjoint of its last row, replays the adjoints and carries the adjoint of its
first row into the previous segment. Memory is one segment plus the checkpoints, the cost one extra
forward pass. With ``window_seconds`` the carried adjoint is dropped at every window boundary
(truncated backpropagation): the gradient becomes the sum over windows of each window's fitness
increment with its starting state held fixed, which stays bounded where the exact 10 s gradient
explodes (see benchmarks/diff.md).

Fitness is a function of three accumulators (final centre of mass, peak COM height, actuator work; see
:func:`crawlies.kernels.tasks.score`), so the backward pass is seeded from :func:`fitness_adjoint`.

Limits: a claw grips when its command crosses 0 and a world fails when it leaves the bounds — events,
whose timing has no gradient (failed worlds get a zero gradient and ``valid = False``). Expression trees
are not differentiated (their sensors make them closed loop and piecewise).
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import warp as wp
from numpy.typing import NDArray

from crawlies.creatures.spec import CreatureSpec
from crawlies.kernels.control import Control, compile_control, control_layout, copy_control
from crawlies.kernels.gradient.engines import ENGINES, DiffBuffers, SegmentLaunches
from crawlies.kernels.model import CompiledModel, compile_model
from crawlies.kernels.options import SimOptions
from crawlies.kernels.physics import sim_params
from crawlies.kernels.programs import DifferentiableProgram, OpcodeSequence
from crawlies.kernels.simulate import resolve_device
from crawlies.kernels.tasks import MIN_WORK, Score, Task, score

__all__ = ["DIFFERENTIATED_ARRAYS", "DiffRollout", "DiffSimulator", "GradientResult", "GradientSettings",
           "fitness_adjoint"]

#: Histories of one segment may use this much memory [bytes] before the horizon is checkpointed.
SINGLE_SEGMENT_BYTES = 256 * 2**20
#: With graphs, the launches (and captured graphs) of this many batch layouts are kept.
HELD_LAYOUTS = 4
#: CPU batches are sharded over threads only in shards of at least this many worlds: below it the
#: per-launch Python of two shards, serialised by the GIL, costs more than the second core gives back
#: (quadruped-2d CPG gradients of 1 s, 1 → 2 threads: 16 worlds 0.53×, 64 worlds 0.76×, 256 worlds 1.26×,
#: 512 worlds 1.70×). Replaying graphs needs no Python per launch, so shards may be smaller (with
#: ``graphs=True``, repeated calls: 64 worlds 1.69×, 256 worlds 1.84×).
MIN_SHARD_WORLDS = 128
MIN_SHARD_WORLDS_GRAPHS = 32
#: Program kind -> the ``Control`` arrays its gradient is taken with respect to (the arrays the forward path
#: reads); each program maps its world's slice of them to its own parameters (``parameter_gradient``).
DIFFERENTIATED_ARRAYS = {
    "cpg": ("cpg_frequency", "cpg_amplitude", "cpg_phase", "cpg_offset"),
    "opcodes": ("op_first", "op_steady", "op_slot_start", "op_period"),
}


@dataclass(frozen=True)
class GradientSettings:
    """How the differentiable rollout smooths and truncates.

    Attributes:
        temperature: Op-code commands switch at slot boundaries along a smoothstep ramp of this half-width
            [s] (at most half a slot); 0 keeps the hard slots, whose gradient w.r.t. durations is 0.
        contact_smoothing: Width [m] of the softplus that replaces the penetration depth in the contact
            law; 0 keeps the forward law.
        window_seconds: Truncated windows [s]: adjoints are not carried across window boundaries
            (``None``: the exact full-horizon gradient).
        checkpoint_steps: Steps per recomputed segment (exact gradients only; ``None``: the whole
            horizon while its histories fit :data:`SINGLE_SEGMENT_BYTES`, else ⌈√steps⌉).
    """

    temperature: float = 0.02
    contact_smoothing: float = 0.0
    window_seconds: float | None = None
    checkpoint_steps: int | None = None

    def __post_init__(self) -> None:
        for name in ("temperature", "contact_smoothing"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"GradientSettings.{name}: expected a number >= 0, got {v!r}")
        w = self.window_seconds
        if w is not None and not (isinstance(w, (int, float)) and math.isfinite(w) and w > 0):
            raise ValueError(f"GradientSettings.window_seconds: expected a positive duration [s] or None, got {w!r}")
        s = self.checkpoint_steps
        if s is not None and (isinstance(s, bool) or not isinstance(s, int) or s < 1):
            raise ValueError(f"GradientSettings.checkpoint_steps: expected an integer >= 1 or None, got {s!r}")


@dataclass(frozen=True)
class GradientResult:
    """Gradients of one batch.

    Attributes:
        score: Score of the differentiable rollout itself (smoothed where the settings smooth).
        gradients: Per world, d fitness / d parameters in the program's layout (its ``parameter_gradient``):
            op-codes as ``OpcodeProgram.parameters()`` (magnitude, duration per op), CPG as shape
            (4, channel_count) rows (frequency [Hz], amplitude, phase [rad], offset). Zero for failed worlds.
        valid: Per world: not failed and every gradient entry finite, shape (W,).
    """

    score: Score
    gradients: list[NDArray[np.float64]]
    valid: NDArray[np.bool_]


@dataclass(frozen=True)
class DiffRollout:
    """A forward pass of the differentiable path.

    Attributes:
        score: Its score.
        positions: Node positions per step [m], shape (W, steps + 1, node_count, 3), if kept.
    """

    score: Score
    positions: NDArray[np.float64] | None


def fitness_adjoint(
    task: Task, spec: CreatureSpec, final_com: NDArray, com_max_y: NDArray, work: NDArray, failed: NDArray
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """d fitness / d (final COM (W, 3) [1/m], peak COM height (W,) [1/m], work (W,) [1/J]) of :func:`score`.

    Zero for failed worlds. Kinks (clip, max) take the derivative of the active branch.
    """
    w = len(final_com)
    d_com, d_max, d_work = np.zeros((w, 3)), np.zeros(w), np.zeros(w)
    rest = spec.rest_com
    distance = final_com[:, 0] - rest[0]
    if task.name == "walk" or task.scores_gait:
        # A natural-gait task's frame-scored terms, like the loop term, are not differentiated: its gradient is
        # that of the forward distance, a surrogate direction the optimizers accept only where fitness improves.
        d_com[:, 0] = 1.0
    elif task.name == "walk-efficient":
        denom = np.maximum(work, MIN_WORK)
        d_com[:, 0] = 1.0 / denom
        d_work = np.where(work > MIN_WORK, -distance / denom**2, 0.0)
    elif task.name == "jump":
        d_max[:] = 1.0
    elif task.name == "climb":
        gap = task.step_gap + float(spec.rest_positions[:, 0].max() - rest[0])
        d_com[:, 1] = 1.0
        d_com[:, 0] = np.where(np.abs(distance) < gap, 0.1, 0.0)
    else:
        delta = final_com - task.resolved_target(spec)
        norm = np.linalg.norm(delta, axis=1, keepdims=True)
        d_com = -delta / np.maximum(norm, 1e-12)
    dead = np.asarray(failed, dtype=bool)
    for a in (d_com, d_max, d_work):
        a[dead] = 0.0
    return d_com, d_max, d_work


def segment_bytes(cm: CompiledModel, steps: int) -> int:
    """Bytes of histories (values and adjoints) of ``steps`` steps of a compiled batch."""
    per_row = 12 * 3 * cm.node_count + 4 * cm.spring_count + 16 * cm.claw_count + 4 * cm.channel_count
    return 2 * steps * (per_row + 8 * cm.world_count)


def world_gradients(
    raw: Mapping[str, NDArray[np.float64]], programs: Sequence[DifferentiableProgram], cm: CompiledModel
) -> list[dict[str, NDArray[np.float64]]]:
    """Per world, its slice of the gradient of each array of :data:`DIFFERENTIATED_ARRAYS` (``raw``: name ->
    the whole batch's gradient): CPG arrays shape (channel_count,); op-code tables (``op_first``,
    ``op_steady``) shape (slots, channel_count), slot starts (slots,), the period (1,)."""
    if programs[0].kind == "cpg":
        starts = cm.starts["channel"]
        return [{name: raw[name][starts[w] : starts[w + 1]] for name in DIFFERENTIATED_ARRAYS["cpg"]}
                for w in range(cm.world_count)]
    out, slot0, row0 = [], 0, 0
    for w, (program, spec) in enumerate(zip(programs, cm.specs, strict=True)):
        n, n_ch = len(cast(OpcodeSequence, program).ops), spec.channel_count
        rows = slice(row0, row0 + n * n_ch)
        out.append({"op_first": raw["op_first"][rows].reshape(n, n_ch),
                    "op_steady": raw["op_steady"][rows].reshape(n, n_ch),
                    "op_slot_start": raw["op_slot_start"][slot0 : slot0 + n],
                    "op_period": raw["op_period"][w : w + 1]})
        slot0, row0 = slot0 + n, row0 + n * n_ch
    return out


class DiffSimulator:
    """Differentiable rollouts of one creature on one task: the gradient twin of the ``Evaluator``.

    Args:
        creature: The morphology every world shares.
        task: What the fitness is.
        options: Physics settings (the task may add terrain).
        seconds: Horizon [s].
        device: Warp device (``None``: CUDA if present).
        settings: Smoothing, truncation and checkpointing.
        engine: ``"replay"`` (recorded launches with hand-written adjoints where there are some, the default),
            ``"replay-generated"`` (recorded launches, Warp's generated adjoints) or ``"tape"`` (a ``wp.Tape`` per
            segment, the slower reference); see :mod:`crawlies.kernels.gradient.engines`.
        graphs: Replay engines: capture each segment's launches into a Warp graph (CUDA graph on the GPU)
            and replay it (``None``: on CUDA devices). The graphs of the last
            :data:`HELD_LAYOUTS` batch layouts (world count and controller array shapes) are kept, so
            repeated gradients of same-shaped batches — every step of ``grad``, NLopt's LD_* and the
            hybrid's refinement — capture once.
        threads: CPU only: shard each batch over this many threads, as the ``Evaluator`` does (``None``: one
            per core). Each shard has its own buffers and the segment length of the whole batch, so results
            are bit-identical for any thread count.
    """

    def __init__(
        self,
        creature: CreatureSpec,
        task: Task,
        *,
        options: SimOptions | None = None,
        seconds: float = 10.0,
        device: str | None = None,
        settings: GradientSettings | None = None,
        engine: str = "replay",
        graphs: bool | None = None,
        threads: int | None = None,
    ) -> None:
        if engine not in ENGINES:
            raise ValueError(f"engine: expected one of {ENGINES}, got {engine!r}")
        if graphs is not None and not isinstance(graphs, bool):
            raise ValueError(f"graphs: expected True, False or None, got {graphs!r}")
        self.creature, self.task, self.engine = creature, task, engine
        self.options = task.sim_options(creature, options or SimOptions())
        self.seconds = float(seconds)
        self.steps = self.options.steps_for(seconds)
        if self.steps < 1:
            raise ValueError(f"seconds: expected at least one step ({self.options.dt} s), got {seconds!r}")
        self.device = resolve_device(device)
        # On the CPU the kernels, not the launches, dominate but capturing costs about one extra pass and the
        # recorded commands ~150 MiB at 256 worlds × 10 s (measured): graphs by default on CUDA only.
        self.graphs = engine != "tape" and (self.device.startswith("cuda") if graphs is None else graphs)
        self.settings = settings or GradientSettings()
        self.params = sim_params(self.options)
        # integrate_node always adds the forward contact law; with smoothing on it gets these parameters, for
        # which that law is identically zero, and the smoothed contact force arrives with the internal forces.
        self.params_no_contact = sim_params(self.options)
        self.params_no_contact.ground_stiffness = 0.0
        self.params_no_contact.ground_damping = 0.0
        if threads is None:
            threads = os.cpu_count() or 1
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads: expected an integer >= 1, got {threads!r}")
        self.threads = 1 if self.device.startswith("cuda") else threads
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self._models: dict[int, CompiledModel] = {}
        #: (shard world count, segment steps, shard index) -> buffers.
        self._buffers: dict[tuple[int, int, int], DiffBuffers] = {}
        #: With graphs: (id of the buffers, adjoint, control layout) -> (control, gradient arrays, launches).
        self._held: dict[tuple, tuple[Control, dict[str, wp.array], SegmentLaunches]] = {}

    # -- public ------------------------------------------------------------------------------------------
    def rollout(self, programs: Sequence[DifferentiableProgram], *, keep_positions: bool = False) -> DiffRollout:
        """The differentiable path's forward pass alone (smoothed as the settings say)."""
        parts = self._run_shards(programs, adjoint=False, keep_positions=keep_positions)
        forward = self._merge([f for f, _ in parts])
        return DiffRollout(forward["score"], forward.get("positions"))

    def gradient(self, programs: Sequence[DifferentiableProgram]) -> GradientResult:
        """d fitness / d parameters of each program (one world each), and the diff path's own score."""
        parts = self._run_shards(programs, adjoint=True, keep_positions=False)
        forward = self._merge([f for f, _ in parts])
        grads = [g for _, shard in parts for g in shard]
        failed = forward["score"].failed
        valid = ~failed & np.array([bool(np.all(np.isfinite(g))) for g in grads])
        grads = [g if ok else np.zeros_like(g) for g, ok in zip(grads, valid, strict=True)]
        return GradientResult(forward["score"], grads, valid)

    def _run_shards(self, programs, *, adjoint: bool, keep_positions: bool) -> list[tuple[dict, list]]:
        """Per shard of the batch: (forward pass dict, gradients). Shards are prepared one after another
        (compiling, recording launches) and run in the thread pool."""
        programs = list(programs)
        if not programs:
            raise ValueError("programs: expected at least one program, got none")
        segment = self.segment_steps(len(programs))
        per_shard = MIN_SHARD_WORLDS_GRAPHS if self.graphs else MIN_SHARD_WORLDS
        shards = min(self.threads, max(1, len(programs) // per_shard))
        bounds = np.linspace(0, len(programs), shards + 1).round().astype(int)
        jobs, fresh = [], False
        for i, (a, b) in enumerate(itertools.pairwise(bounds)):
            part = programs[a:b]
            buffers = self._buffers_for(len(part), segment, i)
            launches, arrays = self._prepare(buffers, part, adjoint=adjoint)
            fresh |= launches.graphs is not None and not launches.graphs
            jobs.append((buffers, part, launches, arrays))

        def run(job) -> tuple[dict, list]:
            b, part, launches, arrays = job
            forward = self._forward(b, launches, record_last=adjoint, keep_positions=keep_positions)
            if not adjoint:
                return forward, []
            self._backward(b, launches, forward)
            raw = {name: a.grad.numpy().astype(np.float64) for name, a in arrays.items()}
            worlds = world_gradients(raw, part, b.cm)
            return forward, [p.parameter_gradient(g, self.creature) for p, g in zip(part, worlds, strict=True)]

        # A CPU graph capture records every launch on the device, from any thread: capture one shard at a time.
        if self._pool is None or len(jobs) == 1 or fresh:
            return [run(job) for job in jobs]
        return list(self._pool.map(run, jobs))

    def _merge(self, forwards: list[dict]) -> dict:
        """One forward dict (and its score) from the shards', in world order."""
        if len(forwards) == 1:
            return forwards[0]
        out: dict[str, Any] = {"final_com": np.concatenate([f["final_com"] for f in forwards]),
                               "com_y": np.concatenate([f["com_y"] for f in forwards], axis=1),
                               "work": np.concatenate([f["work"] for f in forwards]),
                               "failed": np.concatenate([f["failed"] for f in forwards])}
        out["score"] = score(self.task, self.creature, out["final_com"], out["com_y"].max(axis=0), out["work"],
                             out["failed"])
        if "positions" in forwards[0]:
            out["positions"] = np.concatenate([f["positions"] for f in forwards])
        return out

    def segment_steps(self, world_count: int) -> int:
        """Steps per segment (checkpoint interval, or window) for a batch of ``world_count`` worlds."""
        s = self.settings
        if s.window_seconds is not None:
            return max(1, min(self.steps, round(s.window_seconds / self.options.dt)))
        if s.checkpoint_steps is not None:
            return min(s.checkpoint_steps, self.steps)
        if segment_bytes(self._model(world_count), self.steps) <= SINGLE_SEGMENT_BYTES:
            return self.steps
        return math.ceil(math.sqrt(self.steps))

    # -- setup -------------------------------------------------------------------------------------------
    def _model(self, world_count: int) -> CompiledModel:
        if world_count not in self._models:
            self._models[world_count] = compile_model([self.creature] * world_count, self.device)
        return self._models[world_count]

    def _buffers_for(self, world_count: int, segment_steps: int, shard: int = 0) -> DiffBuffers:
        key = (world_count, segment_steps, shard)
        if key not in self._buffers:
            self._buffers[key] = DiffBuffers(self._model(world_count), segment_steps,
                                             math.ceil(self.steps / segment_steps))
        return self._buffers[key]

    def _prepare(self, b: DiffBuffers, programs, *, adjoint: bool) -> tuple[SegmentLaunches, dict[str, wp.array]]:
        """The launches of this batch and, with ``adjoint``, the controller arrays whose ``grad`` the backward
        pass fills. With graphs, a batch whose layout was seen before reuses that batch's launches (and
        graphs): its controller values are copied into the held arrays and their gradients zeroed."""
        first = programs[0]
        names = DIFFERENTIATED_ARRAYS.get(getattr(first, "kind", ""))
        if names is None:
            raise TypeError(
                f"programs: expected CpgProgram or OpcodeProgram (differentiable), got {type(first).__name__}"
            )
        if any(len(getattr(p, "feedback", ())) for p in programs):
            raise ValueError("programs: a CPG with contact feedback is not differentiable (its phase depends on "
                             "the feet's contact); optimize it with ga, cmaes or a derivative-free nlopt algorithm")
        if any(len(getattr(p, "warp", ())) for p in programs):
            raise ValueError("programs: a CPG with a phase warp has no adjoint yet; optimize it with ga, cmaes or a "
                             "derivative-free nlopt algorithm")
        control = compile_control(b.cm, list(programs), self.seconds)
        # Buffers live as long as the simulator, so their identity stands for world count, segment and shard.
        key = (id(b), adjoint, control_layout(control)) if self.graphs else None
        if key in self._held:
            held, arrays, launches = self._held.pop(key)
            copy_control(held, control)
            for a in arrays.values():
                a.grad.zero_()
            self._held[key] = (held, arrays, launches)  # most recently used last
            return launches, arrays
        arrays = {name: getattr(control, name) for name in names} if adjoint else {}
        for name, a in arrays.items():
            a.requires_grad = True
            setattr(control, name, a)  # refresh the struct's copy of the array descriptor (its grad pointer)
        st = self.settings
        launches = SegmentLaunches(b, control, self.params, self.params_no_contact, st.temperature,
                                   st.contact_smoothing, self.engine, adjoint=adjoint, graphs=self.graphs)
        if key is not None:
            self._held[key] = (control, arrays, launches)
            while len(self._held) > HELD_LAYOUTS:
                self._held.pop(next(iter(self._held)))
        return launches, arrays

    # -- passes ------------------------------------------------------------------------------------------
    def _segments(self, b: DiffBuffers) -> list[tuple[int, int]]:
        s = b.segment_steps
        return [(k0, min(s, self.steps - k0)) for k0 in range(0, self.steps, s)]

    def _forward(self, b: DiffBuffers, launches: SegmentLaunches, *, record_last: bool, keep_positions: bool) -> dict:
        cm, spec = b.cm, self.creature
        com_y = np.zeros((self.steps + 1, cm.world_count))
        com_y[0] = spec.rest_com[1]
        work = np.zeros(cm.world_count)
        positions = np.zeros((self.steps + 1, cm.node_count, 3), dtype=np.float32) if keep_positions else None
        segments = self._segments(b)
        with wp.ScopedDevice(self.device):
            b.reset()
            for k, (start, length) in enumerate(segments):
                b.load(k)
                launches.forward(start, length, record=record_last and k == len(segments) - 1)
                b.store(k + 1, length)
                com_y[start + 1 : start + length + 1] = b.com_sum.numpy()[1 : length + 1] / spec.total_mass
                work += b.power.numpy()[:length].astype(np.float64).sum(axis=0) * self.options.dt
                if positions is not None:
                    positions[start : start + length + 1] = b.q.numpy()[: length + 1]
            q_final = b.checkpoints["q"].numpy()[-1].astype(np.float64).reshape(cm.world_count, -1, 3)
            failed_step = b.failed_step.numpy()
        masses = spec.masses
        final_com = (q_final * masses[None, :, None]).sum(axis=1) / masses.sum()
        failed = (failed_step < self.steps) | ~np.all(np.isfinite(com_y), axis=0)
        out = {
            "score": score(self.task, spec, final_com, com_y.max(axis=0), work, failed),
            "final_com": final_com,
            "com_y": com_y,
            "work": work,
            "failed": failed,
        }
        if positions is not None:
            shape = (self.steps + 1, cm.world_count, spec.node_count, 3)
            out["positions"] = positions.astype(np.float64).reshape(shape).swapaxes(0, 1)
        return out

    def _backward(self, b: DiffBuffers, launches: SegmentLaunches, forward: dict) -> None:
        cm, dt = b.cm, self.options.dt
        truncated = self.settings.window_seconds is not None
        d_com, d_max, d_work = fitness_adjoint(self.task, self.creature, forward["final_com"],
                                               forward["com_y"].max(axis=0), forward["work"], forward["failed"])
        masses = self.creature.masses
        node_seed = (d_com[:, None, :] * (masses / masses.sum())[None, :, None]).reshape(-1, 3).astype(np.float32)
        # The peak height is reached at one step per world (still at rest height: no seed).
        peak_step = np.argmax(forward["com_y"], axis=0)
        peak_seed = np.where(peak_step > 0, d_max / self.creature.total_mass, 0.0).astype(np.float32)
        power_seed = np.broadcast_to((d_work * dt).astype(np.float32), (b.segment_steps, cm.world_count))
        segments = self._segments(b)
        with wp.ScopedDevice(self.device):
            node_seed_wp = wp.array(node_seed, dtype=wp.vec3)
            power_seed_wp = wp.array(np.ascontiguousarray(power_seed), dtype=wp.float32)
            for k in reversed(range(len(segments))):
                start, length = segments[k]
                if k != len(segments) - 1:
                    b.load(k)
                    launches.forward(start, length, record=True)
                b.zero_adjoints()
                if k == len(segments) - 1 or truncated:
                    wp.copy(b.q.grad[length], node_seed_wp)
                else:
                    b.seed_carried_adjoint(length)
                wp.copy(b.power.grad, power_seed_wp, count=length * cm.world_count)
                rows = peak_step - start
                for w in np.flatnonzero((rows >= 1) & (rows <= length) & (peak_seed != 0.0)):
                    b.com_sum.grad[int(rows[w])][int(w) : int(w) + 1].fill_(float(peak_seed[w]))
                launches.backward(start, length)
                if not truncated:
                    b.hold_carried_adjoint()
