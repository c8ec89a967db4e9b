"""Creature files: save → load round trips, builder defaults for omitted fields, and malformed files."""

from __future__ import annotations

import copy
import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

from crawlies.creatures import (
    CreatureBuilder,
    CreatureFormatError,
    CreatureSpec,
    list_creatures,
    load_creature,
    save_creature,
    spec_from_dict,
    spec_to_dict,
)
from crawlies.creatures.spec import FORMAT_VERSION, NAME_PATTERN
from crawlies.creatures.trajectory import Trajectory

SUFFIXES = (".toml", ".json")
#: Names as the format allows them (crawlies.creatures.spec.NAME_PATTERN).
_TEXT = st.from_regex(NAME_PATTERN, fullmatch=True)
#: Descriptions: no control characters (files holding them are refused, see tests/test_security_files.py).
_DESCRIPTION = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cc", "Cs")), max_size=12)


def _maybe(draw, strategy):
    return draw(st.none() | strategy)


@st.composite
def builder_specs(draw) -> CreatureSpec:
    """Random valid specs built through the builder, with optional fields sometimes left to its defaults."""
    dims = draw(st.sampled_from([2, 3]))
    n = draw(st.integers(1, 7))
    cells = draw(st.lists(st.tuples(*[st.integers(-5, 5)] * dims), min_size=n, max_size=n, unique=True))
    jitter = st.floats(0.0, 0.04, allow_nan=False)
    names = iter(draw(st.lists(_TEXT, min_size=n + 6, max_size=n + 6, unique=True)))

    def name() -> str | None:
        return next(names) if draw(st.booleans()) else None

    b = CreatureBuilder(dims=dims, name=draw(_TEXT), description=draw(_DESCRIPTION))
    for cell in cells:
        b.node(tuple(0.1 * c + draw(jitter) for c in cell), mass=draw(st.floats(0.01, 10.0)),
               radius=draw(st.floats(0.005, 0.2)), friction=draw(st.floats(0.0, 2.0)), name=name())
    for i in range(1, n):
        b.bone(i, draw(st.integers(0, i - 1)), _maybe(draw, st.floats(1.0, 1e5)), _maybe(draw, st.floats(0.01, 2.0)),
               damping=_maybe(draw, st.floats(0.0, 100.0)))
    pair = st.lists(st.integers(0, n - 1), min_size=2, max_size=2, unique=True)
    for _ in range(draw(st.integers(0, 4)) if n >= 2 else 0):
        i, j = draw(pair)
        b.muscle(i, j, _maybe(draw, st.floats(1.0, 1e4)), _maybe(draw, st.floats(0.0, 50.0)),
                 _maybe(draw, st.floats(0.01, 2.0)), draw(st.floats(0.1, 1.0)), draw(st.floats(1.0, 3.0)),
                 time_constant=draw(st.floats(0.001, 1.0)), name=name())
    triple = st.lists(st.integers(0, n - 1), min_size=3, max_size=3, unique=True)
    for _ in range(draw(st.integers(0, 3)) if n >= 3 else 0):
        i, j, k = draw(triple)
        b.angular_spring(i, j, k, _maybe(draw, st.floats(0.01, 100.0)), _maybe(draw, st.floats(-6.3, 6.3)),
                         draw(st.booleans()), damping=_maybe(draw, st.floats(0.0, 10.0)), range=draw(st.floats(0, 1)))
    for node in draw(st.lists(st.integers(0, n - 1), max_size=min(n, 3), unique=True)):
        b.claw(node, draw(st.floats(0.1, 100.0)), stiffness=_maybe(draw, st.floats(1.0, 1e4)),
               damping=_maybe(draw, st.floats(0.0, 50.0)))
    return b.build()


@settings(max_examples=60, deadline=None)
@given(spec=builder_specs())
def test_file_round_trip_is_exact(spec: CreatureSpec) -> None:
    """A random valid spec saved as TOML and as JSON loads back equal, field for field and bit for bit."""
    with tempfile.TemporaryDirectory() as tmp:
        for suffix in SUFFIXES:
            path = save_creature(spec, Path(tmp) / f"creature{suffix}")
            assert load_creature(path) == spec
            assert load_creature(str(path)) == spec


