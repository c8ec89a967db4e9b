"""``crawlies.evolve`` / ``crawlies evolve``: it improves a walker, its run directory resumes exactly after a
kill, corrupt checkpoints fall back to the previous one, configs load strictly, and replay reproduces the
logged fitness bit for bit (CPU)."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import crawlies
from crawlies.cli import main
from crawlies.runs import build_config, read_config_file, read_log

SMALL = {"population": 10, "generations": 3, "seconds": 1.0, "device": "cpu"}


def _log_without_wall(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k != "wall_seconds"} for row in read_log(path)]


def _best(path: Path) -> dict:
    return json.loads((path / "best.json").read_text())


def test_evolve_improves_on_the_random_initial_population():
    """A short GA run on a 2D quadruped walks farther than the best individual of its random first generation."""
    result = crawlies.evolve("quadruped-2d", population=16, generations=6, seconds=2.0, seed=1, device="cpu")
    assert result.fitness > result.trace[0].best
    assert result.run_dir is None and result.files == {}
    assert len(result.trace) == 7 and result.rollouts == 16 + 6 * (16 - 2)
    body_length = crawlies.load_creature("quadruped-2d").body_length
    assert result.metrics["body_lengths"] == pytest.approx(result.metrics["distance"] / body_length)


def test_run_directory_files(tmp_path):
    """A run writes config.toml, log.csv (one row per generation), trace.jsonl (the same, every record
    whole), best.json and the last few checkpoints."""
    out = tmp_path / "run"
    result = crawlies.evolve("worm-2d", controller="cpg", out=out, seed=2, **SMALL)
    assert sorted(p.name for p in out.iterdir()) == ["best.json", "checkpoints", "config.toml", "log.csv",
                                                     "trace.jsonl"]
    lines = (out / "trace.jsonl").read_text().splitlines()
    assert [json.loads(line) for line in lines] == [r.to_dict() for r in result.trace]
    rows = read_log(out / "log.csv")
    assert list(rows[0]) == ["generation", "best", "median", "mean", "std", "rollouts", "wall_seconds",
                             "best_body_lengths"]
    assert [int(r["generation"]) for r in rows] == [0, 1, 2, 3]
    assert float(rows[-1]["best"]) == result.fitness
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["gen_0001.json", "gen_0002.json",
                                                                       "gen_0003.json", "trace.jsonl"]
    best = _best(out)
    assert best["fitness"] == result.fitness and best["controller"] == "cpg" and best["seed"] == 2
    assert best["genome"]["kind"] == "cpg" and len(best["genome_vector"]) == len(result.genome)
    assert best["creature"]["name"] == "worm-2d" and best["task"]["name"] == "walk"
    assert best["score"]["body_lengths"] == float(rows[-1]["best_body_lengths"])
    assert best["crawlies_version"] == crawlies.__version__


def test_config_toml_loads_back_to_the_same_configuration(tmp_path):
    """The run's config.toml, loaded with --config, resolves to the identical configuration."""
    out = tmp_path / "run"
    result = crawlies.evolve("worm-2d", controller="trees", task="jump", out=out, seed=4, **SMALL)
    again = build_config(read_config_file(out / "config.toml"), source="config.toml", base_dir=out)
    assert again == result.config
    crawlies.evolve(config=out / "config.toml", out=tmp_path / "rerun")
    assert _best(tmp_path / "rerun") == _best(out)


def test_the_run_defaults_are_the_genetic_algorithms(capsys):
    """An evolve run left at its defaults has the GA's default budget (GAlib's 250 generations), and the CLI's
    help says so."""
    from crawlies.optim.ga import GAConfig

    config = crawlies.check_config("worm-2d", device="cpu")
    assert (config.population, config.generations) == (GAConfig().population, GAConfig().generations) == (64, 250)
    assert config.optimizer_config == GAConfig()
    with pytest.raises(SystemExit):
        main(["evolve", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "individuals per generation (default 64)" in text
    assert "generations after the random initial one (default 250)" in text


def test_flags_override_the_config_file(tmp_path):
    """Arguments (CLI flags) override the config file, which overrides the defaults."""
    path = tmp_path / "exp.toml"
    path.write_text('creature = "worm-2d"\npopulation = 12\ngenerations = 1\nseconds = 0.5\ndevice = "cpu"\n'
                    '[ga]\nselection = "rank"\nelite_count = 1\n')
    result = crawlies.evolve(config=path, population=6)
    assert result.config.population == 6 and result.config.generations == 1
    assert result.config.optimizer_config.selection == "rank" and result.config.optimizer_config.population == 6
    assert result.rollouts == 6 + 5


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('creature = "worm-2d"\ncolour = "red"\n', r"unknown key\(s\) \['colour'\]; allowed: \['creature', 'task'"),
        ('creature = "worm-2d"\n[ga]\nmutation = 0.1\n', r"\[ga\]: unknown key\(s\) \['mutation'\]; allowed: .*'elite"),
        ('creature = "worm-2d"\n[ga]\npopulation = 9\n', r"population, generations are top-level keys"),
        ('creature = "worm-2d"\ncontroller = "cpg"\noptimizer = "grad"\n[grad]\nstarts = 4\n',
         r"\[grad\]: starts: set by the top-level population \(population, generations are top-level keys\)"),
        ('creature = "worm-2d"\noptimizer = "hybrid"\n[hybrid.ga]\ngenerations = 4\n',
         r"\[hybrid\]: ga.generations: set by the top-level generations"),
        ('creature = "worm-2d"\noptimizer = "hybrid"\n[hybrid.ga]\nselect = "rank"\n',
         r"\[hybrid\].ga: unknown key\(s\) \['select'\]"),
        ('creature = "worm-2d"\noptimizer = "cmaes"\n',
         r"optimizer 'cmaes' evolves cpg or gait controllers, got controller 'opcodes' "
         r"\(for 'opcodes': optimizer ga or hybrid\)"),
        ('creature = "worm-2d"\n[sim]\ndt = "fast"\n', r"\[sim\]: SimOptions.dt: expected a finite number"),
        ('creature = "worm-2d"\npopulation = 1\n', r"GAConfig.population: expected an integer >= 2, got 1"),
        ("creature = \n", r"invalid TOML"),
    ],
)
def test_bad_config_files_are_rejected_with_the_reason(tmp_path, text, message):
    """Unknown keys (listing the allowed ones), misplaced keys, bad values and bad TOML raise ValueError."""
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as info:
        crawlies.evolve(config=path)
    assert str(path) in str(info.value)


