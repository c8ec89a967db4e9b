"""``crawlies doctor``: what this machine runs crawlies with, and whether it can render.

For a bug report, or when a number differs from a colleague's: it prints the interpreter, the versions of
every package crawlies depends on (and, in a source checkout, which differ from the tested ones in
``scripts/constraints.txt``), Warp's devices, and renders one small frame and finds ffmpeg, the two
things a fresh machine most often lacks. Exit 0 when everything crawlies needs works, 1 otherwise.
"""

from __future__ import annotations

import argparse
import platform
import re
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

#: The distributions crawlies imports at run time, as pip names them: pyproject.toml's dependencies (a test keeps
#: the two lists equal) and pyrender's PyOpenGL, which decides whether rendering works.
PACKAGES = ("warp-lang", "numpy", "scipy", "nlopt", "cmaes", "tomli-w", "matplotlib", "pyrender", "PyOpenGL",
            "imageio", "imageio-ffmpeg", "pygltflib")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "doctor",
        help="report versions and devices, and check that rendering works",
        description="Print the Python, package versions (against the tested ones in a source checkout), Warp "
        "devices, and try a small render and ffmpeg. Exit 0 when everything crawlies needs works, 1 if not.",
    )
    p.set_defaults(func=_run)


def canonical(name: str) -> str:
    """A distribution's name as PEP 503 compares them (``tomli_w`` is ``tomli-w``)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def tested_versions(root: Path | None = None) -> dict[str, str]:
    """``canonical name -> version`` pinned by ``scripts/constraints.txt`` (empty outside a source checkout).

    Raises:
        ValueError: a line is not ``NAME==VERSION`` or a package is pinned twice (the message names the line).
    """
    root = root or Path(__file__).resolve().parents[2]
    path = root / "scripts" / "constraints.txt"
    if not path.is_file():
        return {}
    pins: dict[str, str] = {}
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        name, sep, version = (part.strip() for part in line.partition("=="))
        if not (sep and name and version):
            raise ValueError(f"{path}:{number}: expected NAME==VERSION, got {line!r}")
        if canonical(name) in pins:
            raise ValueError(f"{path}:{number}: {name} is pinned twice")
        pins[canonical(name)] = version
    return pins


def installed_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def _replaced_pyopengl(version: str, python: tuple[int, ...] | None = None) -> bool:
    """Whether ``version`` is a PyOpenGL that setup installs over pyrender's pin on ``python`` (default: this
    one), which it does from 3.12 on."""
    from crawlies.render.context import RenderError, check_pyopengl

    python = tuple(python or sys.version_info[:2])
    if python < (3, 12):
        return False
    try:
        check_pyopengl(version, python)
    except RenderError:
        return False
    return True


def _devices() -> str:
    import warp as wp

    from crawlies.kernels.simulate import cuda_unavailable_reason, init_warp

    init_warp()
    cuda = [f"{d} {wp.get_device(d).name} (sm_{wp.get_device(d).arch})" for d in wp.get_cuda_devices()]
    return "cpu, " + (", ".join(cuda) if cuda else f"no CUDA device ({cuda_unavailable_reason()})")


def _render_check() -> str:
    """Render worm-2d's rest pose to a temporary PNG; return what it took (raises RenderError if it cannot)."""
    import os

    from crawlies.creatures.format import load_creature
    from crawlies.render import render_pose

    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="crawlies-doctor-") as tmp:
        render_pose(load_creature("worm-2d"), Path(tmp) / "pose.png", size=(160, 120), caption=False)
    took = time.perf_counter() - start
    return f"ok: a 160x120 frame in {took:.2f} s (PYOPENGL_PLATFORM={os.environ.get('PYOPENGL_PLATFORM', 'egl')})"


def _ffmpeg() -> str:
    import imageio_ffmpeg

    return f"ok: {imageio_ffmpeg.get_ffmpeg_exe()}"


def _run(args) -> int:
    from crawlies import __version__

    problems: list[str] = []
    rows = [("python", f"{platform.python_version()} ({sys.executable})"),
            ("platform", f"{platform.platform()} {platform.machine()}"),
            ("crawlies", __version__)]
    tested = tested_versions()
    drift = []
    for name in PACKAGES:
        have = installed_version(name)
        if have is None:
            problems.append(f"{name} is not installed (run scripts/setup.sh, or pip install -e .)")
            rows.append((name, "NOT INSTALLED"))
            continue
        want = tested.get(canonical(name))
        if name == "PyOpenGL" and _replaced_pyopengl(have):
            want = None  # on Python >= 3.12 setup replaces pyrender's pinned 3.1.0 on purpose
        differs = want is not None and want != have
        rows.append((name, f"{have} (tested: {want})" if differs else have))
        if differs:
            drift.append(name)
    for label, check in (("devices", _devices), ("rendering", _render_check), ("video", _ffmpeg)):
        try:
            rows.append((label, check()))
        except Exception as exc:  # a doctor reports every failure, whatever its type
            rows.append((label, f"FAILED: {type(exc).__name__}: {exc}"))
            problems.append(f"{label}: {exc}")
    width = max(len(label) for label, _ in rows)
    print("crawlies doctor")
    for label, value in rows:
        print(f"  {label:<{width}}  {value}")
    if drift:
        print(f"note: not the tested versions (scripts/constraints.txt, which scripts/setup.sh installs): "
              f"{', '.join(drift)}; results may differ from the committed ones")
    if problems:
        print(f"{len(problems)} problem{'s' if len(problems) > 1 else ''}:")
        for problem in problems:
            print(f"  - {problem}")
        return 1
    print("everything crawlies needs works here")
    return 0
