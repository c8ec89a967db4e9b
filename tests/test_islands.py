"""The island-model GA without Ray: per-island seeds, ring migration, determinism, exact resume, the run
directory's per-island columns, configuration checks, and ``--ray`` failing with the install hint when Ray
is missing while everything else still works."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import crawlies
from crawlies.cli import main
from crawlies.optim import FunctionProblem, GAConfig, GeneticAlgorithm, RunCheckpoint, Status, run
from crawlies.optim.islands import (
    Island,
    IslandConfig,
    IslandModel,
    IslandProblem,
    LocalIslands,
    island_seeds,
)
from crawlies.runs import read_log

SMALL = {"population": 8, "generations": 4, "seconds": 0.5, "device": "cpu", "seed": 3}
ISLANDS = {"islands": 3, "migration_interval": 2, "migrants": 2}


def _sphere_islands(count: int, *, population: int = 10, generations: int = 6) -> tuple[LocalIslands, IslandProblem]:
    def island() -> Island:
        return Island(FunctionProblem("sphere", 4), GeneticAlgorithm(GAConfig(population=population,
                                                                               generations=generations)))

    pool = LocalIslands([island() for _ in range(count)])
    return pool, IslandProblem(pool, FunctionProblem("sphere", 4))


def _best(path: Path) -> dict:
    return json.loads((path / "best.json").read_text())


def _log_without_wall(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k != "wall_seconds"} for row in read_log(path)]


def test_island_seeds_are_spawned_from_the_run_seed():
    """Island seeds come from SeedSequence(seed).spawn(count): reproducible, distinct, prefix-stable."""
    seeds = island_seeds(7, 4)
    assert seeds == island_seeds(7, 4) and len(set(seeds)) == 4
    assert island_seeds(7, 2) == seeds[:2] and island_seeds(8, 4) != seeds
    spawned = np.random.SeedSequence(7).spawn(4)[1]
    assert seeds[1] == int.from_bytes(spawned.generate_state(4, np.uint32).tobytes(), "little")


def test_isolated_islands_are_independent_gas_with_their_island_seeds():
    """With no migrants, each island is exactly a GA seeded with its island seed (same best as a plain run)."""
    _, problem = _sphere_islands(3)
    result = run(problem, IslandModel(IslandConfig(count=3, migrants=0)), seed=11)
    bests = []
    for seed in island_seeds(11, 3):
        alone = run(FunctionProblem("sphere", 4), GeneticAlgorithm(GAConfig(population=10, generations=6)), seed=seed)
        bests.append(alone.best_fitness)
    assert result.best_fitness == max(bests)
    last = result.trace[-1].extra
    assert [last[f"island_{i}_best"] for i in range(3)] == bests  # elitism: the population keeps each best
    assert result.rollouts == 3 * (10 + 6 * 8)


def _spy(pool: LocalIslands) -> tuple[list[str], list]:
    """Record every pool call, and each island's (population, fitness) right after each tell."""
    calls: list[str] = []
    after_tell: list = []
    original = pool.call

    def call(method, args=None):
        calls.append(method)
        out = original(method, args)
        if method == "tell":
            after_tell[:] = [(list(i.optimizer.population), i.optimizer.fitness.copy()) for i in pool.islands]
        return out

    pool.call = call  # type: ignore[method-assign]
    return calls, after_tell


def test_ring_migration_replaces_the_neighbours_worst_with_copies_of_the_best():
    """Every K generations, island i's M best replace island (i+1) % N's M worst (best for worst); the rest stay."""
    pool, problem = _sphere_islands(3)
    model = IslandModel(IslandConfig(count=3, migration_interval=3, migrants=2))
    model.setup(problem, seed=5)
    calls, told = _spy(pool)
    while not model.done:
        batch = model.ask()
        model.tell(batch, problem.evaluate(batch))
        if model.generations_done == 3:
            migrated = [(list(i.optimizer.population), i.optimizer.fitness.copy()) for i in pool.islands]
            before = [(list(p), f.copy()) for p, f in told]
    generation = ["ask", "evaluate", "tell"]
    assert calls == generation * 4 + ["emigrants", "immigrate"] + generation * 3 + ["emigrants", "immigrate"]
    for i, (population, fitness) in enumerate(migrated):
        own_pop, own_fit = before[i]
        src_pop, src_fit = before[(i - 1) % 3]
        best = np.argsort(-src_fit, kind="stable")[:2]
        worst = np.argsort(own_fit, kind="stable")[:2]
        np.testing.assert_array_equal(fitness[worst], src_fit[best])
        for k, b in zip(worst, best, strict=True):
            np.testing.assert_array_equal(population[k], src_pop[b])
        keep = np.setdiff1d(np.arange(10), worst)
        np.testing.assert_array_equal(fitness[keep], own_fit[keep])
        assert all(np.array_equal(population[k], own_pop[k]) for k in keep)