def test_existing_run_needs_resume_and_resume_keeps_the_config(tmp_path):
    """A directory holding a run is not overwritten; --resume refuses changes other than generations/device."""
    out = tmp_path / "run"
    crawlies.evolve("worm-2d", out=out, **SMALL)
    with pytest.raises(ValueError, match="already holds a run"):
        crawlies.evolve("worm-2d", out=out, **SMALL)
    with pytest.raises(ValueError, match="population: the run was started with 10, got 12"):
        crawlies.evolve(out=out, resume=True, population=12)
    with pytest.raises(ValueError, match="holds no run"):
        crawlies.evolve(out=tmp_path / "nothing", resume=True)


def test_resume_with_more_generations_continues_the_same_run(tmp_path):
    """Resuming a finished run with more generations equals running that many from the start."""
    a, b = tmp_path / "a", tmp_path / "b"
    crawlies.evolve("worm-2d", out=a, **{**SMALL, "generations": 5})
    crawlies.evolve("worm-2d", out=b, **SMALL)
    result = crawlies.evolve(out=b, resume=True, generations=5)
    assert result.resumed_from.name == "gen_0003.json"
    assert _best(a) == _best(b) and _log_without_wall(a / "log.csv") == _log_without_wall(b / "log.csv")


@pytest.mark.parametrize(("optimizer", "controller"), [
    ("cmaes", "cpg"), ("grad", "cpg"), ("nlopt:LN_BOBYQA", "cpg"), ("nlopt:LD_MMA", "cpg"), ("hybrid", "opcodes"),
    ("hybrid", "cpg"),
])
def test_every_optimizer_evolves_resumes_and_replays_exactly(tmp_path, optimizer, controller):
    """Each optimizer family runs behind ``evolve``'s --optimizer with the shared population and generations
    (the gradient optimizer's starts and iterations, the hybrid's GA): its config.toml loads back to the same
    configuration, a resumed run ends exactly as the uninterrupted one, and replay reproduces the fitness."""
    flags = {"population": 6, "seconds": 0.5, "device": "cpu", "seed": 3, "controller": controller,
             "optimizer": optimizer}
    whole, broken = tmp_path / "whole", tmp_path / "broken"
    result = crawlies.evolve("worm-2d", out=whole, generations=3, **flags)
    cfg = result.config
    assert cfg.optimizer == optimizer and cfg.planned_iterations() == len(result.trace) - 1
    assert read_config_file(whole / "config.toml")[optimizer].keys().isdisjoint({"population", "generations"})
    again = build_config(read_config_file(whole / "config.toml"), source="config.toml")
    assert again.digest() == cfg.digest() and again.optimizer_config == cfg.optimizer_config
    if optimizer == "grad":
        assert (cfg.optimizer_config.starts, cfg.optimizer_config.iterations) == (6, 3)
        assert result.rollouts > 6 * 4  # gradients (the backward passes count as rollouts), not only forward ones
    if optimizer == "hybrid":
        assert (cfg.optimizer_config.ga.population, cfg.optimizer_config.ga.generations) == (6, 3)
        assert len(result.trace) - 1 == 3 + cfg.optimizer_config.refine_steps  # one refinement, after generation 3
    assert result.fitness >= result.trace[0].best

    crawlies.evolve("worm-2d", out=broken, generations=1, **flags)
    resumed = crawlies.evolve(out=broken, resume=True, generations=3)
    assert resumed.resumed_from is not None
    assert _best(broken) == _best(whole) and _log_without_wall(broken / "log.csv") == _log_without_wall(
        whole / "log.csv")
    assert crawlies.replay(whole).fitness == result.fitness


