"""Problems: what an optimizer optimizes. A problem makes random genomes, scores batches of them (counting
rollouts), and converts genomes to and from JSON for checkpoints.

Genome kinds: ``"opcodes"`` (:class:`~crawlies.optim.genomes.OpcodeProgram`), ``"trees"``
(:class:`~crawlies.optim.genomes.TreeProgram`) and ``"vector"`` (a float64 array in the box
[``lower``, ``upper``]; the CPG controller's genome is its unit-box vector).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from crawlies.kernels.programs import DEVICE_TREE_LIMITS
from crawlies.optim.genomes import (
    CONTROLLER_KINDS,
    CpgConfig,
    CpgProgram,
    GaitConfig,
    OpcodeConfig,
    OpcodeProgram,
    Program,
    TreeConfig,
    TreeProgram,
    gait_layout,
    random_terminal,
    random_tree,
)

if TYPE_CHECKING:
    from crawlies.kernels.evaluate import Evaluator

GENOME_KINDS = ("opcodes", "trees", "vector")


#: Controllers whose genome is a vector in the unit box (decoding to a CPG program).
VECTOR_CONTROLLERS = ("cpg", "gait")


def genome_kind_of(controller: str) -> str:
    """The genome kind of a controller kind's genomes: the CPG's and the gait's are ``"vector"``s, the others
    their own."""
    return "vector" if controller in VECTOR_CONTROLLERS else controller


#: Attempts at drawing a random tree within ``TreeConfig.max_size`` before settling for a terminal.
_RANDOM_TREE_TRIES = 100


class Problem:
    """Base problem. Subclasses set :attr:`genome_kind` and implement :meth:`random_genome` and :meth:`_score`.

    Attributes:
        genome_kind: One of :data:`GENOME_KINDS`.
        rollouts: Rollouts (fitness evaluations) spent so far.
        last_metrics: Per-candidate metrics of the last evaluated batch, name -> shape (batch,).
    """

    genome_kind: str = "vector"

    def __init__(self) -> None:
        self.rollouts = 0
        self.last_metrics: dict[str, NDArray[np.float64]] = {}

    # vector genomes: the box
    dimension: int = 0
    lower: NDArray[np.float64] = np.zeros(0)
    upper: NDArray[np.float64] = np.zeros(0)

    def random_genome(self, rng: np.random.Generator) -> Any:
        raise NotImplementedError

    def evaluate(self, genomes: Sequence[Any] | NDArray[np.float64]) -> NDArray[np.float64]:
        """Fitness of each genome, shape (batch,), higher is better; counts ``len(genomes)`` rollouts."""
        if len(genomes) == 0:
            raise ValueError("evaluate: expected at least one genome, got none")
        fitness, metrics = self._score(genomes)
        self.rollouts += len(genomes)
        self.last_metrics = {k: np.asarray(v, dtype=np.float64) for k, v in metrics.items()}
        return np.asarray(fitness, dtype=np.float64)

    def _score(self, genomes) -> tuple[NDArray[np.float64], Mapping[str, NDArray]]:
        raise NotImplementedError

    def metrics_of(self, index: int) -> dict[str, float]:
        """Metrics of candidate ``index`` of the last evaluated batch."""
        return {k: float(v[index]) for k, v in self.last_metrics.items()}

    def genome_to_json(self, genome: Any) -> Any:
        """JSON-ready form of ``genome`` (a program's ``json_form``: for trees, immutable tuples shared with the
        program's nodes, which ``json.dumps`` writes as lists and :meth:`genome_from_json` reads back)."""
        if self.genome_kind == "vector":
            return [float(v) for v in np.asarray(genome, dtype=np.float64)]
        return genome.json_form()

    def genome_from_json(self, data: Any) -> Any:
        """Inverse of :meth:`genome_to_json`; raises ``ValueError`` when malformed."""
        try:
            if self.genome_kind == "vector":
                x = np.asarray(data, dtype=np.float64)
                if x.shape != (self.dimension,):
                    raise ValueError(f"expected shape ({self.dimension},), got {x.shape}")
                return x
            if self.genome_kind == "opcodes":
                return OpcodeProgram.from_dict(data)
            return TreeProgram.from_dict(data)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"genome ({self.genome_kind}): malformed: {exc}") from exc


