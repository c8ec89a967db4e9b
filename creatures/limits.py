"""Input limits: every size and count a user or a shared file gives is checked here before anything is allocated.

One table for the whole package. Creature files, configs, run directories and ``best.json`` are shared data, and
CLI flags are typed by people; a value past one of these limits is refused with one line naming the limit and the
flag or field, never a traceback, a hang or an allocation that exhausts memory. The limits are far above any real
use (a 10-node creature, 64 worlds, 250 generations) and far below what would take a machine down.

The module is in ``creatures/`` because that is the package's lowest layer: every other layer may import it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["LIMITS", "InputLimitError", "Limits", "check_count", "check_number"]


class InputLimitError(ValueError):
    """A size or count is past its limit (or not a number at all); the message names the limit and its source."""


@dataclass(frozen=True)
class Limits:
    """The limits. Counts are inclusive maxima; byte sizes are of files read from disk."""

    #: Bytes of a creature, config, ``best.json`` or checkpoint file read as text.
    file_bytes: int = 64 * 2**20
    #: Nesting depth of tables/arrays in a TOML or JSON file (a creature file needs 3).
    nesting_depth: int = 32
    #: Point masses in one creature.
    node_count: int = 200_000
    #: Bones + muscles + angular springs + claws in one creature.
    element_count: int = 1_000_000
    #: Worlds (individuals) in one population or one evaluation batch.
    population: int = 1_000_000
    #: GA islands.
    islands: int = 4_096
    #: Generations or iterations of one run.
    generations: int = 10_000_000
    #: Seeds in one comparison.
    seeds: int = 10_000
    #: Nudged copies of a replay or a robust score.
    perturb: int = 100_000
    #: Frames per second of a render or an export.
    fps: int = 1_000
    #: Pixels on either side of a rendered frame.
    image_side: int = 8_192
    #: Simulated seconds of one evaluation.
    seconds: float = 3_600.0


LIMITS = Limits()


def check_count(value: object, *, name: str, limit: int, minimum: int = 1) -> int:
    """``value`` as an int within ``[minimum, limit]``, or :class:`InputLimitError` naming ``name``.

    Args:
        value: The given count (an int, or an integral float such as ``1e3`` from a config).
        name: The flag or field it came from, as the user wrote it (``"--population"``, ``"nodes"``).
        limit: The largest allowed value (a field of :data:`LIMITS`).
        minimum: The smallest allowed value.
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputLimitError(f"{name}: expected an integer, got {type(value).__name__} {value!r}")
    if isinstance(value, float) and not (math.isfinite(value) and value.is_integer()):
        raise InputLimitError(f"{name}: expected an integer, got {value!r}")
    count = int(value)
    if count < minimum:
        raise InputLimitError(f"{name}: expected at least {minimum}, got {count}")
    if count > limit:
        raise InputLimitError(f"{name}: {count:,} is past the limit of {limit:,}")
    return count


def check_number(value: object, *, name: str, limit: float, minimum: float = 0.0, inclusive_min: bool = False) -> float:
    """``value`` as a finite float within ``(minimum, limit]`` (``[minimum, limit]`` with ``inclusive_min``)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputLimitError(f"{name}: expected a number, got {type(value).__name__} {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise InputLimitError(f"{name}: expected a finite number, got {number!r}")
    if number < minimum or (number == minimum and not inclusive_min):
        raise InputLimitError(f"{name}: expected {'at least' if inclusive_min else 'more than'} {minimum:g}, "
                              f"got {number:g}")
    if number > limit:
        raise InputLimitError(f"{name}: {number:g} is past the limit of {limit:g}")
    return number
