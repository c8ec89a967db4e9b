"""2D text and markers drawn onto rendered RGB frames (pyrender has no text offscreen).

Glyphs are rasterised with matplotlib's FreeType binding and its bundled DejaVu Sans, then blended
into the frame with NumPy; no extra dependency. Rasterised strings are cached, so per-frame
captions cost well under a millisecond.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

RED = (0.85, 0.08, 0.08)
INK = (0.12, 0.13, 0.16)
WHITE = (1.0, 1.0, 1.0)


@lru_cache(maxsize=4)
def _font(bold: bool):
    import matplotlib.font_manager as fm
    from matplotlib import ft2font

    path = fm.findfont(fm.FontProperties(family="DejaVu Sans", weight="bold" if bold else "normal"))
    return ft2font.FT2Font(path)


@lru_cache(maxsize=512)
def text_mask(text: str, size_px: int, bold: bool = False) -> NDArray[np.float32]:
    """Coverage in [0, 1] of ``text`` set at ``size_px`` pixels, shape (h, w) (one line, no newlines)."""
    font = _font(bold)
    font.clear()
    font.set_size(size_px, 72)
    font.set_text(text, 0.0)
    font.draw_glyphs_to_bitmap(antialiased=True)
    mask = (np.asarray(font.get_image(), dtype=np.float32) / 255.0).astype(np.float32, copy=False)  # stays float32
    return mask if mask.size else np.zeros((size_px, 1), np.float32)


def blend(image: NDArray[np.uint8], mask: NDArray[np.float32], x: int, y: int, rgb, opacity: float = 1.0) -> None:
    """Paint ``rgb`` (sRGB in [0, 1]) through ``mask`` into ``image`` (H, W, 3) at top-left (x, y), clipped."""
    h, w = mask.shape
    height, width = image.shape[:2]
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, width), min(y + h, height)
    if x0 >= x1 or y0 >= y1:
        return
    a = mask[y0 - y : y1 - y, x0 - x : x1 - x, None] * opacity
    region = image[y0:y1, x0:x1].astype(np.float32)
    colour = np.asarray(rgb, dtype=np.float32) * 255.0
    image[y0:y1, x0:x1] = np.rint(region + a * (colour - region)).astype(np.uint8)


def fit_line(text: str, size_px: int, max_width: int, bold: bool = False) -> str:
    """``text`` shortened with an ellipsis until it is at most ``max_width`` pixels wide."""
    if text_mask(text, size_px, bold).shape[1] <= max_width:
        return text
    lo, hi = 0, len(text)
    while lo < hi:  # the longest prefix that fits with its ellipsis
        mid = (lo + hi + 1) // 2
        if text_mask(text[:mid].rstrip() + "…", size_px, bold).shape[1] <= max_width:
            lo = mid
        else:
            hi = mid - 1
    return text[:lo].rstrip() + "…"


def draw_text(
    image: NDArray[np.uint8],
    text: str,
    x: int,
    y: int,
    *,
    size_px: int = 14,
    rgb=INK,
    bold: bool = False,
    box=None,
    box_opacity: float = 0.75,
    pad: int = 4,
    anchor: str = "lt",
) -> tuple[int, int]:
    """Draw ``text`` (newlines allowed) with its ``anchor`` corner at pixel (x, y); return its (width, height).

    ``anchor`` is two letters: l/c/r horizontally and t/b vertically. ``box`` is an optional sRGB
    backing-box colour.
    """
    lines = [text_mask(line, size_px, bold) for line in text.split("\n")]
    gap = max(2, size_px // 4)
    width = max(m.shape[1] for m in lines)
    height = sum(m.shape[0] for m in lines) + gap * (len(lines) - 1)
    if anchor[0] == "c":
        x -= width // 2
    elif anchor[0] == "r":
        x -= width
    if anchor[1] == "b":
        y -= height
    if box is not None:
        fill = np.ones((height + 2 * pad, width + 2 * pad), np.float32)
        blend(image, fill, x - pad, y - pad, box, box_opacity)
    cy = y
    for m in lines:
        blend(image, m, x, cy, rgb)
        cy += m.shape[0] + gap
    return width, height


def draw_border(image: NDArray[np.uint8], rgb, thickness: int) -> None:
    """Paint a frame of ``thickness`` pixels round ``image`` in ``rgb``."""
    colour = np.rint(np.asarray(rgb) * 255).astype(np.uint8)
    t = thickness
    image[:t], image[-t:], image[:, :t], image[:, -t:] = colour, colour, colour, colour


def draw_failed(image: NDArray[np.uint8], label: str = "FAILED") -> None:
    """Mark a frame of a failed rollout: a red border and a red banner at the top right."""
    height, width = image.shape[:2]
    s = max(10, height // 20)
    draw_border(image, RED, max(2, s // 4))
    draw_text(image, label, width - s, s, size_px=s, rgb=WHITE, bold=True, box=RED, box_opacity=0.9, anchor="rt")


def draw_caption(image: NDArray[np.uint8], text: str) -> None:
    """Draw a caption block (one or more lines) at the top left on a translucent white box; long lines are cut."""
    s = max(9, image.shape[0] // 32)
    width = image.shape[1] - 3 * s
    text = "\n".join(fit_line(line, s, width) for line in text.split("\n"))
    draw_text(image, text, s, s, size_px=s, box=WHITE, box_opacity=0.7)


def draw_distance_labels(image: NDArray[np.uint8], pixels: NDArray[np.float64], metres: NDArray[np.float64]) -> None:
    """Write "N m" just above each projected tick-post top (pixels (k, 2) as (column, row))."""
    height, width = image.shape[:2]
    s = max(8, height // 40)
    for (col, row), x in zip(pixels, metres, strict=True):
        if not np.isfinite(col) or not (0 <= col < width and s <= row < height):
            continue
        draw_text(image, f"{x:.0f} m", int(col), int(row) - 2, size_px=s, rgb=(0.3, 0.32, 0.36), anchor="cb")
