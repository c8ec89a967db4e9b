"""Fuzz every kind of shared input through the CLI, in-process: creature files, configs, ``best.json``, checkpoints.

    python scripts/fuzz_inputs.py --examples 10000 --out benchmarks/fuzz   # the committed figures
    python scripts/fuzz_inputs.py --smoke                                  # seconds-long sanity run (tests)

Each case is a built-in document mutated by a hypothesis strategy (a field replaced by a value of another type,
range or size; a key dropped or added; an array blown up; the document nested deeply; the serialised bytes
truncated, flipped, re-encoded as UTF-16 or replaced by binary), written to a file and handed to the command
that reads such a file:

    creature    crawlies creatures validate FILE, then crawlies simulate FILE --seconds 0.01 when it validates
    config      crawlies evolve --config FILE --dry-run
    best        crawlies replay best.json
    checkpoint  crawlies evolve --resume --out RUN   (the newest checkpoint mutated)

A case ends in one of: ``ok`` (exit 0), ``flagged`` (exit 1 with a verdict and no error: ``validate``'s
"unstable" or "not at rest", ``replay``'s "differs from the logged fitness"), ``clean`` (a non-zero exit with
one ``crawlies: error:`` line, warnings aside), ``noisy`` (a non-zero exit whose stderr is not one error
line), ``traceback`` (an exception escaped the CLI, or a traceback was printed), ``hang`` (still running
after ``--case-timeout`` seconds) or, for a checkpoint, ``diverged`` (the resume
succeeded but its ``best.json`` differs from the uninterrupted run's: a damaged checkpoint must be skipped,
not trusted). The targets are 0 tracebacks, 0 hangs and 0 divergences.
tests/test_fuzz.py runs the same strategies for a bounded number of examples.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import copy
import datetime
import io
import json
import logging
import os
import platform
import shutil
import signal
import sys
import tempfile
import time
import tomllib
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

KINDS = ("creature", "config", "best", "checkpoint")
OUTCOMES = ("ok", "flagged", "clean", "noisy", "traceback", "hang", "diverged")
#: Share of the examples each kind gets (creature files are the most shared, and the cheapest to check).
WEIGHTS = {"creature": 0.55, "config": 0.2, "best": 0.15, "checkpoint": 0.1}


class Hang(BaseException):
    """Raised by the alarm in a case that ran too long (a BaseException, so no ``except Exception`` eats it)."""


# ----------------------------------------------------------------------------------------------- values

HOSTILE_STRINGS = ('x"""\nimport os\n"""', "../../x", "/etc/passwd", "", "\udc80", "\x00", "é" * 70, "a" * 5000,
                   "{{}}", "$(id)", "1e309", "nan", "\n")
HOSTILE_NUMBERS = (0, -1, 1, 2**31, 2**63, -(2**63), 10**30, 0.0, -0.0, 1e-300, 1e-45, 1e308, -1e308,
                   float("nan"), float("inf"), float("-inf"), 0.5, 1e9, 1e-9, 1e7)


def hostile_values() -> st.SearchStrategy[Any]:
    """Values of every JSON/TOML type and many ranges, including the ones that broke loaders before."""
    leaf = st.one_of(
        st.sampled_from(HOSTILE_NUMBERS),
        st.sampled_from(HOSTILE_STRINGS),
        st.booleans(),
        st.integers(),
        st.floats(allow_nan=True, allow_infinity=True),
        st.text(max_size=20),
    )
    return st.one_of(leaf, st.lists(leaf, max_size=4), st.dictionaries(st.text(max_size=5), leaf, max_size=3))


def _paths(doc: Any, prefix: tuple = ()) -> Iterator[tuple]:
    """Every path (tuple of keys / indices) into a JSON-like document, the root included."""
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, (*prefix, i))


def _get(doc: Any, path: tuple) -> Any:
    for key in path:
        doc = doc[key]
    return doc


def _set(doc: Any, path: tuple, value: Any) -> Any:
    if not path:
        return value
    _get(doc, path[:-1])[path[-1]] = value
    return doc


def _nest(value: Any, depth: int) -> Any:
    for _ in range(depth):
        value = [value]
    return value


@st.composite
def mutated_document(draw, base: Any) -> Any:
    """``base`` (a JSON-like dict) with one to three structural mutations."""
    doc = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(doc))
        path = draw(st.sampled_from(paths))
        op = draw(st.sampled_from(("replace", "replace", "replace", "delete", "add", "grow", "nest")))
        target = _get(doc, path)
        if op == "replace" or (op == "delete" and not path):
            doc = _set(doc, path, draw(hostile_values()))
        elif op == "delete":
            container = _get(doc, path[:-1])
            del container[path[-1]]
        elif op == "add" and isinstance(target, dict):
            target[draw(st.sampled_from(("zzz", "name", "format_version", "__proto__", "x" * 300)))] = draw(
                hostile_values())
        elif op == "grow" and isinstance(target, list) and target:
            target.extend([copy.deepcopy(target[0])] * draw(st.sampled_from((10, 1000, 30_000))))
        elif op == "nest":  # last: a deep document is not walked again (the byte mutations nest deeper)
            return _set(doc, path, _nest(target, draw(st.sampled_from((40, 300, 900)))))
    return doc


@st.composite
def mutated_bytes(draw, text: str) -> bytes:
    """The serialised document's bytes, damaged one way, or (often) left whole."""
    data = text.encode("utf-8", "surrogatepass")
    op = draw(st.sampled_from(("keep", "keep", "keep", "truncate", "flip", "insert", "utf16", "binary", "deep",
                               "empty")))
    if op == "truncate" and data:
        return data[: draw(st.integers(0, len(data) - 1))]
    if op == "flip" and data:
        i = draw(st.integers(0, len(data) - 1))
        return data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1:]
    if op == "insert":
        i = draw(st.integers(0, len(data)))
        return data[:i] + draw(st.binary(min_size=1, max_size=16)) + data[i:]
    if op == "utf16":
        return text.encode("utf-16", "surrogatepass")
    if op == "binary":
        return draw(st.binary(min_size=1, max_size=512))
    if op == "deep":
        depth = draw(st.sampled_from((100, 1000, 20_000)))
        return b"x = " + b"[" * depth + b"]" * depth + b"\n" + data if text.lstrip()[:1] != "{" else (
            b'{"x": ' + b"[" * depth + b"]" * depth + b", " + data.lstrip()[1:])
    if op == "empty":
        return b""
    return data


