"""Creature files: TOML/JSON plain-data form of a :class:`CreatureSpec`, with strict validation.

A file is a table with ``format_version`` (= :data:`FORMAT_VERSION`), ``name``, ``dims``, an optional
``description``, an optional ``forward`` (the body's forward axis at rest, ``[x, 0, z]``, default ``[1, 0,
0]``: what gait analysis and the natural-gait tasks call forward) and the arrays of tables ``nodes``
(required), ``bones``, ``muscles``, ``angular_springs`` and ``claws``. Element fields are those of the spec
dataclasses. Only ``position`` (nodes), ``a``/``b`` (/``c``) (springs) and ``node``/``strength`` (claws) are
required: omitted optional fields take the dataclass defaults (``max_force`` of muscles and ``max_torque`` of
angular springs: ``inf``, no limit, and left out when written), and omitted ``rest_length``, ``stiffness``,
``damping`` and angular ``target`` take the same defaults as :class:`CreatureBuilder`, because a file is
loaded *through* the builder.

Example (TOML)::

    format_version = 1
    name = "hopper-2d"
    dims = 2

    [[nodes]]
    position = [0.0, 0.05]
    [[nodes]]
    position = [0.2, 0.05]

    [[muscles]]
    a = 0
    b = 1

Loading only parses data (``tomllib``/``json``); nothing is executed or unpickled. Every problem raises
:class:`CreatureFormatError` naming the file, the element (``"muscle 3"``) and the field, with the
expected and the actual value.
"""

from __future__ import annotations

import dataclasses
import json
import os
import secrets
from pathlib import Path
from typing import Any, NamedTuple

from crawlies.creatures.builder import CreatureBuilder
from crawlies.creatures.spec import (
    FORMAT_VERSION,
    AngularSpring,
    Bone,
    Claw,
    CreatureFormatError,
    CreatureSpec,
    Muscle,
    Node,
    validate_spec,
)
from crawlies.creatures.textfile import DataFileError, check_data, parse_json, parse_toml, read_data_text

#: File suffixes :func:`load_creature` and :func:`save_creature` understand.
SUFFIXES = (".toml", ".json")

_TOP_REQUIRED = ("format_version", "name", "dims", "nodes")
_TOP_OPTIONAL = ("description", "forward", "bones", "muscles", "angular_springs", "claws")
#: The forward axis a file that names none has.
DEFAULT_FORWARD = (1.0, 0.0, 0.0)
#: Element kind as named in messages, its spec dataclass and its required fields, per top-level array.
_ELEMENTS: dict[str, tuple[str, type, tuple[str, ...]]] = {
    "nodes": ("node", Node, ("position",)),
    "bones": ("bone", Bone, ("a", "b")),
    "muscles": ("muscle", Muscle, ("a", "b")),
    "angular_springs": ("angular_spring", AngularSpring, ("a", "b", "c")),
    "claws": ("claw", Claw, ("node", "strength")),
}
_INDEX_FIELDS = frozenset({"a", "b", "c", "node"})
_NAME_FIELDS = frozenset({"name"})
_BOOL_FIELDS = frozenset({"actuated"})
#: Caps whose default, ``inf`` (no limit), is left out of written files (JSON has no infinity).
_LIMIT_FIELDS = frozenset({"max_force", "max_torque"})


class CreatureInfo(NamedTuple):
    """One built-in creature as listed by :func:`list_creatures` (unpacks as ``(name, description)``)."""

    name: str
    description: str


# -- spec -> dict ---------------------------------------------------------------------------------------
def spec_to_dict(spec: CreatureSpec) -> dict[str, Any]:
    """Plain JSON/TOML-able dict of ``spec``: every field written explicitly, ``None`` names omitted.

    Args:
        spec: The creature.

    Returns:
        A dict with ``format_version`` first, loadable by :func:`spec_from_dict`.
    """
    out: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "name": str(spec.name),
        "dims": int(spec.dims),
        "description": str(spec.description),
    }
    if tuple(spec.forward) != DEFAULT_FORWARD:  # written only when declared: other files stay as they were
        out["forward"] = [float(c) for c in spec.forward]
    for key in _ELEMENTS:
        out[key] = [_element_to_dict(item) for item in getattr(spec, key)]
    return out