class ControllerProblem(Problem):
    """Evolve one controller kind for one creature and task: genomes decode to programs the evaluator scores.

    Args:
        evaluator: Scores programs (fixes creature, task, physics and duration).
        controller: One of ``"opcodes"``, ``"trees"``, ``"cpg"``, ``"gait"``.
        opcodes, trees, cpg, gait: Genome bounds of each kind (only the chosen one is used).

    Metrics per candidate: ``distance``, ``body_lengths``, ``height_gain``, ``work``, ``failed`` (0/1).
    """

    def __init__(
        self,
        evaluator: Evaluator,
        controller: str,
        *,
        opcodes: OpcodeConfig | None = None,
        trees: TreeConfig | None = None,
        cpg: CpgConfig | None = None,
        gait: GaitConfig | None = None,
    ) -> None:
        super().__init__()
        if controller not in CONTROLLER_KINDS:
            raise ValueError(f"controller: expected one of {CONTROLLER_KINDS}, got {controller!r}")
        spec = evaluator.creature
        if spec.channel_count == 0:
            raise ValueError(f"creature {spec.name!r}: expected at least one muscle, actuated joint or claw, got none")
        self.evaluator = evaluator
        self.controller = controller
        self.opcodes = opcodes or OpcodeConfig()
        self.trees = trees or TreeConfig()
        self.cpg = cpg or CpgConfig()
        self.gait = gait or GaitConfig()
        self.actuator_count = spec.actuator_count
        self.claw_count = len(spec.claws)
        self.channel_count = spec.channel_count
        if controller == "trees":
            _check_device_tree_limits(self.trees)
        self.genome_kind = genome_kind_of(controller)
        self.layout = gait_layout(spec, self.gait) if controller == "gait" else None
        if controller in VECTOR_CONTROLLERS:
            self.dimension = self.layout.dimension if self.layout else self.cpg.dimension(self.channel_count)
            self.lower, self.upper = np.zeros(self.dimension), np.ones(self.dimension)

    def random_genome(self, rng: np.random.Generator) -> Any:
        if self.controller == "opcodes":
            return OpcodeProgram.random(rng, self.actuator_count, self.claw_count, self.opcodes)
        if self.controller == "trees":
            return TreeProgram(tuple(_random_bounded_tree(rng, self.trees) for _ in range(self.channel_count)))
        return rng.random(self.dimension)

    def decode(self, genome: Any) -> Program:
        """The program a genome stands for (CPG and gait vectors decode from the unit box)."""
        if self.layout is not None:
            return self.layout.program(genome)
        if self.controller == "cpg":
            return CpgProgram.from_vector(genome, self.channel_count, self.cpg)
        return genome

    def _score(self, genomes):
        score = self.evaluator.evaluate([self.decode(g) for g in genomes])
        metrics = {
            "distance": score.distance,
            "body_lengths": score.body_lengths,
            "height_gain": score.height_gain,
            "work": score.work,
            "failed": score.failed.astype(np.float64),
        }
        return score.fitness, metrics


def _check_device_tree_limits(config: TreeConfig) -> None:
    # The evaluator compiles trees against the device interpreter's limits (its stack and bounds).
    device = DEVICE_TREE_LIMITS
    if config.max_depth > device.max_depth or config.max_size > device.max_size:
        raise ValueError(
            f"trees: expected max_depth <= {device.max_depth} and max_size <= {device.max_size} "
            f"(the device interpreter's limits), got max_depth={config.max_depth}, max_size={config.max_size}"
        )


def _random_bounded_tree(rng: np.random.Generator, config: TreeConfig):
    """Ramped half-and-half tree of at most ``init_depth`` levels and ``max_size`` nodes."""
    for _ in range(_RANDOM_TREE_TRIES):
        depth = int(rng.integers(2, config.init_depth + 1)) if config.init_depth >= 2 else 1
        tree = random_tree(rng, depth, grow=bool(rng.integers(2)))
        if tree.size() <= config.max_size:
            return tree
    return random_terminal(rng)


# -- test functions (maximised as their negatives), for optimizer tests before any creature -------------------
def sphere(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Σ x_i², minimum 0 at the origin; x shape (batch, dimension)."""
    return np.sum(np.asarray(x) ** 2, axis=1)


def rosenbrock(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Σ 100 (x_{i+1} − x_i²)² + (1 − x_i)², minimum 0 at (1, …, 1); x shape (batch, dimension)."""
    x = np.asarray(x)
    return np.sum(100.0 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1.0 - x[:, :-1]) ** 2, axis=1)


TEST_FUNCTIONS: dict[str, Callable[[NDArray[np.float64]], NDArray[np.float64]]] = {
    "sphere": sphere,
    "rosenbrock": rosenbrock,
}


class FunctionProblem(Problem):
    """Maximise ``-function(x)`` over a box: the optimizers' convergence tests run on these.

    Args:
        function: A name in :data:`TEST_FUNCTIONS` or a callable mapping (batch, dimension) → (batch,).
        dimension: Genome length.
        lower, upper: Box bounds (scalars or shape (dimension,)).
    """

    genome_kind = "vector"

    def __init__(self, function: str | Callable, dimension: int, *, lower: float = -5.0, upper: float = 5.0) -> None:
        super().__init__()
        if isinstance(function, str):
            if function not in TEST_FUNCTIONS:
                raise ValueError(f"function: expected one of {sorted(TEST_FUNCTIONS)}, got {function!r}")
            function = TEST_FUNCTIONS[function]
        if isinstance(dimension, bool) or not isinstance(dimension, int) or dimension < 1:
            raise ValueError(f"dimension: expected an integer >= 1, got {dimension!r}")
        self.function = function
        self.dimension = dimension
        self.lower = np.broadcast_to(np.asarray(lower, dtype=np.float64), (dimension,)).copy()
        self.upper = np.broadcast_to(np.asarray(upper, dtype=np.float64), (dimension,)).copy()
        if not np.all(self.lower < self.upper):
            raise ValueError(f"bounds: expected lower < upper, got {self.lower} and {self.upper}")

    def random_genome(self, rng: np.random.Generator) -> NDArray[np.float64]:
        return self.lower + rng.random(self.dimension) * (self.upper - self.lower)

    def _score(self, genomes):
        x = np.asarray(genomes, dtype=np.float64).reshape(len(genomes), self.dimension)
        return -np.asarray(self.function(x), dtype=np.float64), {}
