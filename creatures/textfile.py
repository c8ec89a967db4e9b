"""Reading data files: the one way the package reads a file it is given (creatures, configs, run directories).

Every file read as data — a creature ``.toml``/``.json``, a config, ``best.json``, a checkpoint, ``trace.jsonl``,
a trajectory ``.npz``, a ``.glb`` to render — goes through :func:`read_data_bytes`, which

- refuses anything but a regular file (``/dev/zero``, a FIFO, a directory) before opening it, and opens with
  ``O_NONBLOCK`` so a path swapped for a FIFO in between cannot block either;
- reads at most ``limit + 1`` bytes (:data:`~crawlies.creatures.limits.LIMITS` ``.file_bytes`` unless the
  caller names another limit) and refuses a file past the limit.

On top of it, :func:`read_data_text` decodes UTF-8 (strictly: a binary or UTF-16 file is named as not UTF-8
text), and :func:`load_json_file` / :func:`load_toml_file` parse with the nesting depth bounded
(``LIMITS.nesting_depth``, checked on the text before the recursive parsers see it and on the parsed data)
and every string — keys included — free of control characters and lone surrogates, which could
otherwise rewrite a terminal or crash printing. Every problem is one :class:`DataFileError` line naming the
file (and the limit); a missing file stays a ``FileNotFoundError``.
"""

from __future__ import annotations

import json
import math
import os
import re
import stat
import tomllib
from collections.abc import Callable
from itertools import accumulate
from pathlib import Path
from typing import TYPE_CHECKING, Any

from crawlies.creatures.limits import LIMITS

if TYPE_CHECKING:
    import numpy as np

__all__ = [
    "DataFileError",
    "check_data",
    "decode_text",
    "load_json_file",
    "load_npz_arrays",
    "load_toml_file",
    "parse_json",
    "parse_toml",
    "read_data_bytes",
    "read_data_text",
]

#: Opened without blocking (a FIFO) and without becoming the controlling terminal (a tty).
_OPEN_FLAGS = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_BINARY", 0)
_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
#: Strings of a JSON file, and of a TOML file (all four kinds) and its comments: skipped by the depth pre-scan.
#: Each pattern matches from its opening quote on whatever follows (the closing quote is optional and the
#: possessive quantifiers never give back), so an unterminated string is scanned once, not once per later quote.
_JSON_SKIP = re.compile(r'"(?:[^"\\]|\\.)*+"?', re.DOTALL)
_TOML_SKIP = re.compile(
    r'"""(?:[^"\\]|\\.|"(?!""))*+(?:""")?'
    r"|'''(?:[^']|'(?!''))*+(?:''')?"
    r'|"(?:[^"\\\n]|\\.)*+"?'
    r"|'[^'\n]*+'?"
    r"|#[^\n]*+",
    re.DOTALL,
)
_NOT_BRACKETS = re.compile(r"[^\[\]{}]++")
_STEP = {"[": 1, "{": 1, "]": -1, "}": -1}
#: Control characters but tab and newline (C0, DEL, C1) and lone surrogates: refused in any string of a file.
_UNPRINTABLE = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\ud800-\udfff]")


class DataFileError(ValueError):
    """A file cannot be read as data: not a regular file, past a size limit, not UTF-8 text, nested too
    deeply, malformed, or holding a control character; the message is one line naming the file."""


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _too_large(path: Path, size: str, limit: int, limit_name: str) -> DataFileError:
    return DataFileError(f"{path}: {size} bytes is past the limit of {limit:,} bytes ({limit_name})")


