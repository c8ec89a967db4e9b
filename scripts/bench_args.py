"""Pieces the benchmark scripts share: command-line arguments (bench_robustness.py, bench_caps.py), the CPU's
name and the results page a measurement is appended to (bench_render.py, bench_readme.py, check_exactness.py)."""

from __future__ import annotations

import platform
import subprocess
from pathlib import Path

from crawlies.runs import TOP_LEVEL_DEFAULTS

#: The budget of a script's ``--smoke`` run: seconds, for the tests.
SMOKE_BUDGET = {"population": 6, "generations": 2, "seconds": 0.5}
#: Generations per run by default: the budget the results in benchmarks/robustness and benchmarks/caps were
#: recorded at (the GA's default then), so their commands still reproduce them.
RECORDED_GENERATIONS = 30


def add_generations_argument(parser) -> None:
    """``--generations G`` (default :data:`RECORDED_GENERATIONS`)."""
    parser.add_argument("--generations", type=int, default=RECORDED_GENERATIONS,
                        help=f"GA generations per run (default {RECORDED_GENERATIONS}: the budget of the recorded "
                             f"results; the GA's own default is {TOP_LEVEL_DEFAULTS['generations']})")


def floats(text: str) -> tuple[float, ...]:
    """``"0,40"`` -> ``(0.0, 40.0)``."""
    return tuple(float(x) for x in text.split(",") if x)


def ints(text: str) -> tuple[int, ...]:
    """``"0,1"`` -> ``(0, 1)``."""
    return tuple(int(x) for x in text.split(",") if x)


def creatures_and_budget(creatures: str, smoke: bool, generations: int) -> tuple[list[str], dict]:
    """The comma-separated creature names and the evolve budget overrides: with ``smoke``, the first
    creature alone and :data:`SMOKE_BUDGET`; else all of them and ``generations`` (the rest the defaults)."""
    names = [c for c in creatures.split(",") if c]
    return (names[:1], dict(SMOKE_BUDGET)) if smoke else (names, {"generations": generations})


def cpu_name() -> str:
    """The CPU's model name (from /proc/cpuinfo where there is one)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def append_section(out: Path, title: str, text: str) -> None:
    """Append ``text`` to the results page ``out``, starting the page with ``# title`` if it does not exist."""
    if not out.exists():
        out.write_text(f"# {title}\n\n")
    with out.open("a") as fh:
        fh.write("\n" + text)


def commit(root: Path) -> str:
    """The short commit of the checkout at ``root``, marked when tracked files have uncommitted changes."""
    res = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                         check=False)
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True,
                           text=True, check=False).stdout.strip()
    return (res.stdout.strip() or "unknown") + (" (uncommitted changes in the tree)" if dirty else "")