@settings(max_examples=60, deadline=None)
@given(spec=builder_specs())
def test_dict_round_trip_is_exact_and_plain(spec: CreatureSpec) -> None:
    """spec_to_dict gives plain JSON data (no None) that spec_from_dict turns back into the same spec."""
    data = spec_to_dict(spec)
    assert data["format_version"] == FORMAT_VERSION
    assert None not in _leaves(data)
    assert spec_from_dict(json.loads(json.dumps(data)), source="mem") == spec


def _leaves(value) -> list:
    if isinstance(value, dict):
        return [leaf for v in value.values() for leaf in _leaves(v)]
    if isinstance(value, list):
        return [leaf for v in value for leaf in _leaves(v)]
    return [value]


def _probe_builder() -> CreatureBuilder:
    b = CreatureBuilder(dims=2, name="probe-2d", description="a small valid creature")
    tail = b.node((0.0, 0.05), mass=0.2, name="tail")
    foot = b.node((0.2, 0.05), mass=0.2)
    head = b.node((0.1, 0.2), mass=0.3, name="head")
    top = b.node((0.3, 0.2), mass=0.1)
    b.bone(tail, foot)
    b.bone(tail, head)
    b.bone(foot, head)
    b.muscle(foot, top, name="lift")
    b.muscle(head, top, name="pull")
    b.angular_spring(tail, foot, top, actuated=True)
    b.claw(tail, 5.0)
    return b


def test_omitted_fields_take_builder_and_dataclass_defaults(tmp_path: Path) -> None:
    """A minimal hand-written file (indices and positions only) equals the builder's spec with defaults."""
    path = tmp_path / "minimal.toml"
    path.write_text(
        'format_version = 1\nname = "probe-2d"\ndims = 2\ndescription = "a small valid creature"\n'
        + "".join(f"[[nodes]]\nposition = [{x}, {y}]\n{extra}" for x, y, extra in (
            (0.0, 0.05, 'mass = 0.2\nname = "tail"\n'), (0.2, 0.05, "mass = 0.2\n"),
            (0.1, 0.2, 'mass = 0.3\nname = "head"\n'), (0.3, 0.2, "mass = 0.1\n")))
        + "[[bones]]\na = 0\nb = 1\n[[bones]]\na = 0\nb = 2\n[[bones]]\na = 1\nb = 2\n"
        + '[[muscles]]\na = 1\nb = 3\nname = "lift"\n[[muscles]]\na = 2\nb = 3\nname = "pull"\n'
        + "[[angular_springs]]\na = 0\nb = 1\nc = 3\nactuated = true\n"
        + "[[claws]]\nnode = 0\nstrength = 5\n"
    )
    assert load_creature(path) == _probe_builder().build()


def test_three_dimensional_positions_need_three_coordinates(tmp_path: Path) -> None:
    """[x, y] is accepted for dims = 2 (z = 0) but rejected for dims = 3, naming node and field."""
    data = spec_to_dict(_probe_builder().build())
    for row in data["nodes"]:
        row["position"] = row["position"][:2]
    assert spec_from_dict(data, source="two.json") == _probe_builder().build()
    data["dims"] = 3
    with pytest.raises(CreatureFormatError, match=r"three\.json: node 0: field 'position': expected a list of 3"):
        spec_from_dict(data, source="three.json")


def test_none_names_are_omitted_on_save(tmp_path: Path) -> None:
    """Unnamed nodes and muscles are written without a name key, named ones with it."""
    text = save_creature(_probe_builder().build(), tmp_path / "probe.toml").read_text()
    node_lines = [line for line in text.splitlines() if "position" in line]
    assert ['name = "tail"' in line for line in node_lines] == [True, False, False, False]
    assert "None" not in text and "null" not in save_creature(_probe_builder().build(), tmp_path / "p.json").read_text()


def test_builtin_names_and_files_load_the_same(tmp_path: Path) -> None:
    """load_creature accepts a built-in name, and a saved copy of it loads equal; list_creatures lists it."""
    spec = load_creature("worm-2d")
    assert spec.name == "worm-2d"
    assert load_creature(save_creature(spec, tmp_path / "w.json")) == spec
    assert ("worm-2d", spec.description) in list_creatures()


