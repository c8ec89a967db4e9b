"""Files read as data never hang, exhaust memory or end in a traceback (issue 28, items 3 and 4).

Every creature, config, ``best.json``, checkpoint and trace file is read through
:mod:`crawlies.creatures.textfile`: only a regular file (``/dev/zero`` and FIFOs are refused before they are
opened), at most a byte limit, UTF-8 text (a binary or UTF-16 file is named as not UTF-8), nested at most
``LIMITS.nesting_depth`` levels, and no control character or lone surrogate in any string. Each problem is
one line naming the file (and the limit).
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

import crawlies
from crawlies.cli import main
from crawlies.creatures import textfile
from crawlies.creatures.format import creature_file_text, load_creature, save_creature
from crawlies.creatures.limits import LIMITS
from crawlies.creatures.spec import CreatureFormatError
from crawlies.creatures.textfile import (
    DataFileError,
    load_json_file,
    load_npz_arrays,
    load_toml_file,
    read_data_bytes,
)
from crawlies.runs import read_config_file

SMALL = {"population": 6, "generations": 3, "seconds": 0.5, "device": "cpu"}
DEEP = 1000  # the case: 1,000 levels in about 2 KB
HANG = pytest.mark.timeout(60)  # a read that blocks or never ends fails here instead of hanging the suite


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """A finished 3-generation run directory, copied by the tests that change it."""
    out = tmp_path_factory.mktemp("security") / "run"
    crawlies.evolve("worm-2d", out=out, seed=4, **SMALL)
    return out


def _copy_run(finished_run: Path, tmp_path: Path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    return out


def _worm_toml() -> str:
    return creature_file_text(load_creature("worm-2d"), ".toml")


def _one_line(exc: BaseException, *needles: str) -> None:
    text = str(exc)
    assert "\n" not in text and "Traceback" not in text, text
    for needle in needles:
        assert needle in text, (needle, text)
    text.encode("utf-8")  # printable as it is


# -- not a regular file ---------------------------------------------------------------------------------------
@HANG
def test_dev_zero_as_a_config_is_refused_before_it_is_read():
    """--config /dev/zero read forever: it is refused at once as a character device, naming the path."""
    with pytest.raises(ValueError) as info:
        crawlies.evolve(config="/dev/zero", out=None, **SMALL)
    _one_line(info.value, "/dev/zero", "regular file", "character device")


@HANG
@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_a_fifo_named_like_a_creature_file_does_not_block_validate(tmp_path, capsys, suffix):
    """A FIFO named x.toml blocked `crawlies creatures validate`; it is now one line and exit code 2 (a user error)."""
    fifo = tmp_path / f"x{suffix}"
    os.mkfifo(fifo)
    assert main(["creatures", "validate", str(fifo)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(fifo) in err[0] and "FIFO" in err[0], err


@HANG
def test_a_fifo_or_directory_is_refused_by_every_reader(tmp_path):
    """The shared reader refuses a FIFO and a directory, naming what it is, and opens neither."""
    fifo = tmp_path / "cfg.toml"
    os.mkfifo(fifo)
    for read in (read_config_file, load_toml_file, load_json_file, read_data_bytes, crawlies.replay):
        with pytest.raises(ValueError) as info:
            read(fifo)
        _one_line(info.value, str(fifo), "FIFO")
    with pytest.raises(DataFileError, match="a directory"):
        read_data_bytes(tmp_path)


@HANG
def test_fifos_in_a_run_directory_block_no_resume(finished_run, tmp_path):
    """A FIFO as the newest checkpoint and as trace.jsonl: the checkpoint is skipped as unreadable, the trace
    is read from its copy, and the run resumes from the previous checkpoint to the same end."""
    out = _copy_run(finished_run, tmp_path)
    expected = (out / "best.json").read_bytes()
    for path in (out / "checkpoints" / "gen_0003.json", out / "trace.jsonl"):
        path.unlink()
        os.mkfifo(path)
    result = crawlies.evolve(out=out, resume=True)
    assert result.resumed_from.name == "gen_0002.json"
    [(_, reason)] = result.skipped_checkpoints
    assert "unreadable" in reason and "FIFO" in reason
    assert (out / "best.json").read_bytes() == expected and (out / "trace.jsonl").is_file()


def test_a_missing_file_is_still_file_not_found(tmp_path):
    """A path that does not exist stays FileNotFoundError (the CLI's own message for it)."""
    with pytest.raises(FileNotFoundError):
        load_creature(tmp_path / "absent.toml")
    with pytest.raises(FileNotFoundError):
        read_config_file(tmp_path / "absent.toml")


# -- byte limit -------------------------------------------------------------------------------------------
def test_a_file_past_the_byte_limit_is_refused_without_reading_it(tmp_path):
    """A (sparse) creature file one byte past LIMITS.file_bytes is refused from its size, naming the limit."""
    path = tmp_path / "huge.toml"
    with open(path, "wb") as fh:
        fh.truncate(LIMITS.file_bytes + 1)
    with pytest.raises(CreatureFormatError) as info:
        load_creature(path)
    _one_line(info.value, str(path), f"{LIMITS.file_bytes:,}", "limits.file_bytes")


def test_every_data_file_obeys_the_byte_limit(tmp_path, monkeypatch):
    """With the limit lowered below a real file's size, a creature file, a config and best.json are refused."""
    monkeypatch.setattr(textfile, "LIMITS", dataclasses.replace(LIMITS, file_bytes=200))
    creature = tmp_path / "worm.toml"
    creature.write_text(_worm_toml())
    config = tmp_path / "cfg.toml"
    config.write_text('creature = "worm-2d"\n' + "# padding\n" * 40)
    with pytest.raises(CreatureFormatError, match=r"limits\.file_bytes"):
        load_creature(creature)
    with pytest.raises(ValueError, match="past the limit of 200 bytes"):
        read_config_file(config)
    best = tmp_path / "best.json"
    best.write_text(json.dumps({"kind": "crawlies-best", "pad": "x" * 300}))
    with pytest.raises(ValueError, match=r"limits\.file_bytes"):
        crawlies.replay(best)


def test_read_data_bytes_reads_at_most_the_limit_even_when_the_size_lies(tmp_path):
    """The limit holds for the bytes actually read too (a file that grows after its size was taken)."""
    path = tmp_path / "f.json"
    path.write_bytes(b"[" + b"1," * 60 + b"1]")
    assert read_data_bytes(path, limit=1000) == path.read_bytes()
    with pytest.raises(DataFileError, match="past the limit of 100 bytes"):
        read_data_bytes(path, limit=100)


# -- nesting ----------------------------------------------------------------------------------------------
def _deep_json(levels: int) -> str:
    return '{"a": ' * levels + "1" + "}" * levels


@pytest.mark.parametrize(("suffix", "text"), [
    (".json", '{"format_version": 1, "name": "deep", "dims": 2, "nodes": ' + "[" * DEEP + "]" * DEEP + "}"),
    (".json", '{"format_version": 1, "name": "deep", "dims": 2, "nodes": [], "x": ' + _deep_json(DEEP) + "}"),
    (".toml", "format_version = 1\nnodes = " + "[" * DEEP + "]" * DEEP + "\n"),
    (".toml", "x = " + "{a = " * DEEP + "1" + "}" * DEEP + "\n"),
    (".toml", "x" + ".a" * DEEP + " = 1\n"),  # dotted keys nest without a bracket
    (".toml", "[x" + ".a" * DEEP + "]\n"),
], ids=["json-arrays", "json-objects", "toml-arrays", "toml-inline-tables", "toml-dotted-keys", "toml-header"])
def test_a_deeply_nested_creature_file_is_one_line_naming_the_limit(tmp_path, suffix, text):
    """1,000 levels of arrays, tables or dotted keys ended in a RecursionError; now one CreatureFormatError."""
    path = tmp_path / f"deep{suffix}"
    path.write_text(text)
    with pytest.raises(CreatureFormatError) as info:
        load_creature(path)
    _one_line(info.value, str(path), f"limit of {LIMITS.nesting_depth} levels", "limits.nesting_depth")


def test_a_deeply_nested_config_is_one_line(tmp_path, capsys):
    """A config nested 1,000 levels is one line from the API and from `crawlies evolve --config`."""
    path = tmp_path / "cfg.toml"
    path.write_text('creature = "worm-2d"\n[ga]\nx = ' + "[" * DEEP + "]" * DEEP + "\n")
    with pytest.raises(ValueError) as info:
        read_config_file(path)
    _one_line(info.value, str(path), "limits.nesting_depth")
    assert main(["evolve", "--config", str(path), "--out", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "nested deeper" in err[0], err


def test_a_deeply_nested_best_json_is_one_line_from_replay(tmp_path, capsys):
    """replay of a best.json nested 1,000 levels: one line naming it (and exit code 2 from the CLI)."""
    path = tmp_path / "best.json"
    path.write_text('{"kind": "crawlies-best", "genome": ' + _deep_json(DEEP) + "}")
    with pytest.raises(ValueError) as info:
        crawlies.replay(path)
    _one_line(info.value, str(path), "limits.genome_nesting_depth")
    assert main(["replay", str(path)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_a_deeply_nested_newest_checkpoint_falls_back_to_the_previous(finished_run, tmp_path):
    """A checkpoint nested 1,000 levels counts as unreadable, like a truncated one: the previous one is used
    and the run ends the same."""
    out = _copy_run(finished_run, tmp_path)
    expected = (out / "best.json").read_bytes()
    newest = out / "checkpoints" / "gen_0003.json"
    newest.write_text('{"kind": "crawlies-checkpoint", "payload": ' + _deep_json(DEEP) + "}")
    result = crawlies.evolve(out=out, resume=True)
    assert result.resumed_from.name == "gen_0002.json"
    [(skipped, reason)] = result.skipped_checkpoints
    assert skipped == newest and "unreadable" in reason and "nested deeper" in reason
    assert (out / "best.json").read_bytes() == expected


def test_files_that_hold_genomes_allow_the_deepest_expression_tree():
    """best.json and checkpoints nest an expression tree one level per node depth inside about a dozen levels of
    their own, so their nesting limit leaves room for the deepest tree the limits allow."""
    tree_depth = getattr(LIMITS, "tree_depth", 128)
    assert LIMITS.genome_nesting_depth >= tree_depth + 16 > LIMITS.nesting_depth


def test_nesting_at_the_limit_loads_and_one_past_it_is_refused(tmp_path):
    """The limit counts levels below the top: exactly nesting_depth levels load, one more does not."""
    path = tmp_path / "f.json"
    depth = LIMITS.nesting_depth
    path.write_text("[" * (depth + 1) + "]" * (depth + 1))
    load_json_file(path)
    path.write_text("[" * (depth + 2) + "]" * (depth + 2))
    with pytest.raises(DataFileError, match="nested deeper"):
        load_json_file(path)


@pytest.mark.parametrize("text", [
    '"' + '\\"' * 500_000,  # a JSON string never closed
    "[" * 30 + '"' + "\\" * 1_000_001,
], ids=["unterminated-string", "backslashes"])
@HANG
def test_the_nesting_pre_scan_is_linear_on_crafted_strings(tmp_path, text):
    """Unterminated strings full of escaped quotes (a quadratic case for a naive string-skipping regex) are
    scanned once: the 1 MB file is refused as invalid JSON, not after hours."""
    path = tmp_path / "f.json"
    path.write_text(text)
    with pytest.raises(DataFileError, match="invalid JSON"):
        load_json_file(path)


@HANG
def test_the_toml_pre_scan_is_linear_on_crafted_multiline_strings(tmp_path):
    """Unterminated multi-line TOML strings of escaped quotes are scanned once, and refused as invalid TOML."""
    path = tmp_path / "f.toml"
    path.write_text('a = """' + '\\"""' * 200_000)
    with pytest.raises(DataFileError, match="invalid TOML"):
        load_toml_file(path)


def test_brackets_inside_strings_and_comments_do_not_count_as_nesting(tmp_path):
    """Strings of every TOML kind and comments full of brackets load: only real nesting counts."""
    deep = "[" * 100
    path = tmp_path / "f.toml"
    path.write_text(f'a = "{deep}"\nb = \'{deep}\'\nc = """\n{deep}\n"""\nd = \'\'\'{deep}\'\'\'\n# {deep}\n'
                    f'e = [["{deep}"]]\n')
    assert load_toml_file(path)["e"] == [[deep]]
    path = tmp_path / "f.json"
    path.write_text(json.dumps({"a": deep, "b": [deep, '\\"' + deep]}))
    assert load_json_file(path)["a"] == deep


# -- encodings --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["utf-16", "binary"])
def test_a_file_that_is_not_utf8_is_named_as_such(tmp_path, capsys, kind):
    """UTF-16 and binary creature, config and best.json files: one line naming the file and saying it is not
    UTF-8 text (before: "'utf-8' codec can't decode ..." with no file name, or a traceback)."""
    data = _worm_toml().encode("utf-16") if kind == "utf-16" else bytes(range(256))
    for name in ("creature.toml", "creature.json", "cfg.toml", "best.json"):
        path = tmp_path / name
        path.write_bytes(data)
        read = {"creature.toml": load_creature, "creature.json": load_creature, "cfg.toml": read_config_file,
                "best.json": crawlies.replay}[name]
        with pytest.raises(ValueError) as info:
            read(path)
        _one_line(info.value, str(path), "expected UTF-8 text", "not UTF-8")
        if kind == "utf-16":
            assert "UTF-16" in str(info.value)
    assert main(["evolve", "--config", str(tmp_path / "cfg.toml"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cfg.toml" in err[0] and "UTF-8" in err[0], err


# -- strings ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["surrogate\udc80", "\ud800"])
def test_a_lone_surrogate_in_a_name_is_refused_with_a_printable_message(tmp_path, capsys, name):
    """A JSON name with a lone surrogate was accepted and then crashed printing; it is refused, and both the
    error and the CLI's line can be printed."""
    path = tmp_path / "s.json"
    doc = json.loads(creature_file_text(load_creature("worm-2d"), ".json"))
    path.write_text(json.dumps({**doc, "name": name}))  # ensure_ascii writes the surrogate as \udc80
    with pytest.raises(CreatureFormatError) as info:
        load_creature(path)
    _one_line(info.value, str(path), "name")
    assert main(["creatures", "show", str(path)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


@pytest.mark.parametrize("text", ["\x1b]0;owned\x07", "red \x1b[31m", "\ud800", "bell\x07", "c1 \x9b2J", "cr\r"])
@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_a_description_with_a_control_character_is_refused(tmp_path, capsys, text, suffix):
    """A description that would rewrite the terminal (escape sequences, C1 controls, a carriage return) or
    crash printing (a lone surrogate) is refused, naming the file and the field, by the API and the CLI."""
    if suffix == ".toml" and "\ud800" in text:
        pytest.skip("TOML has no spelling for a lone surrogate")
    doc = json.loads(creature_file_text(load_creature("worm-2d"), ".json"))
    path = tmp_path / f"c{suffix}"
    if suffix == ".json":
        path.write_text(json.dumps({**doc, "description": text}))
    else:
        escaped = "".join(f"\\u{ord(c):04X}" if ord(c) < 0x20 or 0x7F <= ord(c) <= 0x9F else c for c in text)
        path.write_text(_worm_toml().replace('description = "', f'description = "{escaped}', 1))
    with pytest.raises(CreatureFormatError) as info:
        load_creature(path)
    _one_line(info.value, str(path), "description", "control characters")
    assert main(["creatures", "show", str(path)]) == 2
    captured = capsys.readouterr()
    assert "\x1b" not in captured.out + captured.err and len(captured.err.strip().splitlines()) == 1


def test_tab_and_newline_in_a_description_still_load(tmp_path):
    """Only characters that act on a terminal are refused: a tab or newline in a string loads as before."""
    doc = json.loads(creature_file_text(load_creature("worm-2d"), ".json"))
    path = tmp_path / "c.json"
    path.write_text(json.dumps({**doc, "description": "two\tcolumns\nand lines, ünïcode too"}))
    assert load_creature(path).description == "two\tcolumns\nand lines, ünïcode too"


def test_save_refuses_a_description_that_loading_would_refuse(tmp_path):
    """save_creature never writes a file load_creature refuses (a control character in the description)."""
    spec = dataclasses.replace(load_creature("worm-2d"), description="\x1b[2J")
    with pytest.raises(CreatureFormatError, match="control characters"):
        save_creature(spec, tmp_path / "c.toml")
    assert not (tmp_path / "c.toml").exists()


def test_control_characters_in_config_strings_and_keys_are_refused(tmp_path):
    """Config strings and keys are checked too (a creature path or device with an escape sequence)."""
    path = tmp_path / "cfg.toml"
    for text in ('creature = "worm-2d\\u001b[2J"\n', '"k\\u0007" = 1\n', 'device = "\\u009b"\n'):
        path.write_text(text)
        with pytest.raises(ValueError) as info:
            read_config_file(path)
        _one_line(info.value, str(path), "control characters")


# -- .npz ---------------------------------------------------------------------------------------------------
def test_load_npz_arrays_reads_arrays_and_never_unpickles(tmp_path):
    """Plain arrays load; an object array (a pickle inside the .npz) is refused, naming the file."""
    path = tmp_path / "t.npz"
    np.savez(path, a=np.arange(3.0), b=np.ones((2, 2)))
    arrays = load_npz_arrays(path)
    np.testing.assert_array_equal(arrays["a"], np.arange(3.0))
    np.savez(path, a=np.array([{"x": 1}], dtype=object))
    with pytest.raises(DataFileError) as info:
        load_npz_arrays(path)
    _one_line(info.value, str(path), "not a readable .npz")


def test_load_npz_arrays_refuses_a_decompression_bomb_before_reading_it(tmp_path):
    """Arrays whose decompressed size is past the limit are refused from the archive's directory."""
    path = tmp_path / "bomb.npz"
    np.savez_compressed(path, zeros=np.zeros(1_000_000))  # 8 MB of zeros in a few kB
    assert path.stat().st_size < 100_000
    with pytest.raises(DataFileError) as info:
        load_npz_arrays(path, limit=1_000_000)
    _one_line(info.value, str(path), "decompressed", "limits.array_bytes")
    header = io.BytesIO()  # an array header claiming 8 TB over 64 bytes of data: NumPy would allocate it first
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (10**12,)})
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("liar.npy", header.getvalue() + bytes(64))
    with pytest.raises(DataFileError, match=r"liar\.npy: its header declares more data than it holds"):
        load_npz_arrays(path)
    path.write_bytes(b"PK not really a zip")
    with pytest.raises(DataFileError, match=r"not a readable \.npz"):
        load_npz_arrays(path)
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("a.npy", b"\x93NUMPY garbage")
    with pytest.raises(DataFileError, match=r"not a readable \.npz"):
        load_npz_arrays(path)
