"""``crawlies.compare``: the optimizer comparison of :mod:`crawlies.optim.compare`, with its best-grid video.

The comparison itself lives in ``optim/``, which may not import the renderer above it; this facade supplies
the renderer, so a comparison run through the API or the CLI writes ``best_grid.mp4`` as well.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import crawlies.optim.compare as optim_compare
from crawlies.optim.compare import CompareConfig, CompareResult
from crawlies.optim.compare_report import VideoGrid

__all__ = ["CompareConfig", "compare", "render_best_grid"]

log = logging.getLogger(__name__)


def render_best_grid(grid: VideoGrid, path: Path) -> Path | None:
    """Render a comparison's best grid side by side to ``path``; ``None`` (logged) when rendering is unavailable."""
    try:
        from crawlies.render import RenderError, render_grid
    except ImportError as exc:
        log.warning("best_grid.mp4 skipped: the renderer cannot be imported (%s)", exc)
        return None
    try:
        return render_grid(list(grid.trajectories), list(grid.labels), Path(path), fps=grid.fps,
                           cell_size=grid.cell_size, columns=grid.columns, seconds=grid.seconds)
    except (RenderError, OSError) as exc:
        log.warning("best_grid.mp4 skipped: rendering failed (%s)", exc)
        return None


def compare(config: Any = None, *, out: Any, **kwargs: Any) -> CompareResult:
    """:func:`crawlies.optim.compare.compare` with :func:`render_best_grid` as its video renderer (its
    arguments, and ``render_video`` to replace or, with ``None``, drop the video)."""
    kwargs.setdefault("render_video", render_best_grid)
    return optim_compare.compare(config, out=out, **kwargs)  # looked up per call: it may be wrapped or patched