def test_unknown_name_and_missing_file_raise_helpfully(tmp_path: Path) -> None:
    """An unknown name lists the built-ins; a missing .toml path is FileNotFoundError; odd suffixes are named."""
    with pytest.raises(ValueError, match="worm-2d"):
        load_creature("no-such-creature")
    with pytest.raises(FileNotFoundError):
        load_creature(tmp_path / "missing.toml")
    odd = tmp_path / "creature.yaml"
    odd.write_text("name: x\n")
    with pytest.raises(CreatureFormatError, match=r"creature\.yaml.*\.toml or \.json"):
        load_creature(odd)
    with pytest.raises(ValueError, match=r"creature\.yaml"):
        save_creature(load_creature("worm-2d"), odd)


def test_save_validates_and_names_the_destination(tmp_path: Path) -> None:
    """Saving an invalid spec raises CreatureFormatError naming the destination file and writes nothing."""
    good = _probe_builder().build()
    bad = CreatureSpec(name=good.name, dims=2, nodes=(good.nodes[1], good.nodes[1]))
    with pytest.raises(CreatureFormatError, match=r"bad\.toml: node 1: field 'position'"):
        save_creature(bad, tmp_path / "bad.toml")
    assert list(tmp_path.iterdir()) == []


def test_trajectory_file_embeds_the_creature(tmp_path: Path) -> None:
    """A trajectory saved with its creature loads back with an equal spec (spec_to_dict/spec_from_dict)."""
    spec = _probe_builder().build()
    f, n, m, c = 3, spec.node_count, len(spec.muscles), len(spec.claws)
    traj = Trajectory(np.zeros(f), np.zeros((f, n, 3)), np.ones((f, m)), np.zeros((f, m)), np.zeros((f, c)),
                      creature=spec)
    assert Trajectory.load(traj.save(tmp_path / "t.npz")).creature == spec


# -- malformed files ------------------------------------------------------------------------------------
def _set(path: tuple, value):
    def mutate(d):
        target = d
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
    return mutate


def _delete(path: tuple):
    def mutate(d):
        target = d
        for key in path[:-1]:
            target = target[key]
        del target[path[-1]]
    return mutate


def _then(*mutations):
    def mutate(d):
        for m in mutations:
            m(d)
    return mutate


def _copy_position(src: int, dst: int):
    def mutate(d):
        d["nodes"][dst]["position"] = list(d["nodes"][src]["position"])
    return mutate


def _append_node(position):
    def mutate(d):
        d["nodes"].append({"position": position})
    return mutate