def test_dry_run_prints_the_configuration_a_run_would_write_and_writes_nothing(tmp_path, monkeypatch, capsys):
    """``crawlies evolve --dry-run`` (``crawlies.check_config``) makes the run's checks, prints the config.toml
    the run writes, and leaves no file behind; bad input fails as the run would."""
    import tomllib

    monkeypatch.chdir(tmp_path)
    flags = ["--creature", "worm-2d", "--optimizer", "hybrid", "--population", "6", "--generations", "2",
             "--seconds", "0.5", "--device", "cpu"]
    assert main(["evolve", *flags, "--dry-run"]) == 0
    printed = capsys.readouterr().out
    assert list(tmp_path.iterdir()) == []
    assert main(["evolve", *flags, "--quiet", "--out", "run"]) == 0
    capsys.readouterr()
    assert printed == (tmp_path / "run" / "config.toml").read_text()
    assert tomllib.loads(printed)["hybrid"]["refine_steps"] == 6
    assert crawlies.check_config("worm-2d", optimizer="hybrid", population=6, generations=2, seconds=0.5,
                                 device="cpu").to_toml() == printed
    assert crawlies.check_config(out="run", resume=True, generations=4).generations == 4

    assert main(["evolve", *flags, "--out", "run", "--dry-run"]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert main(["evolve", "--creature", "worm-2d", "--optimizer", "grad", "--dry-run"]) == 2
    assert "optimizer 'grad' evolves cpg or gait controllers" in capsys.readouterr().err
    with pytest.raises(TypeError):
        crawlies.check_config("worm-2d", callbacks=())

    # a creature from a file (or a CreatureSpec) is stored in the run directory, and the dry run says so
    from crawlies.creatures.format import load_creature, save_creature

    save_creature(load_creature("worm-2d"), tmp_path / "mine.toml")
    file_flags = ["--creature", "mine.toml", *flags[2:], "--out", "mine"]
    assert main(["evolve", *file_flags, "--dry-run"]) == 0
    printed = capsys.readouterr().out
    assert 'creature = "creature.toml"' in printed and not (tmp_path / "mine").exists()
    assert main(["evolve", *file_flags, "--quiet"]) == 0
    assert printed == (tmp_path / "mine" / "config.toml").read_text()
    spec_cfg = crawlies.check_config(load_creature("worm-2d"), out="spec", optimizer="hybrid", population=6,
                                     generations=2, seconds=0.5, device="cpu")
    assert spec_cfg.creature == "creature.toml" and Path(spec_cfg.base_dir) == Path("spec")


def _run_config(tmp_path: Path, run_section: str, generations: int = 5) -> Path:
    path = tmp_path / "config.toml"
    path.write_text(f'creature = "worm-2d"\npopulation = 10\ngenerations = {generations}\nseconds = 1.0\n'
                    f'device = "cpu"\n[run]\n{run_section}\n')
    return path


def _checkpoint_names(out: Path) -> list[str]:
    return sorted(p.name for p in (out / "checkpoints").iterdir() if p.name.startswith("gen_"))


def test_checkpoint_every_writes_every_kth_generation_and_the_last(tmp_path):
    """[run] checkpoint_every = 2 over 5 generations: 0, 2, 4 and the last, 5; the newest 3 are kept."""
    out = tmp_path / "run"
    crawlies.evolve(config=_run_config(tmp_path, "checkpoint_every = 2"), out=out)
    assert _checkpoint_names(out) == ["gen_0002.json", "gen_0004.json", "gen_0005.json"]


def test_checkpoint_seconds_skips_checkpoints_and_resume_still_ends_exactly(tmp_path):
    """[run] checkpoint_seconds far longer than the run: only the first generation's checkpoint and the last's
    are written (not in config.toml when unset, so older runs' digests stand). A run killed after the first
    resumes from generation 0 and ends as the uninterrupted run does."""
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    config = _run_config(tmp_path, "checkpoint_seconds = 1e6")
    crawlies.evolve(config=config, out=whole)
    assert _checkpoint_names(whole) == ["gen_0000.json", "gen_0005.json"]
    assert "checkpoint_seconds = 1000000.0" in (whole / "config.toml").read_text()
    crawlies.evolve(config=config, out=killed)
    (killed / "checkpoints" / "gen_0005.json").unlink()  # as if killed before the last checkpoint
    result = crawlies.evolve(out=killed, resume=True)
    assert result.resumed_from.name == "gen_0000.json"
    assert _best(killed) == _best(whole) and _log_without_wall(killed / "log.csv") == _log_without_wall(
        whole / "log.csv")
    plain = tmp_path / "plain"
    crawlies.evolve(config=_run_config(tmp_path, "checkpoint_seconds = 0"), out=plain)
    assert _checkpoint_names(plain) == ["gen_0003.json", "gen_0004.json", "gen_0005.json"]
    crawlies.evolve("worm-2d", out=tmp_path / "default", **SMALL)
    assert "checkpoint_seconds" not in (tmp_path / "default" / "config.toml").read_text()


def test_write_behind_defers_writes_to_the_next_drain_and_keeps_their_order():
    """Deferred writes wait for drain() (the evaluator's hook), flush() or close(), and run in submission
    order; not deferred, each is done when submitted."""
    from crawlies.runs import WriteBehind

    done = []
    with WriteBehind(deferred=True) as writes:
        writes.submit(done.append, 0)
        writes.submit(done.append, 1)
        assert done == []
        writes.drain()
        assert done == [0, 1]
        writes.submit(done.append, 2)
        writes.flush()
        writes.submit(done.append, 3)
        writes.submit(done.append, 4)
    assert done == [0, 1, 2, 3, 4]  # closing writes the rest
    with WriteBehind(deferred=False) as writes:
        writes.submit(done.append, 4)
        assert done[-1] == 4


def test_write_behind_raises_a_failed_write_once_outside_drain_and_drops_the_writes_after_it():
    """A write failing in drain() is not raised there (drain runs inside the evaluator) but by the next submit,
    flush or close, once; nothing queued after it is written, so the directory keeps what it had."""
    import errno

    from crawlies.runs import WriteBehind

    done = []

    def write(i):
        if i == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        done.append(i)

    writes = WriteBehind(deferred=True)
    writes.submit(write, 0)
    writes.submit(write, 1)
    writes.submit(write, 2)
    writes.drain()  # 2 fails here, and is not raised
    assert done == [0, 1]
    with pytest.raises(OSError, match="No space left"):
        writes.submit(write, 3)
    writes.submit(write, 4)  # raised once already: dropped, not raised again
    writes.close()
    assert done == [0, 1]
    late = WriteBehind(deferred=True)  # a failure seen only at close is raised there
    late.submit(write, 2)
    with pytest.raises(OSError, match="No space left"):
        late.close()
    with pytest.raises(OSError, match="No space left"), WriteBehind(deferred=False) as now:
        now.submit(write, 2)  # not deferred: raised by the submit itself
    assert done == [0, 1]


def test_deferred_run_writes_lag_one_generation_and_end_as_synchronous_ones(tmp_path, monkeypatch):
    """With the writes deferred (as on a GPU; forced here on the CPU), generation g's log row is on disk once
    generation g + 1 has been evaluated, and the finished run directory equals a synchronous run's."""
    from crawlies import runs

    rows_seen = {}

    def seen(out):
        def callback(progress):
            rows_seen.setdefault(out.name, []).append(len(read_log(out / "log.csv")))
        return callback

    for behind in (True, False):
        monkeypatch.setattr(runs, "WRITE_BEHIND", behind)
        out = tmp_path / ("behind" if behind else "sync")
        crawlies.evolve("worm-2d", out=out, seed=4, callbacks=[seen(out)], **SMALL)
    assert rows_seen == {"behind": [0, 1, 2, 3], "sync": [1, 2, 3, 4]}
    assert _best(tmp_path / "behind") == _best(tmp_path / "sync")
    assert _log_without_wall(tmp_path / "behind" / "log.csv") == _log_without_wall(tmp_path / "sync" / "log.csv")
    assert _checkpoint_names(tmp_path / "behind") == _checkpoint_names(tmp_path / "sync")


def test_the_evaluator_runs_its_wait_hook_once_between_launch_and_wait(monkeypatch):
    """Evaluator.on_wait runs once per evaluate: before the wait for the rollouts when one thread evaluates,
    after them when the batch is sharded over threads (CPU)."""
    import numpy as np

    from crawlies.kernels import evaluate as ev
    from crawlies.kernels.tasks import Task
    from crawlies.optim.genomes import OpcodeProgram

    spec = crawlies.load_creature("worm-2d")
    rng = np.random.default_rng(0)
    programs = [OpcodeProgram.random(rng, spec.actuator_count, len(spec.claws)) for _ in range(16)]
    events = []
    sync = ev.wp.synchronize_device
    monkeypatch.setattr(ev.wp, "synchronize_device", lambda *a: (events.append("wait"), sync(*a)))
    for threads, expected in ((1, ["hook", "wait"]), (2, ["wait", "wait", "hook"])):
        evaluator = ev.Evaluator(spec, Task("walk"), seconds=0.01, device="cpu", threads=threads)
        evaluator.on_wait = lambda: events.append("hook")
        evaluator.evaluate(programs)
        assert events == expected, threads
        events.clear()
        evaluator.on_wait = None
        evaluator.evaluate(programs)
        assert "hook" not in events
        events.clear()
    # A small batch (one shard) that fails before its wait leaves no hook behind for the threads of the next.
    from crawlies.optim.genomes import Op

    evaluator = ev.Evaluator(spec, Task("walk"), seconds=0.01, device="cpu", threads=2)
    evaluator.on_wait = lambda: events.append("hook")
    with pytest.raises(ValueError, match="target"):
        evaluator.evaluate([OpcodeProgram((Op(1, 999, 0.5, 0.1), Op(0, 0, 0.5, 0.1)))])
    events.clear()
    evaluator.evaluate(programs)
    assert events == ["wait", "wait", "hook"]


def test_a_run_error_is_the_one_raised_even_when_a_queued_write_fails_after_it(tmp_path, monkeypatch):
    """Writes deferred (as on a GPU): a callback fails while generation 0's log row is still queued, and that
    write then fails too: the callback's error is raised (after the queued writes are done), not the write's."""
    from crawlies import runs
    from crawlies.runs import RunDirectory

    monkeypatch.setattr(runs, "WRITE_BEHIND", True)

    def full(self, record):
        raise OSError("disk full")

    def boom(progress):
        raise RuntimeError("callback failed")

    monkeypatch.setattr(RunDirectory, "append_log", full)
    with pytest.raises(RuntimeError, match="callback failed"):
        crawlies.evolve("worm-2d", out=tmp_path / "run", callbacks=[boom], **SMALL)
    assert not (tmp_path / "run" / "best.json").exists()  # queued after the failed write: dropped
    monkeypatch.undo()
    monkeypatch.setattr(runs, "WRITE_BEHIND", True)
    stop = crawlies.evolve("worm-2d", out=tmp_path / "ok", callbacks=[lambda p: p.record.iteration == 1], **SMALL)
    # Every write queued before the run stopped is on disk when evolve returns.
    assert stop.status.value == "stopped_by_callback"
    assert [r["generation"] for r in read_log(tmp_path / "ok" / "log.csv")] == ["0", "1"]
    assert _checkpoint_names(tmp_path / "ok") == ["gen_0000.json", "gen_0001.json"]


@pytest.mark.parametrize("islands", [False, True], ids=["ga", "islands"])
def test_run_checkpoints_count_the_trace_instead_of_holding_it(tmp_path, islands):
    """Every checkpoint a run writes (format 2) is the canonical encoding of its payload, which holds the
    number of trace.jsonl lines so far and their SHA-256 instead of the trace; read back, it has the whole
    trace up to its generation."""
    import hashlib

    from crawlies.runs import RunDirectory, canonical_json

    extra = {"islands": 2, "migration_interval": 2, "migrants": 1} if islands else {}
    out = tmp_path / "run"
    crawlies.evolve("worm-2d", out=out, seed=5, **{**SMALL, "generations": 4}, **extra)
    rundir = RunDirectory(out)
    lines = (out / "trace.jsonl").read_bytes().splitlines(keepends=True)
    assert len(lines) == 5
    for generation, path in rundir.checkpoints():
        payload = json.loads(path.read_text())["payload"]
        canonical = canonical_json(payload)
        head = json.dumps({"format_version": 2, "kind": "crawlies-checkpoint",
                           "sha256": hashlib.sha256(canonical.encode()).hexdigest()})
        assert path.read_text() == f'{head[:-1]}, "payload": {canonical}}}\n'
        run = payload["run"]
        assert "trace" not in run and run["trace_count"] == generation + 1
        assert run["trace_sha256"] == hashlib.sha256(b"".join(lines[: generation + 1])).hexdigest()
        trace = rundir.read_checkpoint(path)["run"]["trace"]
        assert [r["iteration"] for r in trace] == list(range(generation + 1))
        assert trace == [json.loads(line) for line in lines[: generation + 1]]


def test_a_checkpoint_is_written_only_after_the_trace_lines_it_counts_are_durable(tmp_path, monkeypatch):
    """save_checkpoint fsyncs trace.jsonl (appended without fsync) before it writes the checkpoint file."""
    import crawlies.runs as runs

    events: list[str] = []
    sync, write = runs.RunDirectory._sync_trace, runs.atomic_write_text

    def synced(self):
        events.append(f"fsync trace.jsonl ({len(self.trace_path.read_text().splitlines())} lines)")
        sync(self)

    def written(path, text):
        events.append(f"write {Path(path).name}")
        return write(path, text)

    monkeypatch.setattr(runs.RunDirectory, "_sync_trace", synced)
    monkeypatch.setattr(runs, "atomic_write_text", written)
    crawlies.evolve("worm-2d", out=tmp_path / "run", **{**SMALL, "generations": 1})
    checkpoints = [e for e in events if "gen_" in e or "fsync" in e]
    assert checkpoints == ["fsync trace.jsonl (1 lines)", "write gen_0000.json",
                           "fsync trace.jsonl (2 lines)", "write gen_0001.json"]


def test_a_version_1_checkpoint_resumes_and_the_run_goes_on_in_version_2(tmp_path):
    """A run directory from before format 2 (the trace inside each checkpoint, no trace.jsonl) resumes and
    ends as the uninterrupted run; its trace.jsonl is written from the checkpoint's trace."""
    from crawlies.runs import RunDirectory, checkpoint_text

    full, old = tmp_path / "full", tmp_path / "old"
    crawlies.evolve("worm-2d", out=full, **{**SMALL, "generations": 5})
    crawlies.evolve("worm-2d", out=old, **SMALL)
    rundir = RunDirectory(old)
    for _, path in rundir.checkpoints():  # rewrite every checkpoint as a version-1 writer would have
        payload = rundir.read_checkpoint(path)  # its run with the trace, read from trace.jsonl
        path.write_text(checkpoint_text(payload, format_version=1))
        assert '"trace_count"' not in path.read_text() and '"trace":[' in path.read_text()
    (old / "trace.jsonl").unlink()
    result = crawlies.evolve(out=old, resume=True, generations=5)
    assert result.resumed_from.name == "gen_0003.json" and result.skipped_checkpoints == ()
    assert _best(old) == _best(full) and _log_without_wall(old / "log.csv") == _log_without_wall(full / "log.csv")
    assert [json.loads(line)["iteration"] for line in (old / "trace.jsonl").read_text().splitlines()] == list(range(6))
    assert json.loads((old / "checkpoints" / "gen_0005.json").read_text())["format_version"] == 2


@pytest.mark.parametrize("damage", ["altered", "truncated", "missing"])
def test_a_damaged_trace_falls_back_to_the_checkpoints_it_still_matches(tmp_path, caplog, damage):
    """trace.jsonl and its copy in checkpoints/ altered in their last line, or cut to two lines: the
    checkpoints that count the damaged lines are skipped, naming trace.jsonl, and the run resumes from an
    older one and ends the same; with both gone no checkpoint is usable, and the error names trace.jsonl."""
    out = tmp_path / "run"
    crawlies.evolve("worm-2d", out=out, **SMALL)
    expected_best, expected_log = _best(out), _log_without_wall(out / "log.csv")
    trace = out / "trace.jsonl"
    lines = trace.read_text().splitlines(keepends=True)
    for copy in (trace, out / "checkpoints" / "trace.jsonl"):
        if damage == "missing":
            copy.unlink()
        elif damage == "altered":
            copy.write_text("".join(lines[:-1]) + lines[-1].replace('"iteration":3', '"iteration":4'))
        else:
            copy.write_text("".join(lines[:2]) + lines[2][:10])
    if damage == "missing":
        with pytest.raises(ValueError, match="no usable checkpoint") as info:
            crawlies.evolve(out=out, resume=True)
        assert str(info.value).count("trace.jsonl is unreadable") == 3
        return
    with caplog.at_level(logging.WARNING, logger="crawlies.evolve"):
        result = crawlies.evolve(out=out, resume=True)
    want = {"altered": ("gen_0002.json", ["gen_0003.json"], "corrupt"),
            "truncated": ("gen_0001.json", ["gen_0003.json", "gen_0002.json"], "truncated")}[damage]
    assert result.resumed_from.name == want[0]
    assert [p.name for p, _ in result.skipped_checkpoints] == want[1]
    assert any("trace.jsonl" in m and want[2] in m for m in caplog.messages)
    assert _best(out) == expected_best and _log_without_wall(out / "log.csv") == expected_log
    assert [json.loads(line)["iteration"] for line in trace.read_text().splitlines()] == [0, 1, 2, 3]


@pytest.mark.parametrize("value", ["-1", "nan", "inf", "true", '"10"'])
def test_bad_checkpoint_seconds_is_a_one_line_error(tmp_path, value):
    with pytest.raises(ValueError, match=r"\[run\]: RunOptions.checkpoint_seconds: expected a number of seconds"):
        crawlies.evolve(config=_run_config(tmp_path, f"checkpoint_seconds = {value}"), out=tmp_path / "run")


def test_creature_spec_argument_is_stored_in_the_run(tmp_path):
    """A creature given as a spec is saved as creature.toml so the run resumes and replays from its files."""
    from crawlies.creatures.format import load_creature

    spec = load_creature("worm-2d")
    out = tmp_path / "run"
    crawlies.evolve(spec, out=out, **SMALL)
    assert (out / "creature.toml").exists() and 'creature = "creature.toml"' in (out / "config.toml").read_text()
    assert crawlies.evolve(out=out, resume=True).resumed_from.name == "gen_0003.json"


def _corrupt(path: Path, how: str) -> None:
    if how == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    else:  # valid JSON, altered content
        body = json.loads(path.read_text())
        body["payload"]["run"]["rollouts"] += 1
        path.write_text(json.dumps(body))


@pytest.mark.parametrize("how", ["truncated", "altered"])
def test_corrupt_latest_checkpoint_falls_back_to_the_previous(tmp_path, caplog, how):
    """A corrupt newest checkpoint is named in a warning, the previous one is used, and the run ends the same."""
    out = tmp_path / "run"
    crawlies.evolve("worm-2d", out=out, **SMALL)
    expected_best, expected_log = _best(out), _log_without_wall(out / "log.csv")
    latest = out / "checkpoints" / "gen_0003.json"
    _corrupt(latest, how)
    with caplog.at_level(logging.WARNING, logger="crawlies.evolve"):
        result = crawlies.evolve(out=out, resume=True)
    assert result.resumed_from.name == "gen_0002.json"
    assert [p.name for p, _ in result.skipped_checkpoints] == ["gen_0003.json"]
    reason = "unreadable" if how == "truncated" else "corrupt"
    assert any(str(latest) in m and reason in m and "gen_0002.json" in m for m in caplog.messages)
    assert _best(out) == expected_best and _log_without_wall(out / "log.csv") == expected_log


def test_no_usable_checkpoint_is_an_error_naming_them(tmp_path):
    """When every checkpoint is corrupt, resuming fails with a message naming each file."""
    out = tmp_path / "run"
    crawlies.evolve("worm-2d", out=out, **SMALL)
    for p in (out / "checkpoints").iterdir():
        _corrupt(p, "truncated")
    with pytest.raises(ValueError, match="no usable checkpoint") as info:
        crawlies.evolve(out=out, resume=True)
    for name in ("gen_0001.json", "gen_0002.json", "gen_0003.json"):
        assert name in str(info.value)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "crawlies", *args]