def _trace_values(result) -> list[tuple]:
    return [(r.iteration, r.best, r.median, r.mean, r.std, r.rollouts, dict(r.extra)) for r in result.trace]


def test_the_run_loop_stops_an_island_run_at_its_budget():
    """run() counts every island's batch against the budget and stops before one that would exceed it."""
    _, problem = _sphere_islands(3)
    result = run(problem, IslandModel(IslandConfig(count=3, migration_interval=1)), seed=2,
                 budget_rollouts=3 * 10 + 3 * 8 + 23)
    assert result.status is Status.BUDGET_EXHAUSTED and result.rollouts == 3 * 10 + 3 * 8
    assert [r.rollouts for r in result.trace] == [30, 54]


def test_an_island_run_resumes_from_a_json_checkpoint_exactly():
    """A checkpoint taken after generation 2 (through JSON), resumed on fresh islands, ends as the whole run."""
    config = IslandConfig(count=3, migration_interval=2, migrants=2)
    whole = run(_sphere_islands(3)[1], IslandModel(config), seed=4)
    saved = []
    run(_sphere_islands(3)[1], IslandModel(config), seed=4,
        callbacks=[lambda p: saved.append(json.dumps(p.checkpoint().to_dict())) or p.record.iteration == 2])
    resumed = run(_sphere_islands(3)[1], IslandModel(config), resume=RunCheckpoint.from_dict(json.loads(saved[-1])))
    assert _trace_values(resumed) == _trace_values(whole) and len(whole.trace) == 7
    np.testing.assert_array_equal(resumed.best_genome, whole.best_genome)
    assert resumed.best_fitness == whole.best_fitness and resumed.rollouts == whole.rollouts


def test_the_island_model_needs_an_island_problem_of_its_size():
    """IslandModel refuses a plain problem (TypeError) and a pool of another size (ValueError), naming both."""
    with pytest.raises(TypeError, match="IslandModel: problem: expected an IslandProblem, got FunctionProblem"):
        run(FunctionProblem("sphere", 4), IslandModel(IslandConfig(count=2)), seed=0)
    with pytest.raises(ValueError, match=r"IslandModel: pool: expected 2 islands \(config.count\), got 3"):
        run(_sphere_islands(3)[1], IslandModel(IslandConfig(count=2)), seed=0)


def test_island_evolve_is_deterministic_and_writes_per_island_columns(tmp_path):
    """Same seed, same island run (best.json, log without wall time); log.csv has island_<i>_best/median."""
    a, b = tmp_path / "a", tmp_path / "b"
    result = crawlies.evolve("worm-2d", out=a, **SMALL, **ISLANDS)
    crawlies.evolve("worm-2d", out=b, **SMALL, **ISLANDS)
    assert _best(a) == _best(b) and _log_without_wall(a / "log.csv") == _log_without_wall(b / "log.csv")
    rows = read_log(a / "log.csv")
    assert list(rows[0])[8:] == [f"island_{i}_{s}" for i in range(3) for s in ("best", "median")]
    assert [int(r["generation"]) for r in rows] == [0, 1, 2, 3, 4]
    assert result.rollouts == 3 * (8 + 4 * 6) and int(rows[-1]["rollouts"]) == result.rollouts
    assert float(rows[-1]["best"]) == result.fitness == max(float(rows[-1][f"island_{i}_best"]) for i in range(3))
    assert _best(a)["fitness"] == result.fitness
    assert "[islands]\ncount = 3\nmigration_interval = 2\nmigrants = 2\n" in (a / "config.toml").read_text()
    again = crawlies.evolve(config=a / "config.toml", out=tmp_path / "c")
    assert again.config == result.config and _best(tmp_path / "c") == _best(a)


def test_interrupted_island_run_resumes_exactly(tmp_path):
    """A callback stop after generation 1 (checkpoint written), then --resume: same files as uninterrupted."""
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    crawlies.evolve("worm-2d", out=whole, **SMALL, **ISLANDS)
    crawlies.evolve("worm-2d", out=cut, callbacks=[lambda p: p.record.iteration == 1], **SMALL, **ISLANDS)
    assert not (cut / "checkpoints" / "gen_0004.json").exists()
    result = crawlies.evolve(out=cut, resume=True)
    assert result.resumed_from.name == "gen_0001.json"
    assert _best(cut) == _best(whole) and _log_without_wall(cut / "log.csv") == _log_without_wall(whole / "log.csv")