# (case id, mutation, element named, field named)
MALFORMED = [
    ("unknown-top-key", _set(("colour",), "red"), "creature", "colour"),
    ("unknown-node-key", _set(("nodes", 1, "colour"), "red"), "node 1", "colour"),
    ("unknown-muscle-key", _set(("muscles", 1, "stifness"), 1.0), "muscle 1", "stifness"),
    ("unknown-claw-key", _set(("claws", 0, "grip"), 1.0), "claw 0", "grip"),
    ("missing-version", _delete(("format_version",)), "creature", "format_version"),
    ("wrong-version", _set(("format_version",), 2), "creature", "format_version"),
    ("string-version", _set(("format_version",), "1"), "creature", "format_version"),
    ("float-version", _set(("format_version",), 1.0), "creature", "format_version"),
    ("missing-name", _delete(("name",)), "creature", "name"),
    ("missing-dims", _delete(("dims",)), "creature", "dims"),
    ("missing-nodes", _delete(("nodes",)), "creature", "nodes"),
    ("bad-dims", _set(("dims",), 4), "creature", "dims"),
    ("string-dims", _set(("dims",), "2"), "creature", "dims"),
    ("numeric-name", _set(("name",), 3), "creature", "name"),
    ("numeric-description", _set(("description",), 3), "creature", "description"),
    ("nodes-not-array", _set(("nodes",), {"a": 1}), "creature", "nodes"),
    ("bones-not-array", _set(("bones",), "none"), "creature", "bones"),
    ("missing-bone-end", _delete(("bones", 0, "b")), "bone 0", "b"),
    ("missing-position", _delete(("nodes", 2, "position")), "node 2", "position"),
    ("missing-claw-strength", _delete(("claws", 0, "strength")), "claw 0", "strength"),
    ("string-mass", _set(("nodes", 1, "mass"), "heavy"), "node 1", "mass"),
    ("float-index", _set(("bones", 0, "a"), 1.5), "bone 0", "a"),
    ("bool-index", _set(("bones", 0, "a"), True), "bone 0", "a"),
    ("int-actuated", _set(("angular_springs", 0, "actuated"), 1), "angular_spring 0", "actuated"),
    ("numeric-muscle-name", _set(("muscles", 0, "name"), 5), "muscle 0", "name"),
    ("string-position", _set(("nodes", 0, "position"), "0, 0"), "node 0", "position"),
    ("four-coordinates", _set(("nodes", 0, "position"), [0.0, 0.05, 0.0, 1.0]), "node 0", "position"),
    ("dangling-muscle", _set(("muscles", 1, "b"), 99), "muscle 1", "b"),
    ("negative-index", _set(("bones", 2, "a"), -1), "bone 2", "a"),
    ("dangling-angular", _set(("angular_springs", 0, "c"), 10), "angular_spring 0", "c"),
    ("claw-on-missing-node", _set(("claws", 0, "node"), 42), "claw 0", "node"),
    ("duplicate-node-name", _set(("nodes", 2, "name"), "tail"), "node 2", "name"),
    ("duplicate-muscle-name", _set(("muscles", 1, "name"), "tail"), "muscle 1", "name"),
    ("zero-mass", _set(("nodes", 1, "mass"), 0.0), "node 1", "mass"),
    ("negative-mass-default-springs",
     _then(_set(("nodes", 1, "mass"), -1.0), *(_delete(("bones", k, f)) for k in range(3)
                                             for f in ("stiffness", "damping"))), "node 1", "mass"),
    ("zero-rest-length", _set(("bones", 0, "rest_length"), 0.0), "bone 0", "rest_length"),
    ("negative-rest-length", _set(("muscles", 0, "rest_length"), -0.1), "muscle 0", "rest_length"),
    ("negative-stiffness-default-damping",
     _then(_set(("muscles", 0, "stiffness"), -5.0), _delete(("muscles", 0, "damping"))), "muscle 0", "stiffness"),
    ("zero-claw-strength", _set(("claws", 0, "strength"), 0.0), "claw 0", "strength"),
    ("negative-radius", _set(("nodes", 3, "radius"), -0.01), "node 3", "radius"),
    ("coincident-nodes", _copy_position(0, 1), "node 1", "position"),
    ("disconnected", _append_node([1.0, 1.0, 0.0]), "node 4", "connectivity"),
    ("z-in-2d", _set(("nodes", 1, "position"), [0.2, 0.05, 0.1]), "node 1", "position"),
    ("nan-mass", _set(("nodes", 1, "mass"), math.nan), "node 1", "mass"),
    ("inf-stiffness", _set(("bones", 0, "stiffness"), math.inf), "bone 0", "stiffness"),
    ("nan-position", _set(("nodes", 0, "position"), [math.nan, 0.05, 0.0]), "node 0", "position"),
    ("min-ratio-above-one", _set(("muscles", 0, "min_ratio"), 1.2), "muscle 0", "min_ratio"),
    ("max-ratio-below-one", _set(("muscles", 1, "max_ratio"), 0.9), "muscle 1", "max_ratio"),
    ("self-loop", _set(("bones", 0, "b"), 0), "bone 0", "b"),
]


def _write(path: Path, data) -> None:
    if path.suffix == ".toml":
        path.write_text(tomli_w.dumps(data))
    else:
        path.write_text(json.dumps(data))


@pytest.mark.parametrize("suffix", SUFFIXES)
@pytest.mark.parametrize(("mutate", "element", "field"), [c[1:] for c in MALFORMED], ids=[c[0] for c in MALFORMED])
def test_malformed_file_names_file_element_and_field(tmp_path: Path, suffix: str, mutate, element: str,
                                                     field: str) -> None:
    """Each malformed file raises CreatureFormatError naming the file, the element and the field."""
    data = copy.deepcopy(spec_to_dict(_probe_builder().build()))
    mutate(data)
    path = tmp_path / f"broken-creature{suffix}"
    _write(path, data)
    with pytest.raises(CreatureFormatError) as info:
        load_creature(path)
    message = str(info.value)
    assert message.startswith(str(path) + ": ")
    assert f": {element}" in message, message
    assert f"field '{field}'" in message, message
    assert "expected" in message and "got" in message, message


