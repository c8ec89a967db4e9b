"""Outputs stay where the user named them and are never replaced unasked or left half-written; every size and
count a flag, a config file, a run directory or the API gives is checked before anything is allocated.

Issue 28, items 2 and 3 (the command line and the API behind it). "Before anything is allocated" is proved by
replacing the allocation points (the GA's first population, the evaluator, the nudged copies, the clip's key
samples, the frame plan, the islands, a seed range) with functions that fail the test if they are reached.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from crawlies.cli import main
from crawlies.creatures.format import load_creature
from crawlies.creatures.limits import LIMITS, InputLimitError
from crawlies.creatures.trajectory import Trajectory

PRECIOUS = b"precious: not to be replaced unasked"


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def _reached(what: str):
    def fail(*args, **kwargs):
        raise AssertionError(f"{what} was reached: the refusal came after allocation began")

    return fail


@pytest.fixture
def no_allocation(monkeypatch):
    """Every place a population, a batch of worlds, copies, keys or frames are allocated fails the test."""
    import crawlies.commands.compare as compare_cli
    import crawlies.distributed as distributed
    import crawlies.optim.compare as compare
    import crawlies.optim.genomes as genomes
    import crawlies.render.gltf_export as gltf_export
    import crawlies.render.video as video
    from crawlies.kernels.evaluate import Evaluator
    from crawlies.optim.ga import GeneticAlgorithm

    monkeypatch.setattr(GeneticAlgorithm, "_ask", _reached("the GA's population"))
    monkeypatch.setattr(Evaluator, "evaluate", _reached("Evaluator.evaluate"))
    monkeypatch.setattr(Evaluator, "replay", _reached("Evaluator.replay"))
    monkeypatch.setattr(genomes, "perturbed_copies", _reached("perturbed_copies"))
    monkeypatch.setattr(distributed, "island_pool", _reached("the islands"))
    monkeypatch.setattr(compare, "compare", _reached("the comparison"))
    monkeypatch.setattr(gltf_export, "clip_samples", _reached("the clip's key samples"))
    monkeypatch.setattr(video, "plan_frames", _reached("the frame plan"))
    monkeypatch.setattr(video, "FrameRenderer", _reached("the renderer"))

    def small_range(*args):
        r = range(*args)
        if len(r) > LIMITS.seeds:
            raise AssertionError(f"a range of {len(r):,} seeds was expanded")
        return r

    monkeypatch.setattr(compare_cli, "range", small_range, raising=False)


@pytest.fixture
def traj() -> Trajectory:
    """One second of a worm-2d swaying at 30 frames per second (no simulation needed)."""
    spec = load_creature("worm-2d")
    times = np.arange(31) / 30.0
    sway = 0.01 * np.sin(2 * np.pi * times)[:, None, None] * np.array([1.0, 0.0, 0.0])
    positions = spec.rest_positions[None] + sway
    muscles = np.ones((31, len(spec.muscles)))
    return Trajectory(times=times, positions=positions, muscle_length=muscles, muscle_command=0 * muscles,
                      claw_grip=np.zeros((31, 0)), creature=spec)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A finished tiny run directory (its best.json to replay)."""
    from crawlies import evolve

    out = tmp_path_factory.mktemp("run") / "run"
    evolve("worm-2d", population=4, generations=0, seconds=0.05, device="cpu", out=out)
    return out


# -- item 2: outputs go where the user named them ---------------------------------------------------------------
@pytest.mark.parametrize("name", ["../../escape", "/tmp/crawlies-absolute", "a/b", ".hidden", "..", "x/../../y"])
def test_show_without_out_writes_a_plain_name_into_the_current_directory(monkeypatch, tmp_path, capsys, name):
    """`show FILE` without --out writes <name>.png into the current directory, whatever path the name spells."""
    import crawlies.creatures.format as fmt
    import crawlies.render as render

    hostile = dataclasses.replace(load_creature("worm-2d"), name=name)  # as a loader that let it through would
    monkeypatch.setattr(fmt, "load_creature", lambda _: hostile)
    written = []

    def fake_render_pose(spec, out, **kwargs):
        written.append(Path(out))
        Path(out).write_bytes(b"png")
        return Path(out)

    monkeypatch.setattr(render, "render_pose", fake_render_pose)
    cwd = tmp_path / "deep" / "cwd"
    cwd.mkdir(parents=True)
    monkeypatch.chdir(cwd)
    assert _run(capsys, "show", "evil.toml")[0] == 0
    (out,) = written
    assert out.parent == Path(".") and out.suffix == ".png" and not out.name.startswith(".")
    assert [p.name for p in cwd.iterdir()] == [out.name]
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == [
        "deep", "deep/cwd", f"deep/cwd/{out.name}"]