# ----------------------------------------------------------------------------------------------- cases

@dataclass
class Tally:
    """Outcome counts per kind, and the first few examples of every bad outcome."""

    counts: dict[str, collections.Counter] = field(default_factory=lambda: collections.defaultdict(collections.Counter))
    examples: list[str] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=lambda: collections.defaultdict(float))

    def add(self, kind: str, outcome: str, detail: str, seconds: float) -> None:
        self.counts[kind][outcome] += 1
        self.seconds[kind] += seconds
        if outcome in ("noisy", "traceback", "hang", "diverged") and len(self.examples) < 40:
            self.examples.append(f"{kind} {outcome}: {detail}")

    def bad(self) -> int:
        return sum(c["traceback"] + c["hang"] + c["diverged"] for c in self.counts.values())


def run_cli(argv: list[str], *, timeout: float) -> tuple[str, str]:
    """(outcome, detail) of ``crawlies ARGV`` run in this process with an alarm at ``timeout`` seconds."""
    from crawlies.cli import main

    err = io.StringIO()
    root = logging.getLogger()
    for handler in list(root.handlers):  # main's basicConfig must bind to this case's stderr
        root.removeHandler(handler)

    def alarm(signum, frame):
        raise Hang

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = main(argv)
            except SystemExit as exc:  # argparse
                code = exc.code if isinstance(exc.code, int) else 2
    except Hang:
        return "hang", " ".join(argv)
    except BaseException as exc:  # any escape is the finding
        if isinstance(exc, KeyboardInterrupt):
            raise
        return "traceback", f"{type(exc).__name__}: {str(exc)[:200]} [{traceback.extract_tb(exc.__traceback__)[-1]}]"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    quiet = ("WARNING", "crawlies: warn")
    lines = [ln for ln in err.getvalue().splitlines() if ln.strip() and not ln.startswith(quiet)]
    if "Traceback (most recent call last)" in err.getvalue():
        return "traceback", " | ".join(lines[-2:])[:300]
    if code == 0:
        return "ok", ""
    errors = [ln for ln in lines if ln.startswith("crawlies")]
    if len(errors) == 1:
        return "clean", errors[0][:200]
    if not errors and code == 1:  # a verdict, not an error: validate's "unstable", replay's "differs"
        return "flagged", " | ".join(lines[-2:])[:200]
    return "noisy", " | ".join(lines[-3:])[:300]