def test_kill_and_resume_ends_exactly_like_an_uninterrupted_run(tmp_path):
    """SIGKILL after the first checkpoint, then --resume: best.json and log.csv (but wall time) equal an
    uninterrupted run's."""
    flags = ["--creature", "quadruped-2d", "--population", "24", "--generations", "25", "--seconds", "2",
             "--seed", "3", "--device", "cpu", "--quiet"]
    killed = tmp_path / "killed"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(_cli("evolve", *flags, "--out", str(killed)), env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    first = killed / "checkpoints" / "gen_0001.json"
    deadline = time.monotonic() + 120
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()
    assert not (killed / "checkpoints" / "gen_0025.json").exists()

    whole = tmp_path / "whole"
    crawlies.evolve("quadruped-2d", population=24, generations=25, seconds=2.0, seed=3, device="cpu", out=whole)

    done = subprocess.run(_cli("evolve", "--resume", "--out", str(killed), "--quiet"), capture_output=True,
                          text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "resumed from" in done.stdout
    assert _best(killed) == _best(whole)
    assert _log_without_wall(killed / "log.csv") == _log_without_wall(whole / "log.csv")
    assert len(read_log(whole / "log.csv")) == 26


def test_replay_reproduces_the_logged_fitness_exactly(tmp_path, capsys):
    """replay(best.json) re-simulates to the logged fitness bit for bit; the CLI prints it and saves a trajectory."""
    out = tmp_path / "run"
    crawlies.evolve("quadruped-2d", controller="trees", out=out, seed=5, **SMALL)
    logged = _best(out)["fitness"]
    result = crawlies.replay(out / "best.json")
    assert result.fitness == logged and result.matches
    assert crawlies.replay(out).fitness == logged  # the run directory works too
    traj_path = tmp_path / "traj.npz"
    capsys.readouterr()
    assert main(["replay", str(out / "best.json"), "--out", str(traj_path)]) == 0
    printed = capsys.readouterr().out
    assert repr(logged) in printed and "matches the logged fitness" in printed
    from crawlies.creatures.trajectory import Trajectory

    traj = Trajectory.load(traj_path)
    assert traj.creature.name == "quadruped-2d" and traj.frame_count == 101


def test_a_robust_run_says_so_resumes_to_the_same_end_and_replays_its_median_exactly(tmp_path, capsys):
    """``--robust K``: the task table holds it (config.toml, best.json), the start and summary lines name it,
    a resumed run ends as the uninterrupted one, and replay reproduces the logged median fitness."""
    args = ["evolve", "--creature", "worm-2d", "--robust", "2", "--robust-sigma", "0.01", "--population", "6",
            "--seconds", "0.5", "--device", "cpu"]
    whole, part = tmp_path / "whole", tmp_path / "part"
    assert main([*args, "--generations", "3", "--out", str(whole)]) == 0
    captured = capsys.readouterr()
    assert "worm-2d / walk (median of 3 nudged by 0.01) / opcodes (ga)" in captured.err
    assert "worm-2d / walk (median of 3 nudged by 0.01) / opcodes: best fitness" in captured.out
    assert "the genome itself:" in captured.out
    cfg = build_config(read_config_file(whole / "config.toml"), source="config.toml", base_dir=whole)
    assert (cfg.task.robust_copies, cfg.task.robust_sigma) == (2, 0.01)
    assert main([*args, "--generations", "1", "--out", str(part), "--quiet"]) == 0
    assert main(["evolve", "--resume", "--out", str(part), "--generations", "3", "--quiet"]) == 0
    assert _best(part) == _best(whole)
    assert _log_without_wall(part / "log.csv") == _log_without_wall(whole / "log.csv")
    best = _best(whole)
    assert best["task"]["robust_copies"] == 2
    result = crawlies.replay(whole)
    assert result.matches and result.fitness == best["fitness"]


def test_replay_that_does_not_reproduce_exits_1_unless_the_file_names_other_versions(tmp_path, capsys):
    """best.json records the crawlies and Warp versions. A CPU replay that misses the logged fitness with the
    same versions exits 1 and says the run does not reproduce; with other versions recorded it names them
    and exits 0 (the last bits may differ there)."""
    import numpy as np
    import warp as wp

    out = tmp_path / "run"
    crawlies.evolve("worm-2d", out=out, seed=2, **SMALL)
    doc = _best(out)
    assert doc["crawlies_version"] == crawlies.__version__ and doc["warp_version"] == wp.__version__
    assert doc["numpy_version"] == np.__version__  # the gait tasks' SVD differs in the last bits between releases
    assert crawlies.replay(out).version_drift == ()
    doc["fitness"] += 1e-9  # as if it had been computed otherwise
    (out / "best.json").write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["replay", str(out)]) == 1
    assert "this run does not reproduce here" in capsys.readouterr().out
    doc["warp_version"] = "0.9.0"
    (out / "best.json").write_text(json.dumps(doc))
    assert crawlies.replay(out).version_drift == (f"warp 0.9.0 (here {wp.__version__})",)
    assert main(["replay", str(out)]) == 0
    assert f"written with warp 0.9.0 (here {wp.__version__}), so it need not be exact" in capsys.readouterr().out
    doc["warp_version"] = wp.__version__
    doc["numpy_version"] = "2.5.2" if np.__version__ != "2.5.2" else "2.4.6"
    (out / "best.json").write_text(json.dumps(doc))
    assert crawlies.replay(out).version_drift == (f"numpy {doc['numpy_version']} (here {np.__version__})",)
    del doc["warp_version"], doc["crawlies_version"], doc["numpy_version"]  # files from before versions were recorded
    (out / "best.json").write_text(json.dumps(doc))
    assert crawlies.replay(out).version_drift == () and main(["replay", str(out)]) == 1


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["evolve", "--creature", "no-such-beast"], "no-such-beast"),
        (["evolve", "--creature", "worm-2d", "--task", "fly"], "task: expected one of"),
        (["evolve", "--creature", "worm-2d", "--controller", "brain"], "controller: expected one of"),
        (["evolve", "--creature", "worm-2d", "--optimizer", "annealing"], "optimizer: expected one of"),
        (["evolve", "--creature", "worm-2d", "--optimizer", "nlopt:LN_SBPLX", "--controller", "trees"],
         "optimizer 'nlopt:LN_SBPLX' evolves cpg or gait controllers, got controller 'trees' "
         "(for 'trees': optimizer ga)"),
        (["evolve", "--creature", "worm-2d", "--population", "1"], "population: expected an integer >= 2"),
        (["evolve", "--creature", "worm-2d", "--population", "many"], "invalid int value: 'many'"),
        (["evolve", "--creature", "worm-2d", "--device", "tpu"], "device: expected one of"),
        (["evolve", "--creature", "worm-2d", "--seconds", "-1"], "seconds: expected a positive duration"),
        # more steps than the kernels' 32-bit step counter holds (it wrapped round to a run of ~0 m before)
        (["evolve", "--creature", "worm-2d", "--seconds", "1e9"], "expected at most 2,147,483,647 steps"),
        (["evolve", "--creature", "worm-2d", "--seconds", "1e-5"], "less than half a step"),
        (["evolve", "--resume"], "--resume: expected --out"),
        (["evolve", "--creature", "worm-2d", "--config", "missing.toml"], "missing.toml"),
        (["replay", "nowhere/best.json"], "nowhere"),
    ],
)
def test_bad_cli_input_gives_a_one_line_error(tmp_path, monkeypatch, capsys, args, needle):
    """Bad flags and values end with one error line on stderr and a non-zero exit code, never a traceback."""
    monkeypatch.chdir(tmp_path)
    try:
        code = main(args)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert code != 0
    assert len(lines) == 1 and "error" in lines[0] and needle in lines[0], err
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").rglob("best.json"))