_REFUSED_OUTPUTS = {
    "simulate": lambda out: ["simulate", "worm-2d", "--seconds", "0.05", "--out", out],
    "replay": lambda out: ["replay", "missing/best.json", "--out", out],
    "export": lambda out: ["export", "missing.npz", "--out", out],
    "render": lambda out: ["render", "missing.npz", "--out", out],
    "show": lambda out: ["show", "worm-2d", "--out", out],
}


@pytest.mark.parametrize(("command", "suffix"), [("simulate", ".npz"), ("replay", ".npz"), ("export", ".glb"),
                                                 ("export", ".gltf"), ("render", ".mp4"), ("render", ".gif"),
                                                 ("render", ".png"), ("show", ".png")])
def test_existing_output_is_refused_without_overwrite(monkeypatch, tmp_path, capsys, command, suffix):
    """An existing --out file is refused in one line naming it and --overwrite (exit 2), before any input is read."""
    import crawlies.creatures.format as fmt

    monkeypatch.setattr(fmt, "load_creature", _reached("the creature"))
    out = tmp_path / f"precious{suffix}"
    out.write_bytes(PRECIOUS)
    code, _, err = _run(capsys, *_REFUSED_OUTPUTS[command](str(out)))
    assert (code, err) == (2, f"crawlies: error: {out} exists; pass --overwrite to replace it\n")
    assert out.read_bytes() == PRECIOUS


