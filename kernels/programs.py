"""What the device side knows of controller programs: the encodings it runs, the limits it accepts, and the
protocols its host compile (:func:`crawlies.kernels.control.compile_control`) reads.

The genomes themselves (op-code sequences, expression trees, CPG parameters) are NumPy data owned by
:mod:`crawlies.optim.genomes`; they import the encodings from here and satisfy the protocols structurally, so
nothing in ``kernels/`` imports them. A program says which device program runs it by its ``kind``
(:data:`PROGRAM_KINDS`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.spec import CreatureSpec

#: ``kind`` of the programs each device program runs.
PROGRAM_KINDS = ("opcodes", "trees", "cpg")

# -- op-code instructions ------------------------------------------------------------------------------
# The host compile replays them into command tables (kernels/opcode_compile.py); the device reads the tables.
OP_NOTHING, OP_CONTRACT, OP_EXTEND, OP_CLOSE, OP_OPEN, OP_WAVE_CONTRACT, OP_WAVE_EXTEND = range(7)
OP_NAMES = ("nothing", "contract", "extend", "close", "open", "wave-contract", "wave-extend")
OP_KIND_COUNT = len(OP_NAMES)
WAVE_KINDS = (OP_WAVE_CONTRACT, OP_WAVE_EXTEND)
#: Kinds whose target is an actuator (the others address a claw, or nothing).
ACTUATOR_KINDS = (OP_CONTRACT, OP_EXTEND, *WAVE_KINDS)

# -- expression-tree bytecode --------------------------------------------------------------------------
# The codes ``tree_value`` (kernels/control.py) interprets: terminals below 10 (0 pushes the constant), binary
# operators 10-19, unary 20-29, ternary 30.
#: Terminals: name -> opcode. Sensors are per channel (length, contact) or per body (height, tilt).
TREE_TERMINALS = {"const": 0, "time": 1, "length": 2, "contact": 3, "height": 4, "tilt": 5}
#: Operators: name -> (opcode, arity).
TREE_OPERATORS = {
    "add": (10, 2),
    "sub": (11, 2),
    "mul": (12, 2),
    "div": (13, 2),
    "min": (14, 2),
    "max": (15, 2),
    "sin": (20, 1),
    "cos": (21, 1),
    "neg": (22, 1),
    "abs": (23, 1),
    "ifpos": (30, 3),
}
#: Protected division: x / y where |y| > this, else 1.
PROTECTED_DIV_EPS = 1.0e-3


# -- limits --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class OpcodeLimits:
    """Op-code programs the device compile accepts: any well-formed one (length bounds are the optimizer's
    business, :class:`~crawlies.optim.genomes.OpcodeConfig`, whose field names these share so that a program's
    ``validate`` reads either).

    Attributes:
        min_ops, max_ops: Program length bounds.
        max_shift: Largest |shift| of a wave op [slots].
        max_hold: Largest hold of a wave op [slots].
    """

    min_ops: int = 1
    max_ops: int = 10_000
    max_shift: int = 2
    max_hold: int = 12


@dataclass(frozen=True)
class TreeLimits:
    """Expression trees the device interpreter runs (the genome's ``TreeConfig`` shares these field names).

    Attributes:
        max_depth: Deepest allowed node (a lone terminal has depth 1).
        max_size: Most nodes per tree.
        stack_size: Interpreter stack per channel (at least ``max_depth + 2``, so that no tree overflows it).
    """

    max_depth: int = 6
    max_size: int = 40
    stack_size: int = 16

    def __post_init__(self) -> None:
        if self.stack_size < self.max_depth + 2:
            raise ValueError(
                f"TreeLimits.stack_size: expected >= max_depth + 2 = {self.max_depth + 2}, got {self.stack_size}"
            )


#: What :func:`~crawlies.kernels.control.compile_control` checks op-code programs against.
DEVICE_OPCODE_LIMITS = OpcodeLimits()
#: What trees are compiled against unless an :class:`~crawlies.kernels.evaluate.Evaluator` says otherwise.
DEVICE_TREE_LIMITS = TreeLimits()


# -- protocols -----------------------------------------------------------------------------------------
class ControlProgram(Protocol):
    """What the device side asks of every controller program."""

    @property
    def kind(self) -> str:
        """Which device program runs it: one of :data:`PROGRAM_KINDS`."""
        ...

    def perturbed_copies(self, copies: int, sigma: float, *, seed: int) -> Sequence[ControlProgram]:
        """``copies`` copies with every continuous parameter nudged by relative noise ``sigma``, drawn from one
        generator seeded ``seed`` (a robust task's batch, :data:`~crawlies.kernels.tasks.ROBUST_SEED`)."""
        ...


class DifferentiableProgram(ControlProgram, Protocol):
    """A program the differentiable rollout (:class:`~crawlies.kernels.gradient.simulator.DiffSimulator`)
    differentiates."""

    def parameter_gradient(
        self, device_gradient: Mapping[str, NDArray[np.float64]], creature: CreatureSpec
    ) -> NDArray[np.float64]:
        """d fitness / d this program's parameters, from d fitness / d its world's slice of each differentiated
        ``Control`` array, keyed by the array's field name
        (:data:`~crawlies.kernels.gradient.simulator.DIFFERENTIATED_ARRAYS`)."""
        ...


class Instruction(Protocol):
    """One op of an op-code program, as the batch compile reads it (see ``Op`` in :mod:`crawlies.optim.genomes`)."""

    @property
    def kind(self) -> int: ...
    @property
    def target(self) -> int: ...
    @property
    def magnitude(self) -> float: ...
    @property
    def duration(self) -> float: ...
    @property
    def stride(self) -> int: ...
    @property
    def count(self) -> int: ...
    @property
    def shift(self) -> int: ...
    @property
    def hold(self) -> int: ...


class OpcodeSequence(DifferentiableProgram, Protocol):
    """An op-code program (``kind == "opcodes"``)."""

    @property
    def ops(self) -> Sequence[Instruction]: ...

    @property
    def period(self) -> float:
        """Loop period [s], the slot durations summed left to right."""
        ...

    def slot_starts(self) -> NDArray[np.float64]:
        """Slot start within the loop [s], shape (slot_count,)."""
        ...

    def slot_writes(self, actuator_count: int) -> list[list[tuple[int, float]]]:
        """Per slot, the (channel, command) writes applied at its start, in order."""
        ...

    def validate(self, actuator_count: int, claw_count: int, config: OpcodeLimits) -> None:
        """``ValueError`` naming the first bad op and field unless the program fits these counts and limits."""
        ...


class Expression(Protocol):
    """One channel's expression tree, as the compile reads it."""

    def postfix_code(self) -> tuple[tuple[int, ...], tuple[float, ...]]:
        """(opcodes, values) in postfix order (children before their operator), codes of :data:`TREE_OPERATORS`
        and :data:`TREE_TERMINALS`."""
        ...


class ExpressionProgram(ControlProgram, Protocol):
    """One expression tree per channel (``kind == "trees"``)."""

    @property
    def trees(self) -> Sequence[Expression]: ...

    def validate(self, channel_count: int, config: TreeLimits) -> None:
        """``ValueError`` naming the first bad tree unless there is one per channel within the limits."""
        ...


class PeriodicProgram(DifferentiableProgram, Protocol):
    """Per-channel sines (``kind == "cpg"``): u = offset + amplitude · sin(2π · frequency · t + phase − lag).

    Contact feedback is optional: a program with non-empty ``feedback`` (gain per channel), ``foot`` (its leg's
    foot node, -1 for none) and ``leg_phase`` (one value per channel each) gets the lag of
    :func:`crawlies.kernels.control.cpg_lag_next`; :func:`crawlies.kernels.control.compile_cpg` reads them when
    present (a Protocol cannot declare an optional attribute). So is a phase warp: non-empty ``warp`` (k, |k| < 1)
    and ``warp_phase`` (ω [rad]) make the sine's argument θ run θ − k · sin(θ − ω)
    (:func:`crawlies.kernels.control.cpg_warped`).
    """

    @property
    def frequency(self) -> Sequence[float]:
        """[Hz], one per channel."""
        ...

    @property
    def amplitude(self) -> Sequence[float]: ...
    @property
    def phase(self) -> Sequence[float]:
        """[rad], one per channel."""
        ...

    @property
    def offset(self) -> Sequence[float]: ...