def _element_to_dict(item: Any) -> dict[str, Any]:
    row: dict[str, Any] = {}
    for f in dataclasses.fields(item):
        value = getattr(item, f.name)
        if f.name == "position":
            row[f.name] = [float(c) for c in value]
        elif f.name in _NAME_FIELDS:
            if value is not None:
                row[f.name] = str(value)
        elif f.name in _INDEX_FIELDS:
            row[f.name] = int(value)
        elif f.name in _BOOL_FIELDS:
            row[f.name] = bool(value)
        elif f.name in _LIMIT_FIELDS:
            if value != float("inf"):
                row[f.name] = float(value)
        else:
            row[f.name] = float(value)
    return row


# -- dict -> spec ---------------------------------------------------------------------------------------
def _fail(source: str, element: str, fld: str, expected: str, actual: str) -> CreatureFormatError:
    return CreatureFormatError(f"{source}: {element}: field '{fld}': expected {expected}, got {actual}")


def _show(value: Any) -> str:
    """Type and (shortened) repr of a bad value, for messages."""
    text = repr(value)
    return f"{type(value).__name__} {text if len(text) <= 80 else text[:77] + '...'}"


def _check_keys(source: str, element: str, table: Any, required: tuple[str, ...], allowed: tuple[str, ...]) -> None:
    if not isinstance(table, dict):
        raise CreatureFormatError(f"{source}: {element}: expected a table of fields, got {_show(table)}")
    for key in table:
        if key not in allowed:
            raise _fail(source, element, str(key), f"one of the allowed keys {list(allowed)}", "an unknown key")
    for key in required:
        if key not in table:
            raise _fail(source, element, key, "a value (the field is required)", "nothing")


def _is_number(value: Any) -> bool:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    if isinstance(value, int):
        try:
            float(value)
        except OverflowError:
            return False
    return True


def _check_type(source: str, element: str, fld: str, value: Any, *, dims: int) -> None:
    if fld in _INDEX_FIELDS:
        ok, expected = isinstance(value, int) and not isinstance(value, bool), "an integer node index"
    elif fld in _NAME_FIELDS:
        ok, expected = isinstance(value, str), "a string"
    elif fld in _BOOL_FIELDS:
        ok, expected = isinstance(value, bool), "true or false"
    elif fld == "position":
        lengths = (2, 3) if dims == 2 else (3,)
        ok = isinstance(value, (list, tuple)) and len(value) in lengths and all(_is_number(c) for c in value)
        expected = "a list of 3 numbers [x, y, z]" + (" (or [x, y] for dims = 2)" if dims == 2 else "")
    else:
        ok, expected = _is_number(value), "a number"
    if not ok:
        raise _fail(source, element, fld, expected, _show(value))


def spec_from_dict(data: Any, *, source: str = "<dict>") -> CreatureSpec:
    """Build and validate a spec from the plain-data form (a parsed TOML/JSON file).

    Structural checks (keys, types, version, index ranges) happen here; value checks (positive masses,
    coincident nodes, connectivity, ...) are :func:`validate_spec`'s, run with ``source``.

    Args:
        data: The parsed table.
        source: What error messages name as the origin, normally the file path.

    Returns:
        The validated spec.

    Raises:
        CreatureFormatError: naming ``source``, the element and the field.
    """
    _check_keys(source, "creature", data, _TOP_REQUIRED, _TOP_REQUIRED + _TOP_OPTIONAL)
    version = data["format_version"]
    if isinstance(version, bool) or not isinstance(version, int) or version != FORMAT_VERSION:
        raise _fail(source, "creature", "format_version", f"the integer {FORMAT_VERSION}", _show(version))
    dims, name, description = data["dims"], data["name"], data.get("description", "")
    if isinstance(dims, bool) or not isinstance(dims, int) or dims not in (2, 3):
        raise _fail(source, "creature", "dims", "the integer 2 or 3", _show(dims))
    for fld, value in (("name", name), ("description", description)):
        if not isinstance(value, str):
            raise _fail(source, "creature", fld, "a string", _show(value))
    forward = data.get("forward", list(DEFAULT_FORWARD))
    if not (isinstance(forward, list) and len(forward) == 3 and all(_is_number(c) for c in forward)):
        raise _fail(source, "creature", "forward", "three numbers [x, 0, z]", _show(forward))

    tables: dict[str, list[dict[str, Any]]] = {}
    for key, (kind, cls, required) in _ELEMENTS.items():
        rows = data.get(key, [])
        if not isinstance(rows, list):
            raise _fail(source, "creature", key, f"an array of {kind} tables", _show(rows))
        allowed = tuple(f.name for f in dataclasses.fields(cls))
        for k, row in enumerate(rows):
            _check_keys(source, f"{kind} {k}", row, required, allowed)
            for fld, value in row.items():
                _check_type(source, f"{kind} {k}", fld, value, dims=dims)
        tables[key] = rows

    node_count = len(tables["nodes"])
    for key, (kind, _, _) in _ELEMENTS.items():
        for k, row in enumerate(tables[key]):
            for fld in (f for f in row if f in _INDEX_FIELDS):
                if not 0 <= row[fld] < node_count:
                    raise _fail(source, f"{kind} {k}", fld, f"a node index in [0, {node_count - 1}]", repr(row[fld]))
    return _build(tables, dims=dims, name=name, description=description, forward=forward, source=source)