def test_resume_keeps_the_island_settings(tmp_path):
    """Island settings are part of the run: --resume accepts the same ones and refuses others."""
    out = tmp_path / "run"
    crawlies.evolve("worm-2d", out=out, **{**SMALL, "generations": 1}, **ISLANDS)
    assert crawlies.evolve(out=out, resume=True, islands=3).resumed_from.name == "gen_0001.json"
    with pytest.raises(ValueError, match=r"islands: the run was started with IslandConfig\(count=3"):
        crawlies.evolve(out=out, resume=True, migrants=1)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"islands": 0}, r"\[islands\]: IslandConfig.count: expected an integer >= 1, got 0"),
        ({"islands": 2, "migrants": 8}, r"migrants: expected fewer than the population \(8\), got 8"),
        ({"islands": 2, "migration_interval": 0}, r"migration_interval: expected an integer >= 1"),
        ({"migrants": 1}, r"\[islands\]: count: expected the number of islands"),
        ({"islands": 2, "optimizer": "grad", "controller": "cpg"},
         r"islands: expected optimizer one of \('ga',\), got 'grad'"),
    ],
)
def test_bad_island_settings_are_rejected(tmp_path, kwargs, message):
    """Bad island settings raise ValueError naming the field before anything is written."""
    with pytest.raises(ValueError, match=message):
        crawlies.evolve("worm-2d", out=tmp_path / "run", **{**SMALL, **kwargs})
    assert not (tmp_path / "run").exists()


def test_unknown_island_key_in_a_config_file_lists_the_allowed_ones(tmp_path):
    """An unknown key in [islands] is an error listing count, migration_interval, migrants."""
    path = tmp_path / "exp.toml"
    path.write_text('creature = "worm-2d"\n[islands]\ncount = 2\nring = true\n')
    with pytest.raises(ValueError, match=r"\[islands\]: unknown key\(s\) \['ring'\]; allowed: \['count', "):
        crawlies.evolve(config=path)


def test_one_island_is_the_plain_ga(tmp_path):
    """islands=1 is the ordinary single-population run (same config, same result)."""
    a = crawlies.evolve("worm-2d", out=tmp_path / "a", islands=1, **SMALL)
    crawlies.evolve("worm-2d", out=tmp_path / "b", **SMALL)
    assert a.config.islands is None and _best(tmp_path / "a") == _best(tmp_path / "b")


@pytest.fixture
def no_ray(monkeypatch):
    """Ray imports fail, as on a machine without it."""
    monkeypatch.setitem(sys.modules, "ray", None)


@pytest.mark.parametrize(
    "args",
    [
        ["evolve", "--creature", "worm-2d", "--islands", "2", "--ray", "--out", "r"],
        ["evolve", "--creature", "worm-2d", "--islands", "2", "--ray", "auto", "--out", "r"],
        ["compare", "--creatures", "worm-2d", "--ray", "--out", "r"],
    ],
)
def test_without_ray_the_ray_flags_fail_with_the_install_hint(tmp_path, monkeypatch, capsys, no_ray, args):
    """Without Ray, --ray is one error line with the pip command, and nothing is written."""
    monkeypatch.chdir(tmp_path)
    code = main(args)
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and "pip install 'crawlies[distributed]'" in lines[0], lines
    assert not (tmp_path / "r").exists()


def test_without_ray_everything_else_works(tmp_path, monkeypatch, no_ray):
    """Without Ray: the API names the install command for ray=...; islands and compare run in-process."""
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ImportError, match=r"pip install 'crawlies\[distributed\]'"):
        crawlies.evolve("worm-2d", islands=2, ray=True, **SMALL)
    assert main(["evolve", "--creature", "worm-2d", "--islands", "2", "--population", "6", "--generations", "1",
                 "--seconds", "0.5", "--device", "cpu", "--out", "local", "--quiet"]) == 0
    assert (tmp_path / "local" / "best.json").exists()
    (tmp_path / "cmp.toml").write_text("[ga]\npopulation = 4\n")
    assert main(["compare", "--config", "cmp.toml", "--optimizers", "ga", "--creatures", "worm-2d", "--seeds", "0",
                 "--budget", "8", "--seconds", "0.2", "--checkpoints", "2", "--device", "cpu", "--no-video",
                 "--out", "cmp", "--quiet"]) == 0
    assert (tmp_path / "cmp" / "results.csv").exists()