def test_show_default_output_is_refused_when_it_exists(monkeypatch, tmp_path, capsys):
    """`show NAME` with no --out does not replace an existing NAME.png either."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "worm-2d.png").write_bytes(PRECIOUS)
    code, _, err = _run(capsys, "show", "worm-2d", "--size", "64x48")
    assert (code, err) == (2, "crawlies: error: worm-2d.png exists; pass --overwrite to replace it\n")
    assert (tmp_path / "worm-2d.png").read_bytes() == PRECIOUS


def test_overwrite_replaces_the_output(tmp_path, capsys, traj):
    """With --overwrite an existing output is replaced by a complete, loadable file."""
    from crawlies.render.gltf_export import trajectory_from_gltf

    npz, glb = tmp_path / "traj.npz", tmp_path / "clip.glb"
    npz.write_bytes(PRECIOUS)
    glb.write_bytes(PRECIOUS)
    assert _run(capsys, "simulate", "worm-2d", "--seconds", "0.05", "--out", str(npz), "--device", "cpu",
                "--overwrite")[0] == 0
    assert Trajectory.load(npz).creature.name == "worm-2d"
    traj.save(tmp_path / "sway.npz")
    assert _run(capsys, "export", str(tmp_path / "sway.npz"), "--out", str(glb), "--overwrite")[0] == 0
    assert trajectory_from_gltf(glb).frame_count == 31
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.glb", "sway.npz", "traj.npz"]  # no temp file left


def _full_disk(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_failed_trajectory_write_keeps_the_old_file(monkeypatch, tmp_path, traj):
    """A trajectory write that fails half-way (a full disk) leaves the old file intact and no temp file."""
    path = tmp_path / "traj.npz"
    path.write_bytes(PRECIOUS)

    def half_then_full(fh, **arrays):
        fh.write(b"PK\x03\x04 half a zip")
        _full_disk()

    monkeypatch.setattr(np, "savez_compressed", half_then_full)
    with pytest.raises(OSError, match="No space left"):
        traj.save(path)
    assert path.read_bytes() == PRECIOUS and os.listdir(tmp_path) == ["traj.npz"]


@pytest.mark.parametrize(("suffix", "serialiser"), [(".glb", "save_to_bytes"), (".gltf", "gltf_to_json")])
def test_a_failed_clip_export_keeps_the_old_file(monkeypatch, tmp_path, traj, suffix, serialiser):
    """A clip whose serialisation fails (it left a 0-byte file) keeps the old file, and so does a failed rename."""
    import pygltflib

    from crawlies.render.gltf_export import export_gltf

    path = tmp_path / f"clip{suffix}"
    path.write_bytes(PRECIOUS)
    with monkeypatch.context() as m:
        m.setattr(pygltflib.GLTF2, serialiser, _full_disk)
        with pytest.raises(OSError, match="No space left"):
            export_gltf(traj, path)
    assert path.read_bytes() == PRECIOUS and os.listdir(tmp_path) == [path.name]
    with monkeypatch.context() as m:
        m.setattr(os, "replace", _full_disk)
        with pytest.raises(OSError, match="No space left"):
            export_gltf(traj, path)
    assert path.read_bytes() == PRECIOUS and os.listdir(tmp_path) == [path.name]


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_an_interrupted_video_keeps_the_old_file(tmp_path, suffix):
    """A video cut off mid-stream (Ctrl-C, a failed frame) leaves the old file and no temp file, not a stub."""
    from crawlies.render.video import _VideoSink

    path = tmp_path / f"best{suffix}"
    path.write_bytes(PRECIOUS)
    with pytest.raises(KeyboardInterrupt), _VideoSink(path, 30) as sink:
        for k in range(3):
            sink.append(np.full((32, 48, 3), 40 * k, np.uint8))
        raise KeyboardInterrupt
    assert path.read_bytes() == PRECIOUS and os.listdir(tmp_path) == [path.name]


def test_a_finished_video_replaces_the_old_file(tmp_path):
    """A video that ends normally is renamed onto the old file and decodes to every frame."""
    import imageio.v3 as iio

    from crawlies.render.video import _VideoSink

    path = tmp_path / "best.mp4"
    path.write_bytes(PRECIOUS)
    with _VideoSink(path, 30) as sink:
        for k in range(5):
            sink.append(np.full((31, 47, 3), 40 * k, np.uint8))
    assert iio.imread(path).shape == (5, 32, 48, 3) and os.listdir(tmp_path) == ["best.mp4"]


def test_a_failed_png_write_keeps_the_old_file(monkeypatch, tmp_path):
    """A PNG encoder that fails after writing part of its file leaves the old PNG and no temp file."""
    import imageio.v3 as iio

    from crawlies.render.video import _write_png

    path = tmp_path / "pose.png"
    path.write_bytes(PRECIOUS)

    def partial(target, image, **kwargs):
        Path(target).write_bytes(b"\x89PNG half")
        _full_disk()

    monkeypatch.setattr(iio, "imwrite", partial)
    with pytest.raises(OSError, match="No space left"):
        _write_png(path, np.zeros((16, 16, 3), np.uint8))
    assert path.read_bytes() == PRECIOUS and os.listdir(tmp_path) == ["pose.png"]


def test_demo_rerun_rewrites_its_own_outputs(tmp_path, capsys):
    """A demo run again in its run directory continues it and rewrites its own best.mp4 and fitness.png."""
    out = tmp_path / "demo"
    argv = ["demo", "--quick", "--out", str(out), "--generations", "1", "--population", "4", "--seconds", "0.2",
            "--device", "cpu"]
    assert main(argv) == 0
    for name in ("best.mp4", "fitness.png"):  # stale stand-ins: the rerun must replace them, not keep them
        (out / name).write_bytes(b"stale")
    assert main(argv) == 0
    assert all((out / name).read_bytes()[:5] != b"stale" and (out / name).stat().st_size > 1000
               for name in ("best.mp4", "fitness.png"))
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
    capsys.readouterr()


# -- item 3: sizes and counts checked before allocation ---------------------------------------------------------
@pytest.mark.parametrize(("argv", "flag", "limit"), [
    (["evolve", "--creature", "worm-2d", "--population", "1000000000"], "--population", f"{LIMITS.population:,}"),
    (["evolve", "--creature", "worm-2d", "--population", "10000000"], "--population", f"{LIMITS.population:,}"),
    (["evolve", "--creature", "worm-2d", "--islands", "1000000000"], "--islands", f"{LIMITS.islands:,}"),
    (["evolve", "--creature", "worm-2d", "--islands", "2", "--migrants", "1000000000"], "--migrants",
     f"{LIMITS.population:,}"),
    (["evolve", "--creature", "worm-2d", "--generations", "1000000000000"], "--generations", f"{LIMITS.generations:,}"),
    (["demo", "--population", "1000000000"], "--population", f"{LIMITS.population:,}"),
    (["replay", "missing/best.json", "--perturb", "1000000000"], "--perturb", f"{LIMITS.perturb:,}"),
    (["replay", "missing/best.json", "--fps", "1e9"], "--fps", f"{LIMITS.fps:g}"),
    (["export", "missing.npz", "--out", "clip.glb", "--fps", "1e9"], "--fps", f"{LIMITS.fps:g}"),
    (["export", "missing.npz", "--out", "clip.glb", "--seconds", "1e9"], "--seconds", f"{LIMITS.seconds:g}"),
    (["render", "missing.npz", "--out", "x.mp4", "--fps", "1e9"], "--fps", f"{LIMITS.fps:g}"),
    (["simulate", "worm-2d", "--seconds", "1e6"], "--seconds", f"{LIMITS.seconds:g}"),
    (["simulate", "worm-2d", "--fps", "1e9"], "--fps", f"{LIMITS.fps:g}"),
    (["compare", "--out", "cmp", "--seeds", "0-1000000000"], "--seeds", f"{LIMITS.seeds:,}"),
    (["compare", "--out", "cmp", "--seeds", "0-9999,20000-29999"], "--seeds", f"{LIMITS.seeds:,}"),
    (["compare", "--out", "cmp", "--budget", "100000000000"], "--budget", f"{LIMITS.budget:,}"),
    (["compare", "--out", "cmp", "--workers", "1000000"], "--workers", f"{LIMITS.workers:,}"),
    (["compare", "--out", "cmp", "--checkpoints", "1000000000"], "--checkpoints", f"{LIMITS.checkpoints:,}"),
    (["compare", "--out", "cmp", "--robustness-copies", "1000000000"], "--robustness-copies", f"{LIMITS.perturb:,}"),
], ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_flags_past_their_limit_are_refused_before_allocation(monkeypatch, tmp_path, capsys, no_allocation, argv,
                                                              flag, limit):
    """A flag past its limit ends in one line naming the flag and the limit (exit 2), before any allocation."""
    import crawlies.creatures.format as fmt

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(fmt, "load_creature", _reached("the creature"))
    code, _, err = _run(capsys, *argv)
    assert code == 2 and err.count("\n") == 1
    assert err.startswith(f"crawlies: error: {flag}: ") and f"past the limit of {limit}" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("config", "needle"), [
    ("population = 10000000\n", "cfg.toml: population: 10,000,000 is past the limit of 1,000,000"),
    ("[islands]\ncount = 1000000000\n", "IslandConfig.count: 1,000,000,000 is past the limit of 4,096"),
    ("[islands]\ncount = 2\nmigration_interval = 1000000000000\n", "migration_interval: 1,000,000,000,000 is past"),
    ("[opcodes]\nmax_ops = 1000000000\n", "cfg.toml: [opcodes].max_ops: 1,000,000,000 is past the limit of 4,096"),
    ("population = 10000\n[islands]\ncount = 4000\n", "40,000,000 individuals is past the limit of 1,000,000"),
    ("seconds = 100000.0\n", "cfg.toml: seconds: 100000 is past the limit of 3600"),
    ("seconds = 3000.0\n[sim]\ndt = 1e-5\n", "steps (seconds / [sim] dt): 300,000,000 is past the limit"),
    ('task = {name = "walk", robust_copies = 64}\npopulation = 100000\n', "6,500,000 worlds per evaluation"),
])
def test_config_file_values_are_checked_like_flags(monkeypatch, tmp_path, capsys, no_allocation, config, needle):
    """The same sizes from `evolve --config FILE.toml` are refused in one line naming the file and field."""
    monkeypatch.chdir(tmp_path)
    Path("cfg.toml").write_text(config)
    code, _, err = _run(capsys, "evolve", "--creature", "worm-2d", "--config", "cfg.toml", "--device", "cpu",
                        "--out", "run", "--quiet")
    assert code == 2 and err.count("\n") == 1 and needle in err
    assert not Path("run").exists()


def test_a_run_directory_config_is_checked_on_resume(tmp_path, capsys, run_dir, no_allocation):
    """A shared run directory whose config.toml asks for a huge population is refused on --resume, naming it."""
    run = tmp_path / "shared"
    shutil.copytree(run_dir, run)
    config = run / "config.toml"
    config.write_text(config.read_text().replace("population = 4\n", "population = 100000000\n", 1))
    code, _, err = _run(capsys, "evolve", "--resume", "--out", str(run), "--quiet")
    assert code == 2 and f"{config}: population: 100,000,000 is past the limit" in err


@pytest.mark.parametrize(("kwargs", "needle"), [
    ({"population": 10**7}, "evolve: population: 10,000,000 is past the limit"),
    ({"islands": 10**9}, "IslandConfig.count"),
    ({"generations": 10**12}, "evolve: generations"),
    ({"seconds": 1e5}, "evolve: seconds"),
])
def test_the_evolve_api_is_protected_too(no_allocation, kwargs, needle):
    """`crawlies.evolve(...)` refuses the same sizes as the command line, before any population exists."""
    from crawlies import evolve

    with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        evolve("worm-2d", device="cpu", **kwargs)


def test_a_recording_too_large_is_refused_with_the_gib_needed_before_the_first_generation(
        monkeypatch, tmp_path, capsys, no_allocation):
    """A loop term's recorded poses that the free memory cannot hold are refused with the GiB needed, before the
    first population is made (not after it, at the first evaluation)."""
    import crawlies.kernels.backends.contract as rollout

    monkeypatch.setattr(rollout, "available_host_memory", lambda: 10**6)
    code, _, err = _run(capsys, "evolve", "--creature", "worm-2d", "--loop-weight", "40", "--population", "64",
                        "--device", "cpu", "--out", str(tmp_path / "run"), "--quiet")
    assert code == 2 and err.count("\n") == 1 and "loop scoring:" in err and "GiB" in err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(("kwargs", "needle"), [
    ({"perturb": 10**9}, "replay: perturb: 1,000,000,000 is past the limit of 100,000"),
    ({"fps": 1e9}, "replay: fps: 1e[+]09 is past the limit of 1000"),
])
def test_the_replay_api_refuses_copies_and_rates(run_dir, no_allocation, kwargs, needle):
    """`crawlies.replay` refuses too many nudged copies or too high a recording rate before simulating."""
    from crawlies import replay

    with pytest.raises(InputLimitError, match=needle):
        replay(run_dir, device="cpu", **kwargs)


def test_a_shared_best_json_with_a_huge_duration_is_refused(tmp_path, run_dir, no_allocation):
    """A best.json whose evaluated seconds are past the limit is refused naming the file, before simulating."""
    from crawlies import replay

    best = tmp_path / "best.json"
    doc = json.loads((run_dir / "best.json").read_text())
    best.write_text(json.dumps({**doc, "seconds": 1e5}))
    with pytest.raises(InputLimitError, match=f"{best}: seconds: 100000 is past the limit of 3600"):
        replay(best, device="cpu")


@pytest.mark.parametrize(("table", "needle"), [
    ({"seeds": list(range(LIMITS.seeds + 1))}, "compare: seeds: 10,001 is past the limit of 10,000"),
    ({"budget": 10**11}, "compare: budget"),
    ({"workers": 10**6}, "compare: workers"),
    ({"checkpoints": 10**9}, "compare: checkpoints"),
    ({"robustness_copies": 10**9}, "compare: robustness_copies"),
    ({"seconds": 1e6}, "compare: seconds"),
    ({"ga": {"population": 10**8}}, r"compare: \[ga\].population: 100,000,000 is past the limit"),
    ({"optimizers": ["hybrid"], "hybrid": {"refine_count": 10**8}}, r"\[hybrid\].refine_count"),
    ({"optimizers": ["cmaes"], "cmaes": {"population": 10**8}}, r"\[cmaes\].population"),
])
def test_compare_config_values_are_checked(table, needle):
    """A comparison's sizes, from a TOML table or the API, are refused when the config is made."""
    from crawlies.optim.compare_config import config_from_table

    with pytest.raises(InputLimitError, match=needle):
        config_from_table({"optimizers": ["ga"], **table})