def _build(tables: dict[str, list[dict[str, Any]]], *, dims: int, name: str, description: str,
           forward: list[float], source: str):
    """Feed checked rows to the builder, so omitted fields get exactly the builder's defaults."""
    b = CreatureBuilder(dims=dims, name=name, description=description, forward=forward)
    for row in tables["nodes"]:
        b.node(row["position"], **{k: v for k, v in row.items() if k != "position"})
    for row in tables["bones"]:
        b.bone(row["a"], row["b"], row.get("stiffness"), row.get("rest_length"), damping=row.get("damping"))
    for row in tables["muscles"]:
        b.muscle(
            row["a"], row["b"], row.get("stiffness"), row.get("damping"), row.get("rest_length"),
            **{k: v for k, v in row.items() if k in ("min_ratio", "max_ratio", "time_constant", "name", "max_force")},
        )
    for row in tables["angular_springs"]:
        b.angular_spring(
            row["a"], row["b"], row["c"], row.get("stiffness"), row.get("target"),
            **{k: v for k, v in row.items() if k in ("actuated", "damping", "range", "max_torque")},
        )
    for row in tables["claws"]:
        b.claw(row["node"], row["strength"], stiffness=row.get("stiffness"), damping=row.get("damping"))
    return b.build(source=source)


# -- files ----------------------------------------------------------------------------------------------
def _reject_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {key!r}")
        out[key] = value
    return out


def read_creature_file(path: str | os.PathLike[str]) -> CreatureSpec:
    """Load and validate one ``.toml`` or ``.json`` creature file (read as :mod:`~crawlies.creatures.textfile`
    says: a regular file within ``LIMITS.file_bytes``, UTF-8, nested at most ``LIMITS.nesting_depth`` levels,
    no control characters in its strings).

    Raises:
        FileNotFoundError: the file does not exist.
        CreatureFormatError: unknown suffix, not a regular file, too large, not UTF-8, malformed syntax or
            content; the message names the file.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise CreatureFormatError(f"{path}: expected a file ending in {' or '.join(SUFFIXES)}, got {path.suffix!r}")
    try:
        text = read_data_text(path)
        if suffix == ".toml":
            data = parse_toml(text, source=str(path))
        else:
            data = parse_json(text, source=str(path), object_pairs_hook=_reject_duplicate_keys)
    except DataFileError as exc:
        raise CreatureFormatError(str(exc)) from None
    return spec_from_dict(data, source=str(path))


def _toml_value(value: Any) -> str:
    """One TOML literal; floats use ``repr`` (exact round trip; ``inf``/``nan`` are TOML spellings too)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + "".join(_TOML_ESCAPES.get(c, c) for c in value) + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"creature TOML: value: expected a number, string, bool or list, got {type(value).__name__}")


_TOML_ESCAPES = {chr(c): f"\\u{c:04X}" for c in (*range(0x20), 0x7F)} | {'"': '\\"', "\\": "\\\\"}