def test_bad_config_key_on_the_command_line_is_one_line_without_traceback(tmp_path):
    """End to end, an unknown config key exits non-zero with one error line and no traceback."""
    bad = tmp_path / "bad.toml"
    bad.write_text('creature = "worm-2d"\n[ga]\nfoo = 1\n')
    done = subprocess.run(_cli("evolve", "--config", str(bad), "--out", str(tmp_path / "r")), capture_output=True,
                          text=True, timeout=120)
    lines = [line for line in done.stderr.splitlines() if line.strip() and not line.startswith("Warp")]
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert len(lines) == 1 and "[ga]: unknown key(s) ['foo']" in lines[0]


def test_cli_evolve_shows_progress_and_names_the_files(tmp_path, capsys):
    """The CLI says what it starts before generation 0 (which can take a while: it compiles the kernels),
    prints per-generation progress (best, median, evals/s) on stderr and a summary naming the files; a
    resumed run's start line names the generation it continues at."""
    out = tmp_path / "run"
    code = main(["evolve", "--creature", "worm-2d", "--population", "8", "--generations", "2", "--seconds", "0.5",
                 "--device", "cpu", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0
    err = [line for line in captured.err.splitlines() if not line.startswith("Warp")]
    assert err[0] == (f"crawlies: evolving worm-2d / walk / opcodes (ga): 8 individuals x 2 generations of 0.5 s "
                      f"on cpu into {out}")
    progress = [line for line in err if line.startswith("gen ")]
    assert err[1:] == progress
    assert len(progress) == 3 and "best" in progress[-1] and "median" in progress[-1] and "evals/s" in progress[-1]
    for name in ("config.toml", "log.csv", "best.json", "gen_0002.json"):
        assert name in captured.out

    assert main(["evolve", "--resume", "--out", str(out), "--generations", "4"]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if not line.startswith("Warp")]
    assert err[0] == (f"crawlies: resuming worm-2d / walk / opcodes (ga) at generation 3: 8 individuals x 4 "
                      f"generations of 0.5 s on cpu into {out}")
    assert [line.split("/")[0] for line in err[1:]] == ["gen    3", "gen    4"]
    assert main(["evolve", "--resume", "--out", str(out), "--generations", "5", "--quiet"]) == 0
    assert [line for line in capsys.readouterr().err.splitlines() if not line.startswith("Warp")] == []


@pytest.mark.parametrize("behind", [False, True], ids=["sync-writes", "writes-behind"])
def test_a_full_disk_mid_run_is_one_line_and_the_run_resumes_to_the_uninterrupted_result(tmp_path, capsys,
                                                                                         monkeypatch, behind):
    """The disk fills up while generation 3's checkpoint is written: one line naming the error and the resume
    command, exit code 1; --resume then ends exactly like an uninterrupted run (best.json, log.csv). The same
    when the writes are done behind the run, on a thread (as on a GPU)."""
    import errno

    from crawlies import runs
    from crawlies.runs import RunDirectory

    monkeypatch.setattr(runs, "WRITE_BEHIND", behind)

    flags = ["--creature", "worm-2d", "--population", "10", "--generations", "5", "--seconds", "0.5", "--seed",
             "2", "--device", "cpu", "--quiet"]
    save = RunDirectory.save_checkpoint

    def full_at_3(self, generation, payload, *, keep, **kwargs):
        if generation == 3:
            raise OSError(errno.ENOSPC, "No space left on device", str(self.checkpoint_path(generation)))
        return save(self, generation, payload, keep=keep, **kwargs)

    broken = tmp_path / "broken"
    monkeypatch.setattr(RunDirectory, "save_checkpoint", full_at_3)
    assert main(["evolve", *flags, "--out", str(broken)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0], err
    assert err[0].endswith(f"continue with: crawlies evolve --resume --out {broken}")
    monkeypatch.setattr(RunDirectory, "save_checkpoint", save)

    assert main(["evolve", "--resume", "--out", str(broken), "--quiet"]) == 0
    whole = tmp_path / "whole"
    assert main(["evolve", *flags, "--out", str(whole)]) == 0
    assert _best(broken) == _best(whole)
    assert _log_without_wall(broken / "log.csv") == _log_without_wall(whole / "log.csv")


def test_a_disk_error_before_the_first_checkpoint_is_a_plain_one_line_error(tmp_path, capsys, monkeypatch):
    """With no checkpoint to resume from, a disk error is reported as it is (exit code 1), with no resume hint."""
    import errno

    from crawlies.runs import RunDirectory

    def full(self, generation, payload, *, keep, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(RunDirectory, "save_checkpoint", full)
    code = main(["evolve", "--creature", "worm-2d", "--population", "4", "--generations", "2", "--seconds", "0.1",
                 "--device", "cpu", "--quiet", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip()
    assert code == 1 and err == "crawlies: error: [Errno 30] Read-only file system", err


def test_replay_perturb_scores_nudged_copies_and_sigma_zero_reproduces_the_logged_fitness(tmp_path, capsys):
    """replay(perturb=N) scores N nudged copies in one batch, seeded (the same numbers twice); with sigma 0
    every copy reproduces the logged fitness exactly; the CLI prints the robustness line; bad values are errors."""
    out = tmp_path / "run"
    crawlies.evolve("worm-2d", out=out, seed=1, **SMALL)
    logged = _best(out)["fitness"]
    exact = crawlies.replay(out, perturb=4, sigma=0.0)
    assert list(exact.perturbed.fitness) == [logged] * 4
    nudged = crawlies.replay(out, perturb=6, sigma=1e-3)
    assert nudged.fitness == logged and len(nudged.perturbed.fitness) == 6 and nudged.sigma == 1e-3
    assert list(crawlies.replay(out, perturb=6, sigma=1e-3).perturbed.fitness) == list(nudged.perturbed.fitness)
    assert len(set(nudged.perturbed.fitness.tolist())) > 1  # 1e-3 moves a worm
    capsys.readouterr()
    assert main(["replay", str(out), "--perturb", "5"]) == 0
    printed = capsys.readouterr().out
    assert "robustness: 5 copies nudged by 1e-06 (relative): fitness median" in printed
    for args in (["--perturb", "-1"], ["--sigma", "-1"], ["--sigma", "nan"]):
        assert main(["replay", str(out), *args]) == 2
    assert "expected" in capsys.readouterr().err


def test_an_unstable_creature_is_warned_about_before_and_after_its_first_generation(tmp_path, caplog):
    """A creature the time step cannot integrate (one bone 10^9 times too stiff) still runs, flagged: a warning
    names the bone before the run, and another says every rollout of the first generation failed."""
    from dataclasses import replace

    from crawlies.creatures.format import load_creature

    spec = load_creature("worm-2d")
    stiff = replace(spec, bones=(replace(spec.bones[0], stiffness=1e12), *spec.bones[1:]))
    with caplog.at_level(logging.WARNING, logger="crawlies.evolve"):
        result = crawlies.evolve(stiff, population=4, generations=1, seconds=0.05, device="cpu")
    assert result.metrics["failed"]
    assert any("bone 0 (nodes 0-1)" in m and "blow up" in m for m in caplog.messages), caplog.messages
    assert any("every rollout of the first generation failed" in m for m in caplog.messages), caplog.messages
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="crawlies.evolve"):
        crawlies.evolve(spec, population=4, generations=1, seconds=0.05, device="cpu")
    assert not caplog.messages  # the built-in worm: neither warning


def test_the_summary_names_a_file_creature_by_its_own_name(tmp_path, capsys, monkeypatch):
    """A creature from a file is stored in the run as creature.toml; the final summary still names it."""
    from dataclasses import replace

    from crawlies.creatures.format import load_creature, save_creature

    path = save_creature(replace(load_creature("worm-2d"), name="my-worm"), tmp_path / "mine.toml")
    monkeypatch.chdir(tmp_path)
    code = main(["evolve", "--creature", str(path), "--population", "4", "--generations", "1", "--seconds", "0.05",
                 "--device", "cpu", "--out", str(tmp_path / "run")])
    out = capsys.readouterr().out
    assert code == 0 and 'creature = "creature.toml"' in (tmp_path / "run" / "config.toml").read_text()
    assert any(line.startswith("my-worm / walk / opcodes: best fitness") for line in out.splitlines()), out
    assert " after 1 generation, 6 rollouts, " in out, out


@pytest.mark.parametrize("controller", ["opcodes", "trees", "cpg"])
def test_a_gpu_run_repeats_itself(tmp_path, cuda_device, controller):
    """The same seed on the GPU twice gives the same log and best genome, generation for generation. The
    population of 13 leaves blocks of the tiled kernel partly empty, where tree runs used to race."""
    runs = [crawlies.evolve("quadruped-3d", controller=controller, population=13, generations=3, seconds=0.5,
                            seed=4, device=cuda_device, out=tmp_path / f"run{k}") for k in range(2)]
    logs = [read_log(r.run_dir / "log.csv") for r in runs]
    keys = ("best", "median", "mean", "std")
    assert [[row[k] for k in keys] for row in logs[0]] == [[row[k] for k in keys] for row in logs[1]]
    assert runs[0].fitness == runs[1].fitness
    assert json.loads((runs[0].run_dir / "best.json").read_text())["genome"] == json.loads(
        (runs[1].run_dir / "best.json").read_text())["genome"]


@pytest.mark.parametrize("flags", [["--loop-weight", "40"], ["--robust", "2", "--robust-sigma", "0.01"]])
def test_task_options_in_the_task_string_and_from_flags_both_apply(flags, capsys):
    """``--task natural-walk:jitter_weight=10`` with ``--loop-weight`` or ``--robust`` keeps the string's options and
    the flags' (the flags used to rename the task to the whole string, an unknown task)."""
    import tomllib

    argv = ["evolve", "--creature", "quadruped-3d", "--controller", "gait", "--task",
            "natural-walk:jitter_weight=10:loop_weight=5", *flags, "--dry-run"]
    assert main(argv) == 0
    task = tomllib.loads(capsys.readouterr().out)["task"]
    assert task["name"] == "natural-walk" and task["gait"]["jitter_weight"] == 10.0
    if flags[0] == "--loop-weight":
        assert task["loop_weight"] == 40.0  # the flag wins over the string
    else:
        assert task["robust_copies"] == 2 and task["robust_sigma"] == 0.01 and task["loop_weight"] == 5.0


def test_every_committed_runs_config_round_trips_so_old_runs_resume():
    """Each committed benchmark run's config.toml, read and written again by today's code, is the same bytes: its
    digest is what its checkpoints hold, so a run written before a config field existed (contact feedback, the
    jitter term) still resumes."""
    from pathlib import Path

    from crawlies.run_config import build_config, read_config_file

    files = sorted((Path(__file__).resolve().parents[1] / "benchmarks").rglob("runs/*/config.toml"))
    assert len(files) > 100
    for path in files:
        config = build_config(read_config_file(path), source=str(path), base_dir=path.parent)
        assert config.to_toml() == path.read_text(), path


def test_sections_set_config_fields_for_a_new_run_and_must_match_on_resume(tmp_path):
    """evolve(sections=...) sets fields of the optimizer's and the controller's tables over the defaults and
    the resolved config records them; a field at its legacy value is left out (old configs' digests stay); on
    resume the same sections pass and different ones are one named error; an unknown table is refused."""
    import tomllib

    from crawlies.evolve import check_config, evolve

    sections = {"cmaes": {"stagnation": 30, "stagnation_tolerance": 0.05}, "gait": {"stance_warp": True}}
    cfg = check_config("quadruped-3d", controller="gait", optimizer="cmaes", sections=sections)
    table = tomllib.loads(cfg.to_toml())
    assert table["cmaes"]["stagnation"] == 30 and table["cmaes"]["stagnation_tolerance"] == 0.05
    assert table["gait"]["stance_warp"] is True
    legacy = tomllib.loads(check_config("quadruped-3d", controller="gait", optimizer="cmaes").to_toml())
    assert "stagnation" not in legacy["cmaes"] and "stance_warp" not in legacy["gait"]
    out = tmp_path / "run"
    evolve("quadruped-3d", controller="gait", optimizer="cmaes", sections=sections, population=4, generations=0,
           seconds=0.05, device="cpu", out=out)
    assert evolve(out=out, resume=True, sections=sections, generations=1, device="cpu").trace[-1].iteration == 1
    with pytest.raises(ValueError, match=r"\[cmaes\] stagnation: the run was started with 30, got 10"):
        evolve(out=out, resume=True, sections={"cmaes": {"stagnation": 10}}, device="cpu")
    with pytest.raises(ValueError, match=r"sections: \[ga\] is not a section of this run"):
        evolve(out=out, resume=True, sections={"ga": {"generations": 10}}, device="cpu")
    with pytest.raises(ValueError, match="sections: expected tables"):
        check_config("quadruped-3d", sections={"sim": {"dt": 1.0}})
