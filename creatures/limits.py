"""Input limits: every size and count a user or a shared file gives is checked here before anything is allocated.

One table for the whole package. Creature files, configs, run directories and ``best.json`` are shared data, and
CLI flags are typed by people; a value past one of these limits is refused with one line naming the limit and the
flag or field, never a traceback, a hang or an allocation that exhausts memory. The limits are far above any real
use (a 10-node creature, 64 worlds, 250 generations) and far below what would take a machine down.

The module is in ``creatures/`` because that is the package's lowest layer: every other layer may import it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, is_dataclass

__all__ = ["COUNT_FIELDS", "LIMITS", "InputLimitError", "Limits", "check_count", "check_fields", "check_number"]


class InputLimitError(ValueError):
    """A size or count is past its limit (or not a number at all); the message names the limit and its source."""


@dataclass(frozen=True)
class Limits:
    """The limits. Counts are inclusive maxima; byte sizes are of files read from disk."""

    #: Bytes of a creature, config, ``best.json`` or checkpoint file read as text.
    file_bytes: int = 64 * 2**20
    #: Bytes of a run's ``trace.jsonl`` read to resume it (about 350 bytes a generation: ~3 million generations).
    trace_bytes: int = 2**30
    #: Bytes of a trajectory ``.npz`` or a ``.glb`` read to render or export it, and of its arrays decompressed.
    array_bytes: int = 4 * 2**30
    #: Nesting depth of tables/arrays in a TOML or JSON file (a creature file needs 3).
    nesting_depth: int = 32
    #: Nesting depth of a file that holds genomes (``best.json``, a checkpoint): an expression tree nests one
    #: level per node depth (up to :attr:`tree_depth`) inside the file's own dozen levels.
    genome_nesting_depth: int = 192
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
    #: Time steps of one evaluation (seconds / dt: a tiny dt is a run that never ends).
    steps: int = 100_000_000
    #: Rollouts of one comparison run (its ``budget``; at most :attr:`generations`, which it fills in).
    budget: int = 10_000_000
    #: Budget checkpoints of one comparison run in ``results.csv``.
    checkpoints: int = 100_000
    #: Processes running at once (each a full evaluator).
    workers: int = 1_024
    #: Slots of an op-code program, nodes of an expression tree, the tree interpreter's stack.
    genome_size: int = 4_096
    #: Depth of an expression tree (trees are walked recursively).
    tree_depth: int = 128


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


#: Integer fields of configuration dataclasses (optimizer sections, genome bounds), by name, and the field of
#: :data:`LIMITS` each is checked against by :func:`check_fields`.
COUNT_FIELDS: dict[str, str] = {
    **dict.fromkeys(("population", "starts", "nlopt_population", "refine_count", "elite_count", "tournament_size",
                     "migrants"), "population"),
    **dict.fromkeys(("generations", "iterations", "maxeval", "refine_every", "refine_steps", "max_resampling",
                     "crossover_tries", "migration_interval", "checkpoint_every", "keep_checkpoints"),
                    "generations"),
    **dict.fromkeys(("min_ops", "max_ops", "max_shift", "max_hold", "max_size", "stack_size"), "genome_size"),
    **dict.fromkeys(("max_depth", "init_depth"), "tree_depth"),
}


def check_fields(config: object, *, source: str) -> None:
    """Check every :data:`COUNT_FIELDS` field of the dataclass ``config`` and of the dataclasses inside it.

    ``None`` (automatic) passes; lower bounds are the dataclasses' own business. Raises
    :class:`InputLimitError` naming ``source`` and the dotted field, e.g. ``"cfg.toml: [ga].population"``.
    """
    if not is_dataclass(config) or isinstance(config, type):
        return
    for f in fields(config):
        value = getattr(config, f.name)
        where = f"{source}.{f.name}"
        if is_dataclass(value) and not isinstance(value, type):
            check_fields(value, source=where)
        elif f.name in COUNT_FIELDS and value is not None:
            check_count(value, name=where, limit=getattr(LIMITS, COUNT_FIELDS[f.name]), minimum=0)