def _toml_text(data: dict[str, Any]) -> str:
    """TOML for a :func:`spec_to_dict` dict: scalars first, then one inline table per element and line."""
    tables = [key for key in _ELEMENTS if key in data]
    lines = [f"{key} = {_toml_value(value)}" for key, value in data.items() if key not in tables]
    for key, rows in data.items():
        if key in tables:
            body = "".join(
                "    { " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in row.items()) + " },\n" for row in rows
            )
            lines.append(f"\n{key} = [\n{body}]" if rows else f"\n{key} = []")
    return "\n".join(lines) + "\n"


def creature_file_text(spec: CreatureSpec, suffix: str) -> str:
    """The text :func:`save_creature` writes for ``spec`` in format ``suffix`` (``".toml"`` or ``".json"``)."""
    data = spec_to_dict(spec)
    if suffix == ".toml":
        return _toml_text(data)
    if suffix == ".json":
        return json.dumps(data, indent=2, ensure_ascii=False, allow_nan=False) + "\n"
    raise ValueError(f"creature file format: expected one of {list(SUFFIXES)}, got {suffix!r}")


def save_creature(spec: CreatureSpec, path: str | os.PathLike[str], *, header: str = "") -> Path:
    """Validate ``spec`` and write it atomically as TOML or JSON, chosen by the suffix of ``path``.

    Args:
        spec: The creature.
        path: Destination ending in ``.toml`` or ``.json``.
        header: Comment lines written before the data (TOML only; each line gets a ``# ``).

    Returns:
        The path written.

    Raises:
        ValueError: unknown suffix, or a header for a JSON file.
        CreatureFormatError: ``spec`` is invalid (named as ``path``).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"{path}: expected a file ending in {' or '.join(SUFFIXES)}, got {path.suffix!r}")
    if header and suffix != ".toml":
        raise ValueError(f"{path}: header: expected no header for a JSON file (JSON has no comments)")
    validate_spec(spec, source=str(path))
    try:  # what loading would refuse is not written (a description with a control character)
        check_data(spec_to_dict(spec), source=str(path))
    except DataFileError as exc:
        raise CreatureFormatError(str(exc)) from None
    text = "".join(f"# {line}\n" for line in header.splitlines()) + creature_file_text(spec, suffix)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = temp_file_beside(path)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def temp_file_beside(path: Path) -> tuple[int, Path]:
    """(open descriptor, path) of a new, uniquely named hidden file in ``path``'s directory, to be written and
    ``os.replace``-d onto ``path``. Created like ``open(..., "w")`` would (mode 0o666 less the umask), not
    0o600 as ``tempfile.mkstemp`` makes it, so a file replaced this way keeps the usual permissions."""
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"{path.parent}: could not create a temporary file for {path.name}")


def load_creature(name_or_path: str | os.PathLike[str]) -> CreatureSpec:
    """Return a built-in creature by name (e.g. ``"worm-2d"``) or load a ``.toml``/``.json`` file.

    Built-in names win over relative paths of the same spelling; built-ins come from their builder
    functions (the shipped files in ``creatures/data`` are equal to them, which a test enforces).

    Raises:
        ValueError: neither a built-in name nor a creature file path (the message lists the built-ins).
        FileNotFoundError: a ``.toml``/``.json`` path that does not exist.
        CreatureFormatError: the file is malformed.
    """
    from crawlies.creatures.library import BUILTIN_CREATURES

    if isinstance(name_or_path, str) and name_or_path in BUILTIN_CREATURES:
        return BUILTIN_CREATURES[name_or_path].build()
    path = Path(name_or_path)
    if path.suffix.lower() in SUFFIXES or path.is_file():
        return read_creature_file(path)
    raise ValueError(
        f"creature {str(name_or_path)!r}: expected a built-in name ({', '.join(BUILTIN_CREATURES)}) "
        f"or a path to a {' or '.join(SUFFIXES)} file"
    )


def list_creatures() -> list[CreatureInfo]:
    """The built-in creatures, sorted by name, as ``(name, description)`` pairs."""
    from crawlies.creatures.library import BUILTIN_CREATURES

    return [CreatureInfo(name, BUILTIN_CREATURES[name].description) for name in sorted(BUILTIN_CREATURES)]

