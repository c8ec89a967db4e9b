"""The README's API tour runs as written and prints what its comments say."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _tour() -> str:
    text = README.read_text()
    section = text.split("### Python API", 1)[1]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def _expected_output(code: str) -> list[str]:
    """The comment after each print(...) call, or on the line right after it when the call has none."""
    lines = code.splitlines()
    expected = []
    for k, line in enumerate(lines):
        if not line.startswith("print("):
            continue
        comment = re.search(r"\)\s+#\s*(.+)$", line)
        if comment is None:
            comment = re.match(r"#\s*(.+)$", lines[k + 1])
        assert comment is not None, f"README tour: {line!r} has no expected output"
        expected.append(comment.group(1).strip())
    return expected


def test_the_api_tour_prints_what_the_readme_says(tmp_path, monkeypatch):
    """Each print in the tour prints its comment; the run it evolves replays its fitness exactly."""
    code = _tour()
    expected = _expected_output(code)
    assert len(expected) == 4
    monkeypatch.chdir(tmp_path)  # the tour writes runs/worm
    out = io.StringIO()
    namespace: dict = {}
    with contextlib.redirect_stdout(out):
        exec(compile(code, str(README), "exec"), namespace)
    assert out.getvalue().splitlines() == expected
    import crawlies

    again = crawlies.replay(tmp_path / "runs" / "worm")
    assert again.matches and again.fitness == namespace["result"].fitness


# -- the README's numbers that can be recomputed cheaply: counts, sizes, budgets, parameters, committed tallies --

BENCHMARKS = README.parent / "benchmarks"


def _number(pattern: str) -> re.Match:
    """The README's one match of ``pattern`` (a regular expression)."""
    found = list(re.finditer(pattern, README.read_text()))
    assert len(found) == 1, f"README: expected one match of {pattern!r}, found {len(found)}"
    return found[0]


def test_the_builtin_table_is_what_creatures_list_prints(capsys):
    """The built-ins block (names, dims, node, spring, muscle and claw counts, descriptions) is the output of
    `crawlies creatures list`, line for line."""
    from crawlies.cli import main

    text = README.read_text()
    block = text.split("The built-ins, from `crawlies creatures list`:", 1)[1].split("```\n", 1)[1].split("```")[0]
    assert main(["creatures", "list"]) == 0
    assert block.splitlines() == capsys.readouterr().out.splitlines()


def test_the_budgets_and_parameters_it_quotes_are_the_defaults():
    """The demo's and evolve's budgets, the time step, the natural-gait targets it names and the motion count are
    what the code sets."""
    from crawlies.commands.demo import FULL
    from crawlies.kernels.gait_objective import GaitObjective
    from crawlies.kernels.options import SimOptions
    from crawlies.motions import MOTIONS
    from crawlies.run_config import TOP_LEVEL_DEFAULTS

    demo = _number(r"It evolves (\S+) on the natural walk \(`natural-walk`, loop weight (\d+)\) with the gait "
                   r"controller,\n(\d+) individuals × (\d+) generations × (\d+) s")
    assert demo.groups() == (FULL.creature, f"{FULL.loop_weight:g}", str(FULL.population), str(FULL.generations),
                             f"{FULL.seconds:g}")
    assert (FULL.task, FULL.controller) == ("natural-walk", "gait")
    population, generations = TOP_LEVEL_DEFAULTS["population"], TOP_LEVEL_DEFAULTS["generations"]
    assert _number(r"# default budget: (\d+) × (\d+) generations").groups() == (str(population), str(generations))
    assert _number(r"at the default budget \((\d+) × (\d+) × (\d+) s\)").groups() == (
        str(population), str(generations), f"{TOP_LEVEL_DEFAULTS['seconds']:g}")
    assert _number(r"semi-implicit Euler at (\d+) ms").group(1) == f"{SimOptions().dt * 1e3:g}"
    walk, left, right = (GaitObjective.for_task(t) for t in ("natural-walk", "turn-left", "turn-right"))
    assert _number(r"duty factors outside ([\d.]+)–([\d.]+)").groups() == (f"{walk.duty_low:g}", f"{walk.duty_high:g}")
    assert _number(r"yaw rate of ±(\d+) °/s").group(1) == f"{left.yaw_rate_deg:g}" == f"{-right.yaw_rate_deg:g}"
    assert _number(r"penalties, chiefly slip above ([\d.]+),").group(1) == f"{walk.slip_target:g}"
    motions = _number(r"# walk, run, turns, jump in one \.glb \((\d+) full runs\)")
    assert int(motions.group(1)) == len(MOTIONS)
    assert {m.split("-")[0] for m in MOTIONS} == {"walk", "run", "turn", "jump"}