@dataclass
class Fixtures:
    """The documents the cases mutate, and a finished run directory to take best.json and checkpoints from."""

    work: Path
    creatures: dict[str, dict[str, Any]]
    config_text: str
    run: Path

    @classmethod
    def make(cls, work: Path) -> Fixtures:
        from crawlies.cli import main
        from crawlies.creatures.format import load_creature, spec_to_dict
        from crawlies.creatures.library import BUILTIN_CREATURES

        creatures = {}
        for name in BUILTIN_CREATURES:
            creatures[name] = {"format_version": 1, **spec_to_dict(load_creature(name))}
        run = work / "base-run"
        argv = ["evolve", "--creature", "worm-2d", "--population", "4", "--generations", "2", "--seconds", "0.05",
                "--device", "cpu", "--out", str(run)]
        with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            if main(argv) != 0:
                raise RuntimeError("fuzz: the base run failed: " + " ".join(argv))
        return cls(work, creatures, (run / "config.toml").read_text(), run)


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _dump(doc: Any, suffix: str) -> str:
    """``doc`` as TOML or JSON text; a document that TOML cannot hold goes out as JSON in a .toml file."""
    if suffix == ".toml":
        import tomli_w

        try:
            return tomli_w.dumps(doc) if isinstance(doc, dict) else json.dumps(doc)
        except (TypeError, ValueError, RecursionError):
            pass
    try:
        return json.dumps(doc, allow_nan=True)
    except (TypeError, ValueError, RecursionError):
        return "{}"


def case_runner(kind: str, fx: Fixtures, timeout: float) -> Callable[[Any, Any], tuple[str, str]]:
    """A function (hypothesis data, case number) -> (outcome, detail) for one kind of input."""
    counter = iter(range(10**12))

    def creature(data) -> tuple[str, str]:
        name = data.draw(st.sampled_from(sorted(fx.creatures)))
        suffix = data.draw(st.sampled_from((".toml", ".json")))
        doc = data.draw(mutated_document(fx.creatures[name]))
        path = _write(fx.work / f"c{next(counter)}{suffix}", data.draw(mutated_bytes(_dump(doc, suffix))))
        outcome = run_cli(["creatures", "validate", str(path)], timeout=timeout)
        if outcome[0] == "ok":
            outcome = run_cli(["simulate", str(path), "--seconds", "0.01", "--device", "cpu", "--out",
                               str(fx.work / f"t{next(counter)}.npz")], timeout=timeout)
        return outcome

    def config(data) -> tuple[str, str]:
        doc = data.draw(mutated_document(tomllib.loads(fx.config_text)))
        path = _write(fx.work / f"k{next(counter)}.toml", data.draw(mutated_bytes(_dump(doc, ".toml"))))
        return run_cli(["evolve", "--config", str(path), "--dry-run", "--out", str(fx.work / "never")],
                       timeout=timeout)

    def best(data) -> tuple[str, str]:
        doc = data.draw(mutated_document(json.loads((fx.run / "best.json").read_text())))
        path = fx.work / f"b{next(counter)}" / "best.json"
        path.parent.mkdir()
        _write(path, data.draw(mutated_bytes(_dump(doc, ".json"))))
        return run_cli(["replay", str(path)], timeout=timeout)

    def checkpoint(data) -> tuple[str, str]:
        run = fx.work / f"r{next(counter)}"
        shutil.copytree(fx.run, run)
        newest = sorted((run / "checkpoints").glob("gen_*.json"))[-1]
        doc = data.draw(mutated_document(json.loads(newest.read_text())))
        _write(newest, data.draw(mutated_bytes(_dump(doc, ".json"))))
        outcome = run_cli(["evolve", "--resume", "--out", str(run)], timeout=timeout)
        if outcome[0] == "ok" and (run / "best.json").read_bytes() != (fx.run / "best.json").read_bytes():
            outcome = ("diverged", f"{newest.name}: the resumed run's best.json differs from the uninterrupted run's")
        shutil.rmtree(run, ignore_errors=True)
        return outcome

    return {"creature": creature, "config": config, "best": best, "checkpoint": checkpoint}[kind]


