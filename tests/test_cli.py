"""The command line: help everywhere, readable output, one-line errors with non-zero exit codes."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from crawlies.cli import COMMANDS, main
from crawlies.creatures.trajectory import Trajectory


def _run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("command", [c for c in COMMANDS if c not in ("compare", "export")])
def test_every_command_has_help(command):
    """`crawlies COMMAND --help` exits 0 and describes the command."""
    res = subprocess.run([sys.executable, "-m", "crawlies", command, "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "usage:" in res.stdout


def test_creatures_list_shows_every_builtin(capsys):
    """`creatures list` prints one row per built-in creature."""
    from crawlies.creatures.format import list_creatures

    code, out, _ = _run(capsys, "creatures", "list")
    assert code == 0
    for entry in list_creatures():
        assert entry.name in out


def test_creatures_show_and_validate(capsys, tmp_path):
    """`creatures show` summarises a creature; `validate` accepts a saved file and rejects a broken one."""
    from crawlies.creatures.format import load_creature, save_creature

    code, out, _ = _run(capsys, "creatures", "show", "crab-3d")
    assert code == 0 and "claws 6" in out
    good = save_creature(load_creature("worm-2d"), tmp_path / "worm.toml")
    assert _run(capsys, "creatures", "validate", str(good))[0] == 0
    bad = tmp_path / "bad.toml"
    bad.write_text(good.read_text().replace("mass = ", "mass = -", 1))
    code, _, err = _run(capsys, "creatures", "validate", str(bad))
    assert code == 2 and err.count("\n") == 1 and "bad.toml" in err and "mass" in err


def test_creatures_show_reports_force_and_torque_caps(capsys, tmp_path):
    """A file with capped muscles shows how many and how strong; one without says nothing of caps."""
    from dataclasses import replace

    from crawlies.creatures.format import load_creature, save_creature

    worm = load_creature("worm-2d")
    muscles = tuple(replace(m, max_force=40.0 if k % 2 else 25.0) for k, m in enumerate(worm.muscles[:3]))
    path = save_creature(replace(worm, muscles=muscles + worm.muscles[3:]), tmp_path / "weak.toml")
    code, out, _ = _run(capsys, "creatures", "show", str(path))
    assert code == 0 and f"muscle force caps: 3 of {len(worm.muscles)}, 25–40 N" in out
    assert "torque caps" not in out
    assert "caps" not in _run(capsys, "creatures", "show", "worm-2d")[1]


def test_evolve_with_muscle_caps_stores_the_capped_creature_and_resumes_and_replays(capsys, tmp_path):
    """--muscle-caps F evolves NAME-capsF, every muscle capped at F × its isometric strength; the run directory
    holds that creature, so a plain --resume continues it and replay matches; bad uses are one-line errors."""
    from crawlies.creatures.format import load_creature, read_creature_file

    out = tmp_path / "run"
    base = ["evolve", "--creature", "worm-2d", "--population", "6", "--seconds", "0.3", "--device", "cpu"]
    code, stdout, _ = _run(capsys, *base, "--generations", "1", "--muscle-caps", "0.5", "--out", str(out))
    assert code == 0 and "worm-2d-caps0.5 / walk / opcodes" in stdout
    stored = read_creature_file(out / "creature.toml")
    worm = load_creature("worm-2d")
    assert stored.name == "worm-2d-caps0.5"
    assert [m.max_force for m in stored.muscles] == [0.5 * m.isometric_force for m in worm.muscles]
    assert _run(capsys, "evolve", "--resume", "--out", str(out), "--generations", "2")[0] == 0
    code, stdout, _ = _run(capsys, "replay", str(out))
    assert code == 0 and "matches the logged fitness" in stdout
    for bad, says in ((["--muscle-caps", "0"], "positive fraction"), (["--muscle-caps", "nan"], "positive fraction")):
        code, _, err = _run(capsys, *base, *bad, "--out", str(tmp_path / "bad"))
        assert code == 2 and err.count("\n") == 1 and says in err
    code, _, err = _run(capsys, "evolve", "--muscle-caps", "1", "--out", str(tmp_path / "bad"))
    assert code == 2 and "expected --creature" in err


def test_creatures_validate_and_show_give_the_stable_time_step(capsys, tmp_path):
    """`validate` exits 1 for a valid file whose stiffest bone the 1 ms step cannot integrate, naming the bone,
    and accepts it at a step small enough (`--dt`); `show` prints the stable step of a built-in creature."""
    from crawlies.creatures.format import load_creature, save_creature

    code, out, _ = _run(capsys, "creatures", "show", "quadruped-3d")
    assert code == 0 and "time step: stable step up to about 0.00286 s (2.86× the time step of 0.001 s)" in out
    good = save_creature(load_creature("worm-2d"), tmp_path / "worm.toml")
    code, out, _ = _run(capsys, "creatures", "validate", str(good))
    assert code == 0 and "stable step up to about 0.00381 s" in out
    stiff = tmp_path / "stiff.toml"
    text = good.read_text()
    assert "stiffness = 1250.0000000000002" in text  # bone 0's, the file's first
    stiff.write_text(text.replace("stiffness = 1250.0000000000002", "stiffness = 1e12", 1))
    code, out, err = _run(capsys, "creatures", "validate", str(stiff))
    assert code == 1 and "valid (worm-2d" in out
    assert err.count("\n") == 1 and "unstable" in err and "bone 0 (nodes 0-1)" in err and "3.16e-07 s" in err
    assert _run(capsys, "creatures", "validate", str(stiff), "--dt", "3e-7")[0] == 0
    code, _, err = _run(capsys, "creatures", "validate", str(good), "--dt", "0.5")
    assert code == 2 and "--dt" in err and err.count("\n") == 1


def test_unknown_creature_is_one_line_error(capsys):
    """An unknown creature name gives a one-line error listing what exists, exit code 2."""
    code, _, err = _run(capsys, "simulate", "no-such-creature", "--seconds", "0.1")
    assert code == 2 and err.startswith("crawlies: error:") and err.count("\n") == 1


def test_simulate_writes_a_loadable_trajectory(capsys, tmp_path):
    """`simulate` writes a trajectory file that loads back with the creature and the right frame count."""
    out = tmp_path / "traj.npz"
    code, text, _ = _run(capsys, "simulate", "inchworm-2d", "--seconds", "0.5", "--actuate", "random",
                         "--fps", "50", "--out", str(out), "--device", "cpu")
    assert code == 0 and "inchworm-2d" in text
    traj = Trajectory.load(out)
    assert traj.frame_count == 26 and traj.creature.name == "inchworm-2d"
    assert np.all(np.isfinite(traj.positions))


@pytest.mark.parametrize("argv", [
    ("simulate", "worm-2d", "--seconds", "-1"),
    ("simulate", "worm-2d", "--fps", "0"),
    ("render", "missing.npz", "--out", "x.mp4"),
    ("show", "worm-2d", "--out", "pose.jpg"),
    ("evolve", "--creature", "worm-2d", "--task", "jump", "--loop-weight", "5", "--out", "/tmp/crawlies-never"),
    ("evolve", "--creature", "worm-2d", "--loop-weight", "-1", "--out", "/tmp/crawlies-never"),
    ("evolve", "--creature", "worm-2d", "--robust", "-1", "--out", "/tmp/crawlies-never"),
    ("evolve", "--creature", "worm-2d", "--robust", "4", "--robust-sigma", "0", "--out", "/tmp/crawlies-never"),
    ("evolve", "--creature", "worm-2d", "--robust-sigma", "0.01", "--out", "/tmp/crawlies-never"),
])
def test_bad_input_is_one_line_error(capsys, argv):
    """Impossible parameters and missing files are reported in one line with exit code 2."""
    code, _, err = _run(capsys, *argv)
    assert code == 2 and err.startswith("crawlies: error:") and err.count("\n") == 1


def test_no_traceback_for_bad_flags():
    """Unknown flags end with a one-line message, never a traceback."""
    res = subprocess.run([sys.executable, "-m", "crawlies", "simulate", "worm-2d", "--bogus"],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "Traceback" not in res.stderr and "--bogus" in res.stderr


def test_render_plays_back_an_exported_clip(capsys, tmp_path):
    """`crawlies render clip.glb` re-renders an exported glTF clip into a decodable MP4."""
    import imageio.v3 as iio

    traj_path, clip, video = tmp_path / "t.npz", tmp_path / "clip.glb", tmp_path / "clip.mp4"
    assert _run(capsys, "simulate", "worm-2d", "--seconds", "0.5", "--actuate", "random", "--out", str(traj_path),
                "--device", "cpu")[0] == 0
    assert _run(capsys, "export", str(traj_path), "--out", str(clip))[0] == 0
    assert _run(capsys, "render", str(clip), "--out", str(video), "--size", "160x120", "--no-shadows")[0] == 0
    frames = iio.imread(video)
    assert frames.shape[0] >= 15 and frames.shape[1:] == (120, 160, 3)


def test_a_machine_that_cannot_render_gets_one_line_naming_the_fix(capsys, tmp_path, monkeypatch):
    """RenderError (no OpenGL libraries, an unusable PyOpenGL) ends a command with its one-line message and
    exit code 1, not a traceback."""
    import crawlies.render.frame as frame
    from crawlies.render import RenderError

    def cannot():
        raise RenderError("crawlies.render: cannot load OpenGL (test). on Debian/Ubuntu: apt-get install -y libegl1")

    monkeypatch.setattr(frame, "load_backend", cannot)
    code, _, err = _run(capsys, "show", "worm-2d", "--out", str(tmp_path / "pose.png"))
    assert code == 1
    assert err.strip() == "crawlies: error: crawlies.render: cannot load OpenGL (test). on Debian/Ubuntu: " \
                          "apt-get install -y libegl1"
    assert not (tmp_path / "pose.png").exists()


def test_doctor_reports_versions_devices_and_a_working_render(capsys):
    """doctor lists every runtime package at its installed version, the CPU device, a rendered frame and ffmpeg,
    and exits 0 on this (set-up) machine."""
    import tomllib
    from importlib import metadata

    from packaging.requirements import Requirement

    from crawlies.commands.doctor import PACKAGES, canonical

    project = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]
    assert {canonical(p) for p in PACKAGES} == {canonical(Requirement(d).name) for d in project["dependencies"]} | {
        "pyopengl"}
    code, out, _ = _run(capsys, "doctor")
    assert code == 0, out
    for name in PACKAGES:
        assert re.search(rf"^  {re.escape(name)} +{re.escape(metadata.version(name))}", out, re.M), name
    assert re.search(r"^  devices +cpu", out, re.M)
    import warp as wp

    from crawlies.kernels.simulate import cuda_unavailable_reason

    assert wp.get_cuda_devices() or f"no CUDA device ({cuda_unavailable_reason()})" in out
    assert re.search(r"^  rendering +ok: a 160x120 frame", out, re.M) and re.search(r"^  video +ok: ", out, re.M)
    assert out.rstrip().endswith("everything crawlies needs works here")


def test_doctor_names_what_is_missing_broken_or_not_the_tested_version(capsys, monkeypatch):
    """A missing package, a render that fails and a version other than constraints.txt's are each reported;
    the first two make the exit code 1, the last is a note."""
    import crawlies.commands.doctor as doctor
    import crawlies.render.frame as frame
    from crawlies.render import RenderError

    tested = doctor.tested_versions()
    assert tested["numpy"] and tested["warp-lang"]  # a source checkout: the pins are found
    real = doctor.installed_version
    monkeypatch.setattr(doctor, "installed_version",
                        lambda name: {"nlopt": None, "numpy": "0.0.1"}.get(name, real(name)))

    def cannot():
        raise RenderError("cannot load OpenGL (test); apt-get install -y libegl1")

    monkeypatch.setattr(frame, "load_backend", cannot)
    code, out, _ = _run(capsys, "doctor")
    assert code == 1
    assert re.search(rf"^  numpy +0\.0\.1 \(tested: {re.escape(tested['numpy'])}\)", out, re.M)
    assert re.search(r"^  nlopt +NOT INSTALLED", out, re.M)
    assert "note: not the tested versions (scripts/constraints.txt, which scripts/setup.sh installs): numpy;" in out
    assert "2 problems:" in out and "  - nlopt is not installed" in out
    assert "  - rendering: cannot load OpenGL (test); apt-get install -y libegl1" in out


def test_doctor_takes_setups_pyopengl_on_python_3_12_as_tested():
    """On Python >= 3.12 setup replaces pyrender's pinned PyOpenGL 3.1.0 with a release that renders there, so
    doctor does not call that an untested version; 3.1.0 itself is still flagged there (it cannot render)."""
    import crawlies.commands.doctor as doctor

    assert doctor._replaced_pyopengl("3.1.10", (3, 12)) and not doctor._replaced_pyopengl("3.1.0", (3, 12))
    assert not doctor._replaced_pyopengl("3.1.10", (3, 11))


def test_native_stderr_is_written_back_less_the_known_notices(capfd, caplog):
    """What native code writes to descriptor 2 inside ``filtered_native_stderr`` reaches stderr, except the
    lines it names, which go to the debug log."""
    import logging
    import os

    from crawlies.kernels.simulate import NATIVE_NOTICES, filtered_native_stderr

    caplog.set_level(logging.DEBUG, logger="crawlies.kernels.simulate")
    with filtered_native_stderr():
        os.write(2, f"{NATIVE_NOTICES[0]} GPU execution will not be available.\nWarp CUDA error: kept\n".encode())
    err = capfd.readouterr().err
    assert "Warp CUDA error: kept" in err and NATIVE_NOTICES[0] not in err
    assert any(NATIVE_NOTICES[0] in r.getMessage() for r in caplog.records)
    with filtered_native_stderr(drop=()):
        os.write(2, f"{NATIVE_NOTICES[0]}\n".encode())
    assert NATIVE_NOTICES[0] in capfd.readouterr().err


def test_a_command_opens_without_warp_noise():
    """Initialising Warp prints nothing, GPU or not (on a machine without an NVIDIA driver Warp's native
    library used to open every command with a warning line)."""
    code = "from crawlies.kernels.simulate import resolve_device; print(resolve_device(None))"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() in ("cpu", "cuda:0") and res.stderr == "", res.stderr


def test_asking_for_cuda_without_it_says_so():
    """``--device cuda`` where Warp sees no GPU names the devices there are and says why."""
    import warp as wp

    from crawlies.kernels.simulate import resolve_device

    if wp.is_cuda_available():
        pytest.skip("a CUDA device is present")
    with pytest.raises(ValueError, match=r"expected one of \['cpu'\], got 'cuda:0'; no CUDA device is available"):
        resolve_device("cuda")


def test_the_reason_for_no_cuda_is_read_from_warps_runtime():
    """No CUDA in the build, no driver, or a driver without a GPU: each gets its own words (doctor and the
    --device error use them)."""
    from types import SimpleNamespace

    from crawlies.kernels.simulate import cuda_unavailable_reason

    assert cuda_unavailable_reason(SimpleNamespace(is_cuda_enabled=False)) == "this Warp build has no CUDA support"
    assert cuda_unavailable_reason(SimpleNamespace(is_cuda_enabled=True, driver_version=None)) == (
        "Warp found no NVIDIA driver")
    assert cuda_unavailable_reason(SimpleNamespace(is_cuda_enabled=True, driver_version=(13, 0))) == (
        "the NVIDIA driver (13.0) reports no GPU")