def test_unknown_key_message_lists_the_allowed_keys(tmp_path: Path) -> None:
    """The unknown-key error lists every allowed key of that element."""
    data = spec_to_dict(_probe_builder().build())
    data["muscles"][0]["stifness"] = 1.0
    with pytest.raises(CreatureFormatError) as info:
        spec_from_dict(data, source="m.toml")
    for key in ("a", "b", "rest_length", "stiffness", "damping", "min_ratio", "max_ratio", "time_constant", "name"):
        assert f"'{key}'" in str(info.value)


def test_element_that_is_not_a_table_is_named(tmp_path: Path) -> None:
    """A node given as a bare list (not a table) is reported with file and element."""
    data = spec_to_dict(_probe_builder().build())
    data["nodes"][0] = [0.0, 0.05]
    path = tmp_path / "list-node.json"
    _write(path, data)
    with pytest.raises(CreatureFormatError, match=r"list-node\.json: node 0: .*expected a table"):
        load_creature(path)


def test_huge_json_integer_is_rejected_not_overflowed(tmp_path: Path) -> None:
    """A JSON integer too big for a float is a CreatureFormatError, not an OverflowError."""
    data = spec_to_dict(_probe_builder().build())
    data["nodes"][0]["mass"] = 10**400
    path = tmp_path / "huge.json"
    _write(path, data)
    with pytest.raises(CreatureFormatError, match=r"huge\.json: node 0: field 'mass': expected a number"):
        load_creature(path)


@pytest.mark.parametrize(
    ("name", "content", "pattern"),
    [
        ("syntax.toml", b"format_version = 1\nnodes = [\n", r"syntax\.toml: invalid TOML"),
        ("syntax.json", b'{"format_version": 1,}', r"syntax\.json: invalid JSON"),
        ("duplicate.json", b'{"format_version": 1, "format_version": 1}', r"duplicate\.json: invalid JSON.*duplicate"),
        ("duplicate.toml", b"format_version = 1\nformat_version = 1\n", r"duplicate\.toml: invalid TOML"),
        ("binary.toml", b"\xff\xfe\x00name", r"binary\.toml: expected UTF-8 text.*UTF-16"),
        ("list.json", b"[1, 2, 3]", r"list\.json: creature: .*expected a table"),
        ("empty.toml", b"", r"empty\.toml: creature: field 'format_version'"),
    ],
)
def test_unparseable_files_name_the_file(tmp_path: Path, name: str, content: bytes, pattern: str) -> None:
    """Syntax errors, duplicate keys, bad encodings and non-table documents raise CreatureFormatError."""
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(CreatureFormatError, match=pattern):
        load_creature(path)


def test_atomically_written_files_get_the_usual_permissions(tmp_path):
    """Creature files and run-directory files written atomically get 0o666 less the umask, as open() gives,
    not mkstemp's 0o600, and leave no temporary files behind."""
    import os

    from crawlies.creatures.format import save_creature
    from crawlies.creatures.library import builtin_creature
    from crawlies.runs import atomic_write_text

    old = os.umask(0o022)
    try:
        save_creature(builtin_creature("worm-2d"), tmp_path / "worm.toml")
        atomic_write_text(tmp_path / "log.txt", "x")
        atomic_write_text(tmp_path / "log.txt", "y")  # replacing keeps the mode too
    finally:
        os.umask(old)
    for name in ("worm.toml", "log.txt"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "log.txt").read_text() == "y"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.txt", "worm.toml"]


def test_a_bone_among_the_muscles_is_named_not_crashed_on():
    """A hand-assembled spec with a Bone in its muscles gets a CreatureFormatError naming the muscle."""
    import dataclasses

    from crawlies.creatures.library import builtin_creature
    from crawlies.creatures.spec import validate_spec

    spec = builtin_creature("worm-2d")
    bad = dataclasses.replace(spec, muscles=(spec.bones[0], *spec.muscles[1:]))
    with pytest.raises(CreatureFormatError, match=r"muscle 0: field 'type': expected a Muscle, got 'Bone'"):
        validate_spec(bad)