def _rows(path: Path) -> list[dict[str, str]]:
    import csv

    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_the_natural_gait_tallies_follow_from_the_committed_gait_runs():
    """'meet every target in 2 of 54 runs', the slip and duty misses, and the median slip, feet-only contact and
    heading ranges are what benchmarks/gait/results.csv gives."""
    import numpy as np

    legged = ("quadruped-2d", "biped-2d", "jumper-2d", "quadruped-3d", "hexapod-3d", "crab-3d")
    rows = [r for r in _rows(BENCHMARKS / "gait" / "results.csv")  # the three controllers the tallies are of
            if r["creature"] in legged and r["controller"] in ("opcodes", "cpg", "gait")]
    natural = [r for r in rows if r["task"] == "natural-walk"]
    creatures = {r["creature"] for r in natural}
    seeds = {r["seed"] for r in natural}
    tally = _number(r"over\n  the (\d+) legged built-ins × (\d+) seeds at the default budget, `natural-walk` runs meet "
                    r"every target in (\d+) of (\d+)\n  runs")
    assert tally.groups() == (str(len(creatures)), str(len(seeds)), str(sum(r["meets"] == "True" for r in natural)),
                              str(len(natural)))
    misses = _number(r"Slip misses its target in (\d+) of the (\d+) runs, the duty band in (\d+)\.")
    missed = [r["misses"].split(", ") for r in natural]
    assert misses.groups() == (str(sum("slip" in m for m in missed)), str(len(natural)),
                               str(sum("duty" in m for m in missed)))

    def medians(task: str, column: str) -> list[float]:
        return [float(np.median([float(r[column]) for r in rows if r["task"] == task and r["controller"] == c]))
                for c in ("opcodes", "cpg", "gait")]

    def span(values, fmt: str) -> str:
        return f"{fmt.format(min(values))}–{fmt.format(max(values))}"

    slip = _number(r"Median stance slip is\n  ([\d.–]+) against ([\d.–]+) for the loop-aware walk")
    assert slip.groups() == (span(medians("natural-walk", "stance_slip"), "{:.2f}"),
                             span(medians("walk-loop", "stance_slip"), "{:.2f}"))
    feet = _number(r"feet make ([\d–]+) % of ground contacts \(([\d–]+) % on the\n  loop-aware walk\)")
    assert feet.groups() == (span([100 * v for v in medians("natural-walk", "foot_contact_share")], "{:.0f}"),
                             span([100 * v for v in medians("walk-loop", "foot_contact_share")], "{:.0f}"))
    heading = _number(r"the median heading error is ([\d–]+)°")
    assert heading.group(1) == span(medians("natural-walk", "heading_error_deg"), "{:.0f}")
    claims = re.findall(r"natural walks\n  meet every target in (\d+) of (\d+) runs, with a median slip of ([\d.]+)",
                        README.read_text())
    assert len(claims) == 2
    for claim, folder in zip(claims, ("cmaes", "warp"), strict=True):
        walks = [r for r in _rows(BENCHMARKS / "gait" / folder / "results.csv") if r["task"] == "natural-walk"]
        assert claim == (str(sum(r["meets"] == "True" for r in walks)), str(len(walks)),
                         f"{np.median([float(r['stance_slip']) for r in walks]):.2f}")
    warped = _rows(BENCHMARKS / "gait" / "warp" / "results.csv")
    turns = [r for r in warped if r["task"].startswith("turn-")]
    yaws = [abs(float(r["net_yaw_deg"])) for r in turns]
    turned = _number(r"yaws ([\d–]+)° the\n  commanded way and (\d+) of (\d+) meet every target")
    assert turned.groups() == (span(yaws, "{:.0f}"), str(sum(r["meets"] == "True" for r in turns)), str(len(turns)))


def test_the_distance_tallies_follow_from_the_committed_evolve_runs():
    """'op-codes and CPG walk at least 1 body length in all 20 runs of the 10 built-ins × 2 seeds, and op-codes in
    all 40 runs on held-out seeds' is what benchmarks/evolve/g250*/results.csv give."""
    from crawlies.creatures.library import BUILTIN_CREATURES

    claim = _number(r"op-codes and CPG walk at least (\d+) body length in all (\d+)\n  runs of the (\d+) built-ins × "
                    r"(\d+) seeds, and op-codes in all (\d+) runs on held-out seeds")
    least, runs, creatures, seeds, heldout = (int(g) for g in claim.groups())
    for folder, controller, count in (("g250", "opcodes", runs), ("g250-cpg", "cpg", runs),
                                      ("g250-heldout", "opcodes", heldout)):
        rows = _rows(BENCHMARKS / "evolve" / folder / "results.csv")
        assert len(rows) == count and {r["controller"] for r in rows} == {controller}, folder
        assert {r["creature"] for r in rows} == set(BUILTIN_CREATURES), folder
        assert all(float(r["body_lengths"]) >= least for r in rows), folder
    assert creatures == len(BUILTIN_CREATURES) and runs == creatures * seeds


@pytest.mark.slow
def test_the_timing_script_smoke_mode_times_the_demo_and_an_evolve_run():
    """`python scripts/bench_readme.py --smoke` (the script behind benchmarks/run-times.md) runs the quick demo
    and a one-generation evolve from fresh directories and prints their row, result and the demo's output."""
    import subprocess
    import sys

    res = subprocess.run([sys.executable, str(README.parent / "scripts" / "bench_readme.py"), "--smoke"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = [line for line in res.stdout.splitlines() if line.startswith(("| demo |", "| quadruped-3d |"))]
    assert len(rows) == 2 and all(len(r.split("|")) == 8 for r in rows), res.stdout
    assert "run directory  demo/quadruped-3d-gait-cmaes-quick" in res.stdout