def test_compare_config_file_is_refused_in_one_line(monkeypatch, tmp_path, capsys):
    """`compare --config FILE.toml` with a size past its limit ends in one line naming the file and field, before
    any run is planned or its directory made."""
    import crawlies.optim.compare as compare

    monkeypatch.setattr(compare, "plan_runs", _reached("the comparison's runs"))
    monkeypatch.chdir(tmp_path)
    Path("cmp.toml").write_text('optimizers = ["ga"]\nbudget = 100000000000\n')
    code, _, err = _run(capsys, "compare", "--config", "cmp.toml", "--out", "cmp")
    assert code == 2 and err == "crawlies: error: cmp.toml: compare: budget: 100,000,000,000 is past the limit of " \
                                "10,000,000\n"
    assert not Path("cmp").exists()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("source", ["/dev/zero", "fifo.toml", "big.toml"])
def test_compare_config_that_is_not_a_bounded_file_is_refused(monkeypatch, tmp_path, capsys, source):
    """`compare --config` of /dev/zero, a FIFO or a file past LIMITS.file_bytes is one line, never an endless read."""
    import crawlies.creatures.textfile as textfile
    import crawlies.optim.compare as compare

    monkeypatch.setattr(compare, "plan_runs", _reached("the comparison's runs"))
    monkeypatch.setattr(textfile, "LIMITS", dataclasses.replace(LIMITS, file_bytes=64))
    monkeypatch.chdir(tmp_path)
    os.mkfifo("fifo.toml")
    Path("big.toml").write_text('optimizers = ["ga"]\n' + "# padding\n" * 10)
    code, _, err = _run(capsys, "compare", "--config", source, "--out", "cmp")
    assert code == 2 and err.count("\n") == 1 and err.startswith(f"crawlies: error: {source}: ")
    assert not Path("cmp").exists()


