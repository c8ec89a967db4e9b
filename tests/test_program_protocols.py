"""kernels/ reads controller programs only through the protocols and limits of ``crawlies.kernels.programs``: any
object with a program's fields runs as the genome does, trees compile against the limits the evaluator is given,
and the genomes' encodings and defaults are the device's."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import pytest

from crawlies.creatures.format import load_creature
from crawlies.kernels.evaluate import Evaluator
from crawlies.kernels.programs import DEVICE_TREE_LIMITS, TREE_OPERATORS, TREE_TERMINALS, TreeLimits
from crawlies.kernels.simulate import simulate
from crawlies.kernels.tasks import Task
from crawlies.optim.genomes import OPERATORS, TERMINALS, CpgConfig, CpgProgram, TreeConfig, TreeNode, TreeProgram


@dataclass(frozen=True)
class _Sines:
    """Not a genome: just the fields a periodic program has."""

    frequency: tuple[float, ...]
    amplitude: tuple[float, ...]
    phase: tuple[float, ...]
    offset: tuple[float, ...]
    kind: str = "cpg"


def test_any_object_with_a_periodic_programs_fields_runs_as_the_genome():
    """A plain dataclass of kind "cpg" simulates bit for bit as the CpgProgram with the same numbers."""
    spec = load_creature("worm-2d")
    genome = CpgProgram.from_vector(np.random.default_rng(3).random(CpgConfig().dimension(spec.channel_count)),
                                    spec.channel_count)
    plain = _Sines(genome.frequency, genome.amplitude, genome.phase, genome.offset)
    a, b = (simulate(spec, controls=[p], seconds=0.3, record_every=50, device="cpu")[0] for p in (genome, plain))
    np.testing.assert_array_equal(a.positions, b.positions)


def _chain(depth: int) -> TreeNode:
    node = TreeNode("time")
    for _ in range(depth - 1):
        node = TreeNode("sin", 0.0, (node,))
    return node


def test_trees_compile_against_the_evaluators_limits():
    """A depth-8 tree is refused against the device's default limits (naming the tree and field) and scored
    against limits that allow it; limits whose stack cannot hold their deepest tree are refused."""
    spec = load_creature("worm-2d")
    program = TreeProgram((_chain(8),) * spec.channel_count)
    with pytest.raises(ValueError, match=r"world 0: trees: tree 0: depth: expected <= 6, got 8"):
        Evaluator(spec, Task("walk"), seconds=0.05, device="cpu").evaluate([program])
    limits = TreeLimits(max_depth=8, stack_size=10)
    score = Evaluator(spec, Task("walk"), seconds=0.05, device="cpu", tree_limits=limits).evaluate([program])
    assert np.isfinite(score.fitness).all()
    with pytest.raises(ValueError, match=r"TreeLimits.stack_size: expected >= max_depth \+ 2 = 10, got 9"):
        TreeLimits(max_depth=8, stack_size=9)


def test_genomes_use_the_devices_encodings_and_limits():
    """The tree genome's operator and terminal codes are the interpreter's, and TreeConfig's defaults are the
    device's limits."""
    assert OPERATORS == TREE_OPERATORS and TERMINALS == TREE_TERMINALS
    config = TreeConfig()
    assert {f.name: getattr(DEVICE_TREE_LIMITS, f.name) for f in fields(TreeLimits)} == {
        f.name: getattr(config, f.name) for f in fields(TreeLimits)}
