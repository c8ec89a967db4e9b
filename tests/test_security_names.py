"""A creature's name is data: it never reaches generated source, and only an inert character set is accepted.

Issue 28, item 1: the unrolled kernel's generated source embedded ``spec.name`` inside a docstring and then
``exec``-ed it, so a name containing three quotes ran code from a shared creature file or ``best.json``.
"""

from __future__ import annotations

import dataclasses
import json

import pytest

from crawlies.creatures.format import load_creature, spec_from_dict, spec_to_dict
from crawlies.creatures.spec import NAME_PATTERN, CreatureFormatError
from crawlies.kernels.backends.unrolled import kernel_source, unrolled_kernel
from crawlies.kernels.control import CONTROL_CPG, CONTROL_OPCODES, CONTROL_TREES

PAYLOAD = 'x"""\nimport os; os.system("touch /tmp/crawlies-pwned")\n"""'

HOSTILE_NAMES = [
    PAYLOAD,
    "../../etc/passwd",
    "/abs/path",
    "a/b",
    "a\\b",
    "",
    " leading-space",
    "-dash-first",
    ".hidden",
    "quote'name",
    'dq"name',
    "new\nline",
    "tab\tname",
    "nul\x00name",
    "surrogate\udc80",
    "ünïcode",
    "x" * 65,
    "{brace}",
    "semi;colon",
    "$(shell)",
]


@pytest.mark.parametrize("name", HOSTILE_NAMES, ids=range(len(HOSTILE_NAMES)))
def test_hostile_creature_name_is_refused_by_the_loader(name):
    """A creature file whose name is outside the documented character set is refused with a named error."""
    data = spec_to_dict(load_creature("worm-2d"))
    data["name"] = name
    with pytest.raises(CreatureFormatError, match="field 'name'"):
        spec_from_dict(data, source="evil.toml")


@pytest.mark.parametrize("name", ["../x", 'a"""b', "a b"])
def test_hostile_element_name_is_refused(name):
    """Element (node, muscle) names follow the same character set as the creature's."""
    data = spec_to_dict(load_creature("worm-2d"))
    data["nodes"][0]["name"] = name
    with pytest.raises(CreatureFormatError, match=r"node 0.*field 'name'"):
        spec_from_dict(data, source="evil.toml")


@pytest.mark.parametrize("name", ["worm-2d", "quadruped-3d-caps0.5", "My_Creature.v2", "a", "9" * 64])
def test_ordinary_names_are_accepted(name):
    """Names of the documented set, as the built-ins and `--muscle-caps` produce them, load."""
    data = spec_to_dict(load_creature("worm-2d"))
    data["name"] = name
    assert spec_from_dict(data).name == name
    assert NAME_PATTERN.fullmatch(name)


@pytest.mark.parametrize("kind", [CONTROL_CPG, CONTROL_OPCODES, CONTROL_TREES])
def test_generated_source_carries_no_name(kind):
    """Even a spec that bypassed validation puts no part of its name into the unrolled kernel's source."""
    spec = dataclasses.replace(load_creature("worm-2d"), name=PAYLOAD)
    src = kernel_source(spec, "rollout_test", kind)
    assert "touch" not in src and "crawlies-pwned" not in src and PAYLOAD not in src
    assert kernel_source(load_creature("worm-2d"), "rollout_test", kind) == src


def test_unrolled_kernel_of_unvalidated_hostile_spec_runs_no_code(tmp_path, monkeypatch):
    """Building the unrolled kernel for a hostile name executes nothing from it (the old source ran os.system)."""
    import os

    calls: list[str] = []
    monkeypatch.setattr(os, "system", lambda cmd: calls.append(cmd) or 0)
    spec = dataclasses.replace(load_creature("worm-2d"), name=PAYLOAD)
    unrolled_kernel(spec, CONTROL_CPG)
    assert calls == []


def test_hostile_name_in_best_json_is_refused(tmp_path, capsys, monkeypatch):
    """A real best.json whose embedded creature was given a hostile name is refused by replay, naming the field."""
    import os

    from crawlies.cli import main

    calls: list[str] = []
    monkeypatch.setattr(os, "system", lambda cmd: calls.append(cmd) or 0)
    run = tmp_path / "run"
    argv = ["evolve", "--creature", "worm-2d", "--population", "4", "--generations", "1", "--seconds", "0.05",
            "--device", "cpu", "--out", str(run)]
    assert main(argv) == 0
    best = json.loads((run / "best.json").read_text())
    best["creature"]["name"] = PAYLOAD
    (run / "best.json").write_text(json.dumps(best))
    capsys.readouterr()
    assert main(["replay", str(run / "best.json")]) == 2
    err = capsys.readouterr().err
    assert "field 'name'" in err and err.count("\n") == 1
    assert calls == []