def test_library_writers_refuse_rates_and_sizes(monkeypatch, tmp_path, traj, no_allocation):
    """export_gltf and render_trajectory refuse a key/frame rate past the limit, FrameRenderer a huge frame."""
    import crawlies.render.frame as frame
    from crawlies.render.frame import FrameRenderer
    from crawlies.render.gltf_export import export_gltf
    from crawlies.render.video import render_trajectory

    with pytest.raises(InputLimitError, match="export: fps"):
        export_gltf(traj, tmp_path / "clip.glb", fps=1e9)
    with pytest.raises(InputLimitError, match="render: fps"):
        render_trajectory(traj, tmp_path / "x.mp4", fps=1e9)
    monkeypatch.setattr(frame, "load_backend", _reached("the OpenGL backend"))
    monkeypatch.setattr(frame, "open_offscreen", _reached("the offscreen buffer"))
    with pytest.raises(InputLimitError, match=f"in \\[16, {LIMITS.image_side}\\] px"):
        FrameRenderer(traj.creature, size=(100_000, 100_000))
    assert list(tmp_path.iterdir()) == []


def test_check_fields_names_the_nested_field():
    """check_fields walks nested config dataclasses and names the dotted field past its limit."""
    from crawlies.creatures.limits import check_fields
    from crawlies.optim.ga import GAConfig
    from crawlies.optim.hybrid import HybridConfig

    check_fields(HybridConfig(), source="ok")
    with pytest.raises(InputLimitError, match=r"^x: \[hybrid\].ga.generations: 100,000,000,000 is past the limit"):
        check_fields(HybridConfig(ga=GAConfig(generations=10**11)), source="x: [hybrid]")