def fuzz(kind: str, fx: Fixtures, tally: Tally, *, examples: int, timeout: float, seed: int) -> None:
    """Run ``examples`` hypothesis cases of ``kind``, counting outcomes into ``tally``."""
    runner = case_runner(kind, fx, timeout)

    @settings(max_examples=examples, deadline=None, database=None, derandomize=False,
              suppress_health_check=list(HealthCheck), phases=["generate"])
    @given(st.data())
    def one(data):
        t0 = time.perf_counter()
        outcome, detail = runner(data)
        tally.add(kind, outcome, detail, time.perf_counter() - t0)

    from hypothesis import seed as hypothesis_seed

    hypothesis_seed(seed)(one)()


def summary(tally: Tally, *, command: str, seconds: float) -> str:
    """The results page: device, commit, command, table, reading."""
    import subprocess

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).resolve().parents[1]).stdout.strip() or "unknown"
    rows = ["| input | cases | " + " | ".join(OUTCOMES) + " | seconds |", "|---" * (len(OUTCOMES) + 3) + "|"]
    total: collections.Counter = collections.Counter()
    for kind in KINDS:
        c = tally.counts.get(kind, collections.Counter())
        total.update(c)
        rows.append(f"| {kind} | {sum(c.values()):,} | " + " | ".join(f"{c[o]:,}" for o in OUTCOMES)
                    + f" | {tally.seconds.get(kind, 0.0):.0f} |")
    rows.append(f"| all | {sum(total.values()):,} | " + " | ".join(f"{total[o]:,}" for o in OUTCOMES)
                + f" | {seconds:.0f} |")
    verdict = "met" if tally.bad() == 0 else "NOT met"
    found = "\n".join(f"- {e}" for e in tally.examples) or "- none"
    return (f"# Fuzzing shared inputs\n\nMeasured {datetime.date.today()} on {platform.processor() or 'cpu'} "
            f"({os.cpu_count()} cores, {platform.system()}), commit {commit}, Python {platform.python_version()}; "
            f"command:\n\n    {command}\n\n" + "\n".join(rows)
            + f"\n\nTargets 0 tracebacks, 0 hangs, 0 diverged resumes: **{verdict}**. 'clean' is a one-line "
            "`crawlies: error:`; 'flagged' a verdict with exit code 1 (validate: unstable or not at rest; replay: "
            "the fitness differs from the logged one); 'ok' a file the command accepted (many mutations keep the "
            "file valid: a value in range, a byte flipped inside a float). 'noisy' is a refusal that printed more "
            "than one line.\n\n"
            f"Cases that were not clean (first {len(tally.examples)}):\n\n{found}\n")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--examples", type=int, default=10_000, help="cases in all (default 10000)")
    p.add_argument("--kinds", default=",".join(KINDS), help="comma-separated subset of " + ",".join(KINDS))
    p.add_argument("--case-timeout", type=float, default=30.0, help="seconds before a case counts as a hang")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="folder for summary.md (default: print only)")
    p.add_argument("--smoke", action="store_true", help="a few cases of each kind")
    args = p.parse_args(argv)
    kinds = [k for k in args.kinds.split(",") if k]
    if unknown := set(kinds) - set(KINDS):
        p.error(f"--kinds: unknown {sorted(unknown)}; expected some of {','.join(KINDS)}")
    if not 1 <= args.examples <= 10_000_000:
        p.error(f"--examples: expected 1 to 10,000,000, got {args.examples}")
    examples = 3 * len(kinds) if args.smoke else args.examples
    tally = Tally()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="crawlies-fuzz-") as tmp:
        fx = Fixtures.make(Path(tmp))
        for kind in kinds:
            n = 3 if args.smoke else max(1, round(examples * WEIGHTS[kind] / sum(WEIGHTS[k] for k in kinds)))
            print(f"fuzz: {kind}: {n} cases", file=sys.stderr, flush=True)
            fuzz(kind, fx, tally, examples=n, timeout=args.case_timeout, seed=args.seed)
            print(f"fuzz: {kind}: {dict(tally.counts[kind])} ({time.perf_counter() - t0:.0f} s so far)",
                  file=sys.stderr, flush=True)
    command = "python scripts/fuzz_inputs.py " + " ".join(argv if argv is not None else sys.argv[1:])
    text = summary(tally, command=command, seconds=time.perf_counter() - t0)
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "summary.md").write_text(text)
    return 1 if tally.bad() else 0


if __name__ == "__main__":
    sys.exit(main())
