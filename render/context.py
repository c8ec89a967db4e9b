"""Headless OpenGL for the renderer: platform choice, pyrender loading and the error that names the fix.

pyrender and PyOpenGL are imported here, lazily, the first time a frame is rendered, so that
``import crawlies`` stays fast and a machine without OpenGL libraries fails with the command that
installs them, not with a ctypes traceback.

EGL is the default platform (headless, works on Mesa llvmpipe without a display). A user who sets
``PYOPENGL_PLATFORM`` keeps their choice; ``osmesa`` is supported but 4–8× slower.
"""

from __future__ import annotations

import os
import sys
from types import ModuleType

#: Debian/Ubuntu packages providing headless EGL on Mesa (llvmpipe on a CPU-only machine).
EGL_PACKAGES = ("libegl1", "libgl1", "libopengl0", "libgl1-mesa-dri", "libegl-mesa0")
#: Debian/Ubuntu packages for the OSMesa platform.
OSMESA_PACKAGES = ("libosmesa6",)


class RenderError(RuntimeError):
    """No OpenGL context could be made (or rendering failed); the message says what to install."""


def install_hint(platform: str | None = None) -> str:
    """The shell command that installs the system libraries for ``platform`` (default: the active one)."""
    platform = platform or os.environ.get("PYOPENGL_PLATFORM", "egl")
    if platform == "osmesa":
        return f"apt-get install -y {' '.join(OSMESA_PACKAGES)}"
    return f"apt-get install -y {' '.join(EGL_PACKAGES)}  (or run scripts/install_system_deps.sh)"


def _failure(stage: str, exc: BaseException) -> RenderError:
    platform = os.environ.get("PYOPENGL_PLATFORM", "egl")
    return RenderError(
        f"crawlies.render: cannot {stage} with PYOPENGL_PLATFORM={platform!r} "
        f"({type(exc).__name__}: {exc}). Headless rendering needs the OpenGL/EGL system libraries; "
        f"on Debian/Ubuntu: {install_hint(platform)}"
    )


#: PyOpenGL releases before this cannot pass ctypes pointers on Python >= 3.12 (CArgObject moved to _ctypes):
#: every frame fails there. pyrender 0.1.45 pins 3.1.0; scripts/setup.sh replaces it on those Pythons.
PYOPENGL_FOR_PY312 = (3, 1, 7)


def check_pyopengl(version: str, python: tuple[int, ...]) -> None:
    """Raise :class:`RenderError` naming the fix when PyOpenGL ``version`` cannot render on ``python``."""
    if tuple(python[:2]) < (3, 12):
        return
    try:
        have = tuple(int(part) for part in version.split(".")[:3])
    except ValueError:
        return  # a development build: let it try
    if have < PYOPENGL_FOR_PY312:
        need = ".".join(map(str, PYOPENGL_FOR_PY312))
        raise RenderError(
            f"crawlies.render: PyOpenGL {version} cannot render on Python {python[0]}.{python[1]} (pyrender pins "
            f"3.1.0; {need} fixed it). Run scripts/setup.sh, or: pip install --no-deps 'PyOpenGL>={need}'"
        )


def load_backend() -> ModuleType:
    """Import pyrender (with the EGL default and the NumPy 2 shim) and return crawlies' backend module.

    Raises:
        RenderError: PyOpenGL cannot load the platform's libraries.
    """
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import numpy as np

    if not hasattr(np, "infty"):
        # pyrender 0.1.45 uses ``np.infty`` (removed in NumPy 2) when it computes mesh bounds.
        setattr(np, "infty", np.inf)  # noqa: B010 - the name NumPy 2 removed
    try:
        import OpenGL

        check_pyopengl(getattr(OpenGL, "__version__", ""), (sys.version_info.major, sys.version_info.minor))
        from crawlies.render import _backend
    except RenderError:
        raise
    except (ImportError, OSError, AttributeError, RuntimeError) as exc:
        raise _failure("load OpenGL", exc) from exc
    return _backend


def open_offscreen(width: int, height: int):
    """Create an offscreen pyrender renderer of ``width`` × ``height`` pixels.

    Returns:
        A ``pyrender.OffscreenRenderer`` (crawlies' subclass, see ``_backend``).

    Raises:
        RenderError: no OpenGL context can be made; the message names the packages to install.
    """
    backend = load_backend()
    try:
        return backend.Offscreen(int(width), int(height))
    except RenderError:
        raise
    except Exception as exc:  # PyOpenGL reports a missing library as any of a dozen exception types
        raise _failure("create an OpenGL context", exc) from exc