def read_data_bytes(path: str | os.PathLike[str], *, limit: int | None = None,
                    limit_name: str = "limits.file_bytes") -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them.

    Args:
        path: The file.
        limit: Most bytes accepted (default ``LIMITS.file_bytes``).
        limit_name: The limit as named in the message.

    Raises:
        FileNotFoundError: no such file (other ``OSError``s as the system gives them, e.g. permission denied).
        DataFileError: not a regular file, or past the limit.
    """
    path = Path(path)
    limit = LIMITS.file_bytes if limit is None else limit
    mode = os.stat(path).st_mode  # before opening: a device or FIFO is never opened at all
    if not stat.S_ISREG(mode):
        raise DataFileError(f"{path}: expected a regular file, got {_kind(mode)}")
    fd = os.open(path, _OPEN_FLAGS)
    with os.fdopen(fd, "rb") as fh:
        info = os.fstat(fh.fileno())  # what was opened: the path may have been replaced since the stat
        if not stat.S_ISREG(info.st_mode):
            raise DataFileError(f"{path}: expected a regular file, got {_kind(info.st_mode)}")
        if info.st_size > limit:
            raise _too_large(path, f"{info.st_size:,}", limit, limit_name)
        data = fh.read(limit + 1)  # the file may grow while it is read
    if len(data) > limit:
        raise _too_large(path, "more than " + f"{limit:,}", limit, limit_name)
    return data


def decode_text(data: bytes, *, source: str) -> str:
    """``data`` as UTF-8 text, or :class:`DataFileError` naming ``source`` and saying where it is not."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        hint = " (it looks like UTF-16; save it as UTF-8)" if data[:2] in (b"\xff\xfe", b"\xfe\xff") else ""
        raise DataFileError(f"{source}: expected UTF-8 text, got a byte that is not UTF-8 (0x{data[exc.start]:02x} at "
                            f"offset {exc.start}){hint}") from None


def read_data_text(path: str | os.PathLike[str], *, limit: int | None = None,
                   limit_name: str = "limits.file_bytes") -> str:
    """The UTF-8 text of the regular file ``path`` (see :func:`read_data_bytes` and :func:`decode_text`)."""
    return decode_text(read_data_bytes(path, limit=limit, limit_name=limit_name), source=str(path))


def _check_bracket_depth(text: str, skip: re.Pattern[str], *, source: str, kind: str, depth: int) -> None:
    """Refuse text whose brackets nest past the limit, before a recursive parser sees it (the top level
    table or array is level 0, as for :func:`check_data`)."""
    brackets = _NOT_BRACKETS.sub("", skip.sub("", text))
    bound = depth + 1  # brackets open around a value at the deepest level allowed
    if any(level > bound for level in accumulate(map(_STEP.__getitem__, brackets))):
        raise _too_deep(source, kind, depth)


def _too_deep(source: str, kind: str, depth: int) -> DataFileError:
    name = "limits.genome_nesting_depth" if depth == LIMITS.genome_nesting_depth else "limits.nesting_depth"
    return DataFileError(f"{source}: {kind} nested deeper than the limit of {depth} levels ({name})")


def _show(text: str) -> str:
    shown = ascii(text)
    return shown if len(shown) <= 80 else shown[:77] + "..."


def check_data(data: Any, *, source: str, kind: str = "data", depth: int | None = None) -> Any:
    """Return ``data`` (parsed JSON or TOML) after checking, without recursion, that it nests at most
    ``depth`` levels below the top (default ``LIMITS.nesting_depth``) and that no string or key holds a
    control character (but tab and newline) or a lone surrogate; else :class:`DataFileError` naming
    ``source`` and where."""
    depth = LIMITS.nesting_depth if depth is None else depth
    if isinstance(data, str):
        if _UNPRINTABLE.search(data):
            raise _unprintable(source, (), data, "string")
        return data
    stack: list[tuple[Any, int, tuple[Any, ...]]] = [(data, 0, ())] if isinstance(data, dict | list) else []
    while stack:
        value, level, where = stack.pop()
        items = value.items() if isinstance(value, dict) else enumerate(value)
        for key, item in items:
            if isinstance(key, str) and _UNPRINTABLE.search(key):
                raise _unprintable(source, where, key, "key")
            if isinstance(item, str):
                if _UNPRINTABLE.search(item):
                    raise _unprintable(source, (*where, key), item, "string")
            elif isinstance(item, dict | list):
                if level + 1 > depth:
                    raise _too_deep(source, kind, depth)
                stack.append((item, level + 1, (*where, key)))
    return data


