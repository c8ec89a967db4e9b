"""A run directory recovers from what kills, disks and careless hands do to it (issue 28, item 6).

With ``checkpoints/`` deleted a resume starts over and ends as the uninterrupted run; a damaged early line of
``trace.jsonl`` no longer rejects every (intact) checkpoint: the checkpoints' own copy of the trace, checked
against the same SHA-256, is used and ``trace.jsonl`` is written again from it; the temporary files of killed
writes are removed when a run opens its directory (only files of our own naming); and resuming a finished run
leaves ``best.json`` byte for byte as it was.
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

import pytest

import crawlies
from crawlies.creatures.format import temp_file_beside
from crawlies.runs import RunDirectory, read_log

SMALL = {"population": 6, "generations": 3, "seconds": 0.5, "device": "cpu"}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """An uninterrupted 5-generation run, and the same run stopped after 3 (both finished, never changed)."""
    base = tmp_path_factory.mktemp("recovery")
    crawlies.evolve("worm-2d", out=base / "whole", seed=7, **{**SMALL, "generations": 5})
    crawlies.evolve("worm-2d", out=base / "three", seed=7, **SMALL)
    return {"whole": base / "whole", "three": base / "three"}


def _copy(source: Path, tmp_path: Path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(source, out)
    return out


def _log_without_wall(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k != "wall_seconds"} for row in read_log(path)]


def _flip_a_digit(line: str) -> str:
    """``line`` with one digit of its ``rollouts`` changed: still valid JSON, silently wrong."""
    key = '"rollouts":'
    at = line.index(key) + len(key)
    return line[:at] + ("1" if line[at] != "1" else "2") + line[at + 1 :]


def test_resume_with_checkpoints_deleted_starts_over_and_ends_like_the_uninterrupted_run(runs, tmp_path, caplog):
    """checkpoints/ deleted: --resume said it starts over and then failed on a missing temp file; it now
    starts over and ends with best.json byte for byte and log.csv (but wall time) as the uninterrupted run."""
    out = _copy(runs["three"], tmp_path)
    shutil.rmtree(out / "checkpoints")
    with caplog.at_level(logging.WARNING, logger="crawlies.evolve"):
        result = crawlies.evolve(out=out, resume=True, generations=5)
    assert result.resumed_from is None and any("no checkpoint yet" in m for m in caplog.messages)
    assert (out / "best.json").read_bytes() == (runs["whole"] / "best.json").read_bytes()
    assert _log_without_wall(out / "log.csv") == _log_without_wall(runs["whole"] / "log.csv")
    assert [g for g, _ in RunDirectory(out).checkpoints()] == [3, 4, 5]


@pytest.mark.parametrize("line", [0, 1, 3])
def test_a_flipped_digit_in_trace_jsonl_resumes_from_the_newest_checkpoint_with_the_copy(runs, tmp_path, caplog,
                                                                                        line):
    """One flipped digit in a trace.jsonl line rejected every checkpoint (each counts the early lines); the
    newest checkpoint is now used with the copy in checkpoints/ (same SHA-256), nothing is skipped, a warning
    names both files, the run ends as the uninterrupted one and trace.jsonl is repaired."""
    out = _copy(runs["three"], tmp_path)
    trace = out / "trace.jsonl"
    lines = trace.read_text().splitlines(keepends=True)
    lines[line] = _flip_a_digit(lines[line])
    trace.write_text("".join(lines))
    with caplog.at_level(logging.WARNING, logger="crawlies.runs"):
        result = crawlies.evolve(out=out, resume=True, generations=5)
    assert result.resumed_from.name == "gen_0003.json" and result.skipped_checkpoints == ()
    assert any("trace.jsonl is corrupt" in m and "checkpoints/trace.jsonl" in m for m in caplog.messages)
    assert (out / "best.json").read_bytes() == (runs["whole"] / "best.json").read_bytes()
    assert _log_without_wall(out / "log.csv") == _log_without_wall(runs["whole"] / "log.csv")
    repaired = trace.read_bytes().splitlines(keepends=True)[:4]
    assert repaired == (runs["three"] / "trace.jsonl").read_bytes().splitlines(keepends=True)
    assert trace.read_bytes() == (out / "checkpoints" / "trace.jsonl").read_bytes()


def test_a_damaged_copy_alone_changes_nothing(runs, tmp_path):
    """The copy is only read where trace.jsonl does not match: damaging the copy alone skips no checkpoint."""
    out = _copy(runs["three"], tmp_path)
    copy = out / "checkpoints" / "trace.jsonl"
    copy.write_text(_flip_a_digit(copy.read_text()))
    result = crawlies.evolve(out=out, resume=True)
    assert result.resumed_from.name == "gen_0003.json" and result.skipped_checkpoints == ()
    assert copy.read_bytes() == (runs["three"] / "trace.jsonl").read_bytes()  # written again from the checkpoint


def test_trace_lines_are_appended_to_both_copies(runs):
    """A run keeps trace.jsonl and its copy in checkpoints/ identical, line for line."""
    for out in runs.values():
        assert (out / "trace.jsonl").read_bytes() == (out / "checkpoints" / "trace.jsonl").read_bytes()


def test_a_run_directory_without_the_copy_still_resumes(runs, tmp_path):
    """A run directory written before the copy existed resumes from trace.jsonl alone, as before."""
    out = _copy(runs["three"], tmp_path)
    (out / "checkpoints" / "trace.jsonl").unlink()
    result = crawlies.evolve(out=out, resume=True, generations=5)
    assert result.resumed_from.name == "gen_0003.json" and result.skipped_checkpoints == ()
    assert (out / "best.json").read_bytes() == (runs["whole"] / "best.json").read_bytes()


def test_stale_temp_files_of_killed_writes_are_removed_when_a_run_opens_its_directory(runs, tmp_path):
    """Killed writes left .<name>.<hex>.tmp files; resuming removes those (in the directory and checkpoints/)
    and nothing else, however similar its name."""
    out = _copy(runs["three"], tmp_path)
    stale = []
    for target in (out / "best.json", out / "log.csv", out / "checkpoints" / "gen_0004.json"):
        fd, tmp = temp_file_beside(target)  # exactly what a write killed before its rename leaves
        os.write(fd, b"half a file")
        os.close(fd)
        stale.append(tmp)
    kept = [out / ".notes.tmp", out / "x.0123456789ab.tmp", out / ".a.0123456789AB.tmp", out / ".a.0123.tmp",
            out / "notes.txt", out / "checkpoints" / ".mine.tmp"]
    for path in kept:
        path.write_text("keep")
    (out / ".dir.0123456789ab.tmp").mkdir()  # a directory of that name is not ours either
    crawlies.evolve(out=out, resume=True)
    assert not any(p.exists() for p in stale)
    assert all(p.read_text() == "keep" for p in kept) and (out / ".dir.0123456789ab.tmp").is_dir()


def test_a_new_run_also_clears_temp_files_left_in_its_directory(tmp_path):
    """A run killed before it wrote config.toml leaves a directory a new run may use: its stale temp files go."""
    out = tmp_path / "run"
    out.mkdir()
    fd, tmp = temp_file_beside(out / "config.toml")
    os.close(fd)
    crawlies.evolve("worm-2d", out=out, seed=1, **{**SMALL, "generations": 1})
    assert not tmp.exists() and (out / "config.toml").exists()


def test_resuming_a_finished_run_leaves_best_json_byte_identical(runs, tmp_path):
    """Resuming a finished run rewrote best.json with its metrics in another key order; the bytes now stay."""
    out = _copy(runs["three"], tmp_path)
    before = (out / "best.json").read_bytes()
    crawlies.evolve(out=out, resume=True)
    assert (out / "best.json").read_bytes() == before


def test_a_resumed_run_writes_the_uninterrupted_runs_best_json_byte_for_byte(runs, tmp_path):
    """Continued from generation 3 to 5, best.json is the uninterrupted 5-generation run's, byte for byte."""
    out = _copy(runs["three"], tmp_path)
    crawlies.evolve(out=out, resume=True, generations=5)
    assert (out / "best.json").read_bytes() == (runs["whole"] / "best.json").read_bytes()
