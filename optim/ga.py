"""The genetic algorithm as the seed (Luchini 2010, after GAlib) runs it, behind the ask/tell protocol.

Generational (GAlib's ``GASimpleGA`` with elitism): each generation the ``elite_count`` best survive
unchanged (and are not re-evaluated: CPU rollouts are deterministic) and ``population - elite_count``
offspring replace the rest. Steady-state (GAlib's ``GASteadyStateGA``): each generation
``replacement_fraction × population`` offspring join the population and the same number of worst
individuals leave (ties keep the older). Offspring come from pairs of selected parents, crossed over
with probability ``crossover_rate`` and each mutated with probability ``mutation_rate`` (op-code programs:
``opcode_mutation_rate``).

Generation 0 is the random initial population; ``generations`` more follow.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from crawlies.optim import operators as ops
from crawlies.optim.base import Optimizer, selection_fitness
from crawlies.optim.genomes import weighted_index


@dataclass(frozen=True)
class GAConfig:
    """Hyperparameters of :class:`GeneticAlgorithm`.

    Attributes:
        population: Individuals per generation (>= 2).
        generations: Generations after the initial population (>= 0). The default, 250, is GAlib's
            (``gaDefNumGen``), the library the seed's GA ran on; 30 left most runs still improving
            (benchmarks/evolve).
        elite_count: Best individuals copied unchanged into the next generation (generational only).
        selection: ``"tournament"``, ``"roulette"`` (fitness-shifted) or ``"rank"`` (linear).
        tournament_size: Contestants per tournament.
        rank_pressure: Linear-ranking selection pressure in [1, 2] (expected copies of the best).
        crossover_rate: Probability that a pair of parents is crossed over (else copied).
        mutation_rate: Probability that an offspring is mutated (by one operator): trees and vectors.
        opcode_mutation_rate: The same for op-code programs, whose slots interact through wave ops: 0.8
            beat 0.5 on snake-3d and starfish-3d over 4 seeds each, while 0.8 lowered the CPG and tree results
            on worm-2d (benchmarks/evolve).
        mutation_sigma: Gaussian mutation scale as a fraction of each parameter's range.
        blend_alpha: α of BLX-α crossover for vector genomes.
        steady_state: Steady-state replacement instead of generational.
        replacement_fraction: Steady-state: fraction of the population replaced per generation, in (0, 1].
        opcode_mutation_weights: Relative odds of op-code (replace, perturb, insert, delete) mutations.
        tree_mutation_weights: Relative odds of tree (point, subtree) mutations.
        crossover_tries: Attempts at a subtree crossover within tree limits before keeping the parents.
    """

    population: int = 64
    generations: int = 250
    elite_count: int = 2
    selection: str = "tournament"
    tournament_size: int = 3
    rank_pressure: float = 1.7
    crossover_rate: float = 0.9
    mutation_rate: float = 0.5
    opcode_mutation_rate: float = 0.8
    mutation_sigma: float = 0.1
    blend_alpha: float = 0.5
    steady_state: bool = False
    replacement_fraction: float = 0.25
    opcode_mutation_weights: tuple[float, float, float, float] = (1.0, 2.0, 0.5, 0.5)
    tree_mutation_weights: tuple[float, float] = (1.0, 1.0)
    crossover_tries: int = 8

    def __post_init__(self) -> None:
        def fail(name: str, expected: str) -> None:
            raise ValueError(f"GAConfig.{name}: expected {expected}, got {getattr(self, name)!r}")

        def integer(name: str, low: int) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                fail(name, f"an integer >= {low}")

        def number(name: str, low: float, high: float) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (low <= v <= high):
                fail(name, f"a number in [{low}, {high}]")

        integer("population", 2)
        integer("generations", 0)
        integer("elite_count", 0)
        integer("tournament_size", 1)
        integer("crossover_tries", 1)
        if self.elite_count >= self.population:
            fail("elite_count", f"fewer than population = {self.population}")
        if self.selection not in ops.SELECTIONS:
            fail("selection", f"one of {ops.SELECTIONS}")
        number("rank_pressure", 1.0, 2.0)
        number("crossover_rate", 0.0, 1.0)
        number("mutation_rate", 0.0, 1.0)
        number("opcode_mutation_rate", 0.0, 1.0)
        number("mutation_sigma", 0.0, math.inf)
        number("blend_alpha", 0.0, math.inf)
        if not isinstance(self.steady_state, bool):
            fail("steady_state", "true or false")
        number("replacement_fraction", 0.0, 1.0)
        if self.replacement_fraction <= 0.0:
            fail("replacement_fraction", "a fraction in (0, 1]")
        for name, count in (("opcode_mutation_weights", 4), ("tree_mutation_weights", 2)):
            w = getattr(self, name)
            ok = isinstance(w, tuple) and len(w) == count
            if not ok or not all(isinstance(v, (int, float)) and v >= 0 for v in w) or sum(w) <= 0:
                fail(name, f"{count} weights >= 0 with a positive sum")

    @property
    def offspring_count(self) -> int:
        """Individuals evaluated per generation after the first."""
        if self.steady_state:
            return max(1, round(self.replacement_fraction * self.population))
        return self.population - self.elite_count

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))


class GeneticAlgorithm(Optimizer):
    """The seed's GA over any genome kind of a :class:`~crawlies.optim.problem.Problem`.

    ``ask`` returns a list of genomes (op-code or tree programs), or a ``(batch, dimension)`` array for
    vector genomes.
    """

    name = "ga"

    def __init__(self, config: GAConfig | None = None) -> None:
        super().__init__()
        self.config = config or GAConfig()
        self.generation = -1  # last completed generation; -1 before the initial population
        self.population: list[Any] = []
        self.fitness: NDArray[np.float64] = np.zeros(0)

    # -- protocol ----------------------------------------------------------------------------------------------
    @property
    def next_batch_size(self) -> int:
        return self.config.population if self.generation < 0 else self.config.offspring_count

    @property
    def done(self) -> bool:
        return self.generation >= self.config.generations

    @property
    def stop_reason(self) -> str:
        return f"{self.config.generations} generations completed" if self.done else ""

    def population_fitness(self) -> NDArray[np.float64]:
        return self.fitness

    def _setup(self) -> None:
        self.generation = -1
        self.population, self.fitness = [], np.zeros(0)

    def _ask(self):
        if self.generation < 0:
            batch = [self.problem.random_genome(self.rng) for _ in range(self.config.population)]
        else:
            batch = self._offspring(self.config.offspring_count)
        return np.stack(batch) if self.problem.genome_kind == "vector" else batch

    def _tell(self, candidates, fitness: NDArray[np.float64], grad) -> None:
        told = [np.array(c, dtype=np.float64) for c in candidates] if self._is_vector else list(candidates)
        if self.generation < 0:
            self.population, self.fitness = told, fitness.copy()
        elif self.config.steady_state:
            pool = self.population + told
            pool_fitness = np.concatenate([self.fitness, fitness])
            keep = np.argsort(-selection_fitness(pool_fitness), kind="stable")[: self.config.population]
            keep.sort()  # keep survivors in population order, so the state doesn't depend on sort details
            self.population = [pool[k] for k in keep]
            self.fitness = pool_fitness[keep]
        else:
            elite = self._elite_indices()
            self.population = [self.population[k] for k in elite] + told
            self.fitness = np.concatenate([self.fitness[elite], fitness])
        self.generation += 1

    # -- breeding ------------------------------------------------------------------------------------------------
    @property
    def _is_vector(self) -> bool:
        return self.problem.genome_kind == "vector"

    def _elite_indices(self) -> NDArray[np.int64]:
        order = np.argsort(-selection_fitness(self.fitness), kind="stable")
        return order[: self.config.elite_count]

    def _offspring(self, count: int) -> list[Any]:
        c, rng, population = self.config, self.rng, self.population
        out: list[Any] = []
        f = selection_fitness(self.fitness)  # once, not per pair
        rate = c.opcode_mutation_rate if self.problem.genome_kind == "opcodes" else c.mutation_rate
        while len(out) < count:
            i, j = ops.select(
                f, 2, rng, c.selection, tournament_size=c.tournament_size, rank_pressure=c.rank_pressure,
                prepared=True,
            ).tolist()
            a, b = population[i], population[j]
            if rng.random() < c.crossover_rate:
                a, b = self._crossover(a, b)
            for child in (a, b):
                if len(out) < count:
                    out.append(self._mutate(child) if rng.random() < rate else child)
        return out

    def _crossover(self, a, b):
        p, c = self.problem, self.config
        if p.genome_kind == "opcodes":
            return ops.one_point_crossover(a, b, self.rng, p.opcodes)
        if p.genome_kind == "trees":
            return ops.tree_crossover(a, b, self.rng, p.trees, tries=c.crossover_tries)
        return ops.blend_crossover(a, b, self.rng, alpha=c.blend_alpha, lower=p.lower, upper=p.upper)

    def _mutate(self, genome):
        p, c, rng = self.problem, self.config, self.rng
        if p.genome_kind == "opcodes":
            which = weighted_index(rng, c.opcode_mutation_weights)
            if which == 0:
                return ops.replace_op(genome, rng, p.actuator_count, p.claw_count, p.opcodes)
            if which == 1:
                return ops.perturb_op(genome, rng, p.opcodes, c.mutation_sigma)
            if which == 2:
                return ops.insert_op(genome, rng, p.actuator_count, p.claw_count, p.opcodes)
            return ops.delete_op(genome, rng, p.opcodes)
        if p.genome_kind == "trees":
            k = int(rng.integers(len(genome.trees)))
            tree = genome.trees[k]
            if weighted_index(rng, c.tree_mutation_weights) == 0:
                tree = ops.point_mutation(tree, rng, c.mutation_sigma)
            else:
                tree = ops.subtree_mutation(tree, rng, p.trees, tries=c.crossover_tries)
            return ops.with_tree(genome, k, tree)
        return ops.gaussian_mutation(genome, rng, sigma=c.mutation_sigma, lower=p.lower, upper=p.upper)

    # -- checkpoints ---------------------------------------------------------------------------------------------
    def _state_dict(self) -> dict:
        return {
            "generation": self.generation,
            "population": [self.problem.genome_to_json(g) for g in self.population],
            "fitness": self.fitness.tolist(),
        }

    def _load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.generation = int(state["generation"])
        self.population = [self.problem.genome_from_json(g) for g in state["population"]]
        self.fitness = np.asarray(state["fitness"], dtype=np.float64)
        if self.fitness.shape != (len(self.population),):
            raise ValueError(
                f"ga state: fitness: expected one per individual ({len(self.population)}), got {self.fitness.shape}"
            )
        if self.generation >= 0 and len(self.population) != self.config.population:
            raise ValueError(
                f"ga state: population: expected {self.config.population} individuals, got {len(self.population)}"
            )

