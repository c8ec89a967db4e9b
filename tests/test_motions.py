"""A motion set: several clips as named animations of one glTF, and `crawlies motions` end to end."""

from __future__ import annotations

import json

import numpy as np
import pygltflib
import pytest

from crawlies.cli import main
from crawlies.creatures.format import load_creature
from crawlies.kernels.simulate import simulate
from crawlies.motions import motion_set, parse_motions
from crawlies.render.gltf_export import MotionClip, build_gltf, build_motion_set, clip_node_positions, write_gltf


def _clip(seed: int, seconds: float = 0.5):
    spec = load_creature("quadruped-3d")
    commands = np.random.default_rng(seed).uniform(-1, 1, (10, spec.channel_count))
    return simulate(spec, controls=[commands], seconds=seconds, device="cpu", record_every=20)[0]


def test_motion_set_holds_each_clip_as_a_named_animation_of_the_same_nodes(tmp_path):
    """Two clips give two named animations over one node tree, each channel keyed by its own clip's times."""
    a, b = _clip(0), _clip(1, seconds=0.3)
    gltf = build_motion_set([MotionClip("walk", a), MotionClip("jump", b)], fps=20.0)
    assert [anim.name for anim in gltf.animations] == ["walk", "jump"]
    single = build_gltf(a, fps=20.0)
    assert len(gltf.nodes) == len(single.nodes)
    targets = [{(c.target.node, c.target.path) for c in anim.channels} for anim in gltf.animations]
    assert targets[0] == targets[1]
    path = write_gltf(gltf, tmp_path / "set.glb")
    loaded = pygltflib.GLTF2.load(str(path))
    assert [anim.name for anim in loaded.animations] == ["walk", "jump"]
    # The first animation still rebuilds the first clip (the single-clip reader reads animation 0).
    _, positions = clip_node_positions(gltf)
    _, expected = clip_node_positions(single)
    np.testing.assert_allclose(positions, expected, atol=1e-6)


@pytest.mark.parametrize(("clips", "match"), [
    ([], "at least one clip"),
    ("mixed", "same creature"),
    ("twice", "names must differ"),
])
def test_motion_set_refuses_bad_clip_lists(clips, match):
    """No clips, clips of two creatures, or two clips of one name are refused with a named error."""
    a = _clip(0)
    if clips == "mixed":
        other = simulate(load_creature("hexapod-3d"), seconds=0.2, device="cpu", record_every=20)[0]
        clips = [MotionClip("walk", a), MotionClip("jump", other)]
    elif clips == "twice":
        clips = [MotionClip("walk", a), MotionClip("walk", a)]
    with pytest.raises(ValueError, match=match):
        build_motion_set(clips)


def test_motions_evolves_and_exports_every_motion(tmp_path):
    """motion_set writes one .glb with an animation per motion, an MP4 and a diagram each, and a summary row each."""
    out = tmp_path / "set"
    result = motion_set("quadruped-3d", out, motions=("walk", "jump"), population=4, generations=1, seconds=2.0,
                        device="cpu", size=(160, 120))
    loaded = pygltflib.GLTF2.load(str(result.glb))
    assert [anim.name for anim in loaded.animations] == ["walk", "jump"]
    for motion in ("walk", "jump"):
        assert (out / f"{motion}.mp4").stat().st_size > 0
        assert (out / "runs" / motion / "best.json").is_file()
        assert 'optimizer = "cmaes"' in (out / "runs" / motion / "config.toml").read_text()  # the gait default
    summary = result.summary.read_text()
    assert "| walk |" in summary and "| jump |" in summary
    rows = json.loads((out / "summary.json").read_text())
    assert [r["motion"] for r in rows] == ["walk", "jump"]
    again = motion_set("quadruped-3d", out, motions=("walk", "jump"), population=4, generations=1, seconds=2.0,
                       device="cpu", size=(160, 120))
    assert [c.fitness for c in again.clips] == [c.fitness for c in result.clips]  # the runs are reused


@pytest.mark.parametrize(("argv", "match"), [
    (["motions", "worm-2d", "--out", "x"], "has no legs"),
    (["motions", "quadruped-2d", "--out", "x", "--motions", "walk,turn-left"], "cannot turn"),
    (["motions", "quadruped-3d", "--out", "x", "--motions", "walk,fly"], "expected distinct names"),
    (["motions", "quadruped-3d", "--out", "x", "--population", "2000000000"], "past the limit"),
])
def test_motions_refuses_what_cannot_work_in_one_line(argv, match, capsys, tmp_path, monkeypatch):
    """A limbless creature, a 2D creature asked to turn, an unknown motion: one error line, exit 2, nothing run."""
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert match in err and err.count("\n") == 1
    assert not (tmp_path / "x" / "runs").exists()


def test_parse_motions():
    """Motion lists parse from text or a sequence; duplicates and empties are refused."""
    assert parse_motions("walk,jump") == ("walk", "jump")
    with pytest.raises(ValueError):
        parse_motions("walk,walk")
    with pytest.raises(ValueError):
        parse_motions("")


def test_motions_restart_stalled_cmaes_searches_of_default_length_only():
    """crawlies motions adds CMA-ES's stagnation restart for runs of the default 250 generations (not for short
    ones, where a restart leaves no time to converge again, nor for other optimizers); the sections it passes are
    ones evolve accepts and records."""
    import tomllib

    from crawlies.evolve import check_config
    from crawlies.motions import GAIT_SECTIONS, RESTART_MIN_GENERATIONS, gait_sections

    assert gait_sections("cmaes", 250) == {"cmaes": GAIT_SECTIONS["cmaes"]}
    assert gait_sections("cmaes", RESTART_MIN_GENERATIONS - 1) == {} and gait_sections("ga", 250) == {}
    cfg = check_config("quadruped-3d", controller="gait", optimizer="cmaes", task="natural-walk",
                       sections=gait_sections("cmaes", 250))
    assert tomllib.loads(cfg.to_toml())["cmaes"]["stagnation"] == 30