def _unprintable(source: str, where: tuple[Any, ...], text: str, what: str) -> DataFileError:
    at = "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in where).lstrip(".") or "top level"
    return DataFileError(f"{source}: {at[:80]}: expected a {what} without control characters or lone surrogates, "
                         f"got {_show(text)}")


def parse_json(text: str, *, source: str, depth: int | None = None,
               object_pairs_hook: Callable[[list[tuple[str, Any]]], Any] | None = None) -> Any:
    """Parse JSON text read from ``source``, bounded and checked as :func:`check_data` says (``depth``:
    ``LIMITS.genome_nesting_depth`` for a file that holds genomes: best.json, checkpoints)."""
    depth = LIMITS.nesting_depth if depth is None else depth
    _check_bracket_depth(text, _JSON_SKIP, source=source, kind="JSON", depth=depth)
    try:
        data = json.loads(text, object_pairs_hook=object_pairs_hook)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, a duplicate key, an int of 4,300+ digits
        raise DataFileError(f"{source}: invalid JSON: {exc}") from None
    return check_data(data, source=source, kind="JSON", depth=depth)


def parse_toml(text: str, *, source: str) -> dict[str, Any]:
    """Parse TOML text read from ``source``, bounded and checked as :func:`check_data` says (dotted keys
    nest too, which only the check of the parsed table sees)."""
    _check_bracket_depth(text, _TOML_SKIP, source=source, kind="TOML", depth=LIMITS.nesting_depth)
    try:
        data = tomllib.loads(text)
    except (ValueError, RecursionError) as exc:  # TOMLDecodeError, an int of 4,300+ digits
        raise DataFileError(f"{source}: invalid TOML: {exc}") from None
    return check_data(data, source=source, kind="TOML")


def load_json_file(path: str | os.PathLike[str], *, limit: int | None = None, depth: int | None = None,
                   object_pairs_hook: Callable[[list[tuple[str, Any]]], Any] | None = None) -> Any:
    """Read and parse a JSON data file (:func:`read_data_text`, then :func:`parse_json`)."""
    return parse_json(read_data_text(path, limit=limit), source=str(path), depth=depth,
                      object_pairs_hook=object_pairs_hook)


def load_toml_file(path: str | os.PathLike[str], *, limit: int | None = None) -> dict[str, Any]:
    """Read and parse a TOML data file (:func:`read_data_text`, then :func:`parse_toml`)."""
    return parse_toml(read_data_text(path, limit=limit), source=str(path))


def load_npz_arrays(path: str | os.PathLike[str], *, limit: int | None = None) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file (``allow_pickle=False``), with the file and its arrays' decompressed
    size each at most ``limit`` bytes (default ``LIMITS.array_bytes``), checked before any array is read:
    from the archive's directory, and each array's header against what its member holds (NumPy allocates
    an array from its header's shape before reading it)."""
    import io
    import zipfile

    import numpy as np

    limit = LIMITS.array_bytes if limit is None else limit
    data = read_data_bytes(path, limit=limit, limit_name="limits.array_bytes")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            members = archive.infolist()
            unpacked = sum(info.file_size for info in members)  # zipfile reads no more than these
            if unpacked > limit:
                raise _too_large(Path(path), f"{unpacked:,} decompressed", limit, "limits.array_bytes")
            for info in members:
                with archive.open(info) as member:
                    version = np.lib.format.read_magic(member)
                    header = np.lib.format.read_array_header_2_0 if version >= (2, 0) else \
                        np.lib.format.read_array_header_1_0
                    shape, _, dtype = header(member)
                if math.prod(shape) * dtype.itemsize > info.file_size:
                    raise DataFileError(f"{path}: {info.filename}: its header declares more data than it holds")
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            return {name: np.asarray(archive[name]) for name in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, MemoryError) as exc:
        if isinstance(exc, DataFileError):
            raise
        raise DataFileError(f"{path}: not a readable .npz file: {exc}") from None
