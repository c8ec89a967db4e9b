"""Mutation check: does the test suite catch small deliberate bugs?

Each mutation below is one exact edit of one file (a force law's sign, a crossover that returns its parents, a
mutation operator that does nothing, an RMS taken as a mean, ...). One at a time, it is applied to a fresh
copy of the working tree in a temporary folder (the files git tracks or would track, snapshot once at the start;
or, with ``--rev``, a commit's files with ``--add``'s working-tree files over them; this checkout is never
modified) and the suite runs there with this interpreter (``pytest -x -q -p no:cacheprovider``). The copy imports
its own, mutated code: a ``sitecustomize`` on PYTHONPATH puts first an import finder that maps ``crawlies`` and its
subpackages onto the copy's folders as pyproject.toml's package-dir does, and a probe checks that before each run.
A mutation is *caught* when a test fails. The unmutated copy runs first and must pass.

    .venv/bin/python scripts/mutation_check.py --list
    .venv/bin/python scripts/mutation_check.py --out benchmarks/mutation-check.md      # every mutation
    .venv/bin/python scripts/mutation_check.py --only crossover-identity-opcodes --tests 'test_operator_*.py'
    .venv/bin/python scripts/mutation_check.py --rev HEAD --add tests/test_new.py   # a commit plus one new file

With ``-x`` a caught mutation stops at its first failing test; each mutation names the test files likely to
catch it, which run first (every selected file still runs until one fails, so the order changes only the time).
Kernels are compiled into Warp's usual cache, so a mutated kernel compiles once per edit.
"""

from __future__ import annotations

import argparse
import datetime
import fnmatch
import io
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Environment variables a run must not inherit: one regenerates golden images instead of comparing with them.
DROPPED_ENV = ("PYTHONPATH", "CRAWLIES_REGEN_GOLDEN")
#: Set in a copy's environment: tests/test_mutation_check.py does not run this script there (a copy is no git
#: checkout to copy, and its mutated file no longer holds the mutation's text).
COPY_MARKER = "CRAWLIES_MUTATION_CHECK_COPY"
#: pytest's short-summary line of a failing test or of a collection error.
FAILURE_LINE = re.compile(r"^(?:FAILED|ERROR) (.+?)(?: - .*)?$", re.MULTILINE)


class CheckError(Exception):
    """A problem the script reports as one line and exit status 2."""


@dataclass(frozen=True)
class Mutation:
    """One deliberate bug: ``old`` (which must occur exactly once in ``path``) becomes ``new``.

    Attributes:
        name: Short kebab-case name (``--only``).
        path: File, relative to the repository root.
        old, new: The exact text replaced, and its replacement.
        description: What the bug does, in a few words.
        focus: Test files (names in tests/) likely to catch it: they run first, for speed only.
    """

    name: str
    path: str
    old: str
    new: str
    description: str
    focus: tuple[str, ...] = ()

    def apply(self, text: str) -> str:
        """``text`` with the edit made; :class:`CheckError` unless ``old`` occurs exactly once."""
        count = text.count(self.old)
        if count != 1:
            raise CheckError(f"mutation {self.name}: {self.path}: expected its text once, found it {count} times "
                             f"(the code changed: update the mutation): {self.old.strip()[:60]!r}")
        return text.replace(self.old, self.new)


_OPS = "optim/operators.py"
_SEMANTICS = ("test_operator_semantics.py", "test_ga_operators.py")
MUTATIONS = (
    # physics
    Mutation("force-law-sign", "kernels/physics.py",
             "f = saturate(stiffness * (length - natural) + damping * rel_v, max_force)",
             "f = saturate(-stiffness * (length - natural) + damping * rel_v, max_force)",
             "spring force pushes a stretched spring apart", ("test_physics.py",)),
    Mutation("spring-damping-scale", "kernels/physics.py",
             "f = saturate(stiffness * (length - natural) + damping * rel_v, max_force)",
             "f = saturate(stiffness * (length - natural) + 0.5 * damping * rel_v, max_force)",
             "spring damping halved", ("test_physics.py",)),
    Mutation("ground-damping-scale", "kernels/physics.py",
             "p.ground_stiffness * depth - p.ground_damping * vn",
             "p.ground_stiffness * depth - 0.5 * p.ground_damping * vn",
             "ground contact damping halved", ("test_physics.py",)),
    # op-code genome
    Mutation("crossover-identity-opcodes", _OPS,
             "return OpcodeProgram(a.ops[:i] + b.ops[j:]), OpcodeProgram(b.ops[:j] + a.ops[i:])",
             "return a, b",
             "one-point crossover returns its parents (cuts still drawn)", _SEMANTICS),
    Mutation("crossover-fixed-partner-cut", _OPS,
             "j = int(rng.integers(j_lo, j_hi + 1))",
             "j = int(rng.integers(j_lo, j_hi + 1)) * 0 + j_lo",
             "one-point crossover always cuts the second parent at its lowest admissible cut", _SEMANTICS),
    Mutation("replace-op-off", _OPS,
             "        ops[k] = random_op(rng, actuator_count, claw_count, config)\n    return OpcodeProgram(",
             "        random_op(rng, actuator_count, claw_count, config)\n    return OpcodeProgram(",
             "op replacement draws a new op but keeps the old one", _SEMANTICS),
    Mutation("regroup-op-off", _OPS,
             "    if which == 0:\n        return _with(op, target=int(rng.integers(actuator_count)))",
             "    if which == 0:\n        return _with(op, target=op.target + 0 * int(rng.integers(actuator_count)))",
             "a wave op's regrouping keeps its first member when it should redraw it", _SEMANTICS),
    Mutation("perturb-op-off", _OPS,
             "    ops[k] = _with(op, magnitude=magnitude, duration=duration)",
             "    ops[k] = op",
             "parameter perturbation leaves the slot unchanged", _SEMANTICS),
    Mutation("perturb-op-wrong-slot", _OPS,
             "    ops[k] = _with(op, magnitude=magnitude, duration=duration)",
             "    ops[(k + 1) % len(ops)] = _with(op, magnitude=magnitude, duration=duration)",
             "parameter perturbation writes the nudged op into the next slot", _SEMANTICS),
    Mutation("retime-off", _OPS,
             "factor = float(np.exp(rng.normal(0.0, TEMPO_SCALE * sigma)))",
             "factor = float(np.exp(0.0 * rng.normal(0.0, TEMPO_SCALE * sigma)))",
             "tempo change draws its factor but scales by 1", _SEMANTICS),
    Mutation("insert-op-off", _OPS,
             "    return OpcodeProgram((*p.ops[:k], random_op(rng, actuator_count, claw_count, config), *p.ops[k:]))",
             "    return p",
             "insertion returns the program unchanged", _SEMANTICS),
    Mutation("delete-op-off", _OPS,
             "    return OpcodeProgram(p.ops[:k] + p.ops[k + 1 :])",
             "    return p",
             "deletion returns the program unchanged", _SEMANTICS),
    Mutation("delete-op-always-last", _OPS,
             "    return OpcodeProgram(p.ops[:k] + p.ops[k + 1 :])",
             "    return OpcodeProgram(p.ops[:-1])",
             "deletion always removes the last op", _SEMANTICS),
    # tree genome
    Mutation("crossover-identity-trees", _OPS,
             "            return replace_subtree(a, pa, sb), replace_subtree(b, pb, sa)",
             "            return a, b",
             "subtree crossover returns its parents", _SEMANTICS),
    Mutation("point-mutation-off", _OPS,
             "        new = random_terminal(rng)\n    return replace_subtree(tree, path, new)",
             "        new = random_terminal(rng)\n    return tree",
             "point mutation returns the tree unchanged", _SEMANTICS),
    Mutation("point-mutation-const-scale", _OPS,
             "rng.normal(0.0, sigma * CONST_RANGE)",
             "rng.normal(0.0, sigma)",
             "point mutation nudges constants by sigma, not sigma × CONST_RANGE", _SEMANTICS),
    Mutation("subtree-mutation-off", _OPS,
             "            return replace_subtree(tree, path, new)\n    return tree",
             "            return tree\n    return tree",
             "subtree mutation returns the tree unchanged", _SEMANTICS),
    # vector genomes (CPG, gait)
    Mutation("crossover-identity-vectors", _OPS,
             "    return children[0], children[1]",
             "    return a.copy(), b.copy()",
             "BLX-α crossover returns copies of its parents", _SEMANTICS),
    Mutation("blend-crossover-twins", _OPS,
             "    u = rng.random((2, a.size))",
             "    u = rng.random((2, a.size))[[0, 0]]",
             "BLX-α crossover gives both children the same draws", _SEMANTICS),
    Mutation("gaussian-mutation-off", _OPS,
             "return np.clip(x + rng.normal(0.0, 1.0, x.size) * sigma * (upper - lower), lower, upper)",
             "return np.clip(x + 0.0 * rng.normal(0.0, 1.0, x.size) * sigma * (upper - lower), lower, upper)",
             "Gaussian mutation draws its noise but adds none", _SEMANTICS),
    # motion metrics and fitness
    Mutation("loop-error-rms-to-mean", "creatures/loop.py",
             "loop_error=float(np.sqrt((mismatch**2).mean()) / length)",
             "loop_error=float(mismatch.mean() / length)",
             "a loop's seam error is the mean node mismatch, not the RMS", ("test_export.py", "test_gait.py")),
    Mutation("loop-mismatch-rms-to-mean", "kernels/tasks.py",
             "best = min(best, float(np.sqrt(((late - earlier) ** 2).sum(axis=-1).mean())))",
             "best = min(best, float(np.sqrt(((late - earlier) ** 2).sum(axis=-1)).mean()))",
             "the loop fitness term is the mean pose mismatch, not the RMS",
             ("test_loop_fitness.py",)),
    Mutation("stance-slip-off", "creatures/footfall.py",
             "    return mean, mean / com_speed if com_speed > 0 else np.full_like(mean, np.nan)",
             "    mean = np.where(count > 0, 0.0, np.nan)\n"
             "    return mean, mean / com_speed if com_speed > 0 else np.full_like(mean, np.nan)",
             "foot slip is 0 whatever the feet do", ("test_gait.py", "test_gait_batch.py")),
    Mutation("fitness-sign-walk", "kernels/tasks.py",
             "        fitness = distance\n    elif",
             "        fitness = -distance\n    elif",
             "walk fitness rewards going backwards", ("test_evaluate.py", "test_evolve.py")),
    Mutation("fitness-sign-jump", "kernels/tasks.py",
             "        fitness = height_gain\n",
             "        fitness = -height_gain\n",
             "jump fitness rewards sinking", ("test_evaluate.py", "test_evolve.py")),
)


# -- the copy -----------------------------------------------------------------------------------------------
def project_files(root: Path) -> list[str]:
    """The working tree's files that git tracks or would track (not ignored), relative to ``root``."""
    try:
        out = subprocess.run(["git", "-C", str(root), "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                             capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        raise CheckError(f"cannot list the repository's files with git ls-files in {root}: {exc}") from exc
    return sorted({f for f in out.split("\0") if f and (root / f).is_file()})


def package_folders(root: Path) -> dict[str, str]:
    """``crawlies`` and its direct subpackages with the folders holding them, from pyproject.toml's package-dir
    (``{"crawlies": "crawlies", "crawlies.creatures": "creatures", ...}``); deeper ones must lie inside their
    parent's folder, where the import system finds them."""
    mapping = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    out: dict[str, str] = {}
    for package, folder in mapping.items():
        parts = package.split(".")
        if parts[0] != "crawlies":
            raise CheckError(f"pyproject.toml: package-dir: expected crawlies packages only, got {package!r}")
        if len(parts) <= 2:
            out[package] = folder
        elif folder != f"{mapping['.'.join(parts[:-1])]}/{parts[-1]}":
            raise CheckError(f"pyproject.toml: package-dir: {package} = {folder!r} is not inside its parent package")
    return out


#: The copy's ``sitecustomize``: a finder ahead of every other that imports ``crawlies`` and its mapped
#: subpackages from the copy. Ahead of the path finder too, because the working directory (the copy's root,
#: first on sys.path under ``python -m pytest``) holds a ``crawlies`` folder without the subpackages, whose
#: imports would fall through to this checkout's editable install.
SITECUSTOMIZE = """\
import sys
from importlib.util import spec_from_file_location

FOLDERS = {folders!r}


class CopyFinder:
    @classmethod
    def find_spec(cls, fullname, path=None, target=None):
        folder = FOLDERS.get(fullname)
        if folder is None:
            return None
        return spec_from_file_location(fullname, folder + "/__init__.py", submodule_search_locations=[folder])


sys.meta_path.insert(0, CopyFinder)
"""


def snapshot(root: Path, into: Path, *, rev: str | None = None, added: tuple[str, ...] = ()) -> tuple[str, str]:
    """Fill ``into`` once with the tree every run copies, so that all see the same one while the working tree
    moves on; returns (its commit, a description of it).

    The tree is :func:`project_files` of the working tree (a file deleted between the listing and its copy is
    left out) or, with ``rev``, the files git holds at that commit with the working tree's ``added`` over them.
    """
    if rev is None:
        for name in project_files(root):
            try:
                _copy_file(root / name, into / name)
            except FileNotFoundError:
                continue
        commit = git_commit(root)
        return commit.split()[0], f"the working tree at {commit}"
    try:
        archive = subprocess.run(["git", "-C", str(root), "archive", "--format=tar", rev], capture_output=True,
                                 check=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        raise CheckError(f"--rev {rev!r}: git archive failed: {getattr(exc, 'stderr', b'').decode().strip()}") from exc
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    for name in added:
        if not (root / name).is_file():
            raise CheckError(f"--add {name!r}: expected a file of the working tree, found none")
        _copy_file(root / name, into / name)
    commit = _git(root, "rev-parse", "--short", rev)
    return commit, f"commit {commit}" + (f" with the working tree's {', '.join(added)}" if added else "")


def _copy_file(source: Path, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(source, target)


def make_copy(snapshot_root: Path, into: Path, mutation: Mutation | None) -> Path:
    """Copy the snapshot into ``into``/repo (with ``mutation`` applied), link its ``.venv`` to this interpreter's
    environment, and write ``into``/site/sitecustomize.py, which makes an interpreter with ``into``/site on
    PYTHONPATH import ``crawlies`` from the copy; returns the copy's root."""
    repo = into / "repo"
    shutil.copytree(snapshot_root, repo, symlinks=True)
    if mutation is not None:
        path = repo / mutation.path
        path.write_text(mutation.apply(path.read_text()))
    (repo / ".venv").symlink_to(Path(sys.prefix), target_is_directory=True)  # scripts run "$root/.venv/bin/python"
    folders = {package: str(repo / folder) for package, folder in package_folders(repo).items()}
    (into / "site").mkdir()
    (into / "site" / "sitecustomize.py").write_text(SITECUSTOMIZE.format(folders=folders))
    return repo


def child_env(site: Path) -> dict[str, str]:
    """This environment, less :data:`DROPPED_ENV`, with ``site`` as PYTHONPATH and :data:`COPY_MARKER` set."""
    env = {k: v for k, v in os.environ.items() if k not in DROPPED_ENV}
    env["PYTHONPATH"] = str(site)
    env[COPY_MARKER] = "1"
    return env


def check_imports_copy(repo: Path, site: Path) -> None:
    """:class:`CheckError` unless the copy's interpreter imports ``crawlies`` (and its mapped folders) from the
    copy: an editable install of this checkout must not win."""
    modules = ("crawlies", "crawlies.optim.operators", "crawlies.kernels.physics", "crawlies.creatures.footfall")
    probe = f"import importlib; print(*(importlib.import_module(m).__file__ for m in {modules!r}))"
    res = subprocess.run([sys.executable, "-c", probe], cwd=repo, env=child_env(site), capture_output=True,
                         text=True, timeout=300)
    paths = res.stdout.split()
    if res.returncode != 0 or len(paths) != len(modules):
        raise CheckError(f"the copy cannot import crawlies: {res.stderr.strip().splitlines()[-1:]}")
    for path in paths:
        if not Path(path).resolve().is_relative_to(repo.resolve()):
            raise CheckError(f"the copy imports crawlies from {path}, not from the copy in {repo}")


# -- running ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Outcome:
    """One run of the suite: ``status`` is ``passed``, ``failed`` or ``timeout``."""

    status: str
    first_failure: str
    seconds: float


def selected_test_files(repo: Path, patterns: list[str], focus: tuple[str, ...]) -> list[str]:
    """tests/test_*.py of the copy matching ``patterns`` (all when none), ``focus`` ones first."""
    names = sorted(p.name for p in (repo / "tests").glob("test_*.py"))
    if patterns:
        for pattern in patterns:
            if not fnmatch.filter(names, pattern):
                raise CheckError(f"--tests {pattern!r}: expected a pattern matching files in tests/, matched none")
        names = [n for n in names if any(fnmatch.fnmatch(n, p) for p in patterns)]
    first = [n for n in focus if n in names]
    return [f"tests/{n}" for n in first + [n for n in names if n not in first]]


def run_suite(repo: Path, site: Path, files: list[str], timeout: float) -> Outcome:
    """``pytest -x -q -p no:cacheprovider FILES`` in the copy, in its own process group (killed on timeout)."""
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *files]
    start = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=repo, env=child_env(site), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        return Outcome("timeout", f"(no result in {timeout:.0f} s)", time.monotonic() - start)
    seconds = time.monotonic() - start
    if proc.returncode in (4, 5):  # usage error, no tests: the script's fault, not the mutation's
        raise CheckError(f"pytest exited {proc.returncode} in {repo}: {out.strip().splitlines()[-1:]}")
    if proc.returncode == 0:
        return Outcome("passed", "", seconds)
    failures = FAILURE_LINE.findall(out)
    first = failures[0] if failures else f"(pytest exited {proc.returncode})"
    return Outcome("failed", first, seconds)


def check_one(snapshot_root: Path, mutation: Mutation | None, patterns: list[str], timeout: float) -> Outcome:
    """The suite's outcome on a fresh copy of the snapshot with ``mutation`` (none: the baseline) applied."""
    with tempfile.TemporaryDirectory(prefix="crawlies-mutation-") as tmp:
        repo = make_copy(snapshot_root, Path(tmp), mutation)
        site = Path(tmp) / "site"
        check_imports_copy(repo, site)
        focus = mutation.focus if mutation else ()
        return run_suite(repo, site, selected_test_files(repo, patterns, focus), timeout)


# -- report -------------------------------------------------------------------------------------------------
def machine() -> str:
    """``"<cores>-core <CPU model>, CPU only"`` (or the GPUs nvidia-smi lists)."""
    from bench_args import cpu_name  # a sibling script module (scripts/ is on the path when this one runs)

    model = cpu_name()
    try:
        gpus = subprocess.run(["nvidia-smi", "-L"], capture_output=True, text=True, timeout=30).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        gpus = ""
    return f"{os.cpu_count()}-core {model}, " + ("; ".join(gpus.splitlines()) if gpus else "CPU only")


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True).stdout.strip()


def git_commit(root: Path) -> str:
    """HEAD's short hash, saying so when tracked files have uncommitted changes."""
    commit = _git(root, "rev-parse", "--short", "HEAD") or "unknown"
    changed = _git(root, "status", "--porcelain", "--untracked-files=no")
    return commit + (" (with uncommitted changes)" if changed else "")


def markdown(rows: list[tuple[Mutation, Outcome]], baseline: Outcome | None, command: str, machine_text: str,
             tree: tuple[str, str]) -> str:
    caught = sum(o.status == "failed" for _, o in rows)
    lines = [
        "# Mutation check",
        "",
        "Does the test suite catch small deliberate bugs? `scripts/mutation_check.py` applied each edit below, one "
        "at a time, to a fresh copy of the tree below and ran the suite there (`pytest -x -q -p "
        "no:cacheprovider`, the copy importing its own mutated code); a mutation is caught when a test fails.",
        "",
        f"- Date: {datetime.date.today().isoformat()}",
        f"- Commit: {tree[0]}",
        f"- Tree: {tree[1]}",
        f"- Command: `{command}`",
        f"- Machine: {machine_text}",
        "- Baseline (the unmutated copy): " + ("not run (--skip-baseline)" if baseline is None else
                                               f"passed in {baseline.seconds:.0f} s"),
        "",
        f"**{caught} of {len(rows)} mutations caught.**",
        "",
        "| mutation | bug | file | caught | first failing test | seconds |",
        "|---|---|---|---|---|---:|",
    ]
    for m, o in rows:
        verdict = {"failed": "yes", "passed": "**no**", "timeout": "timeout"}[o.status]
        test = f"`{o.first_failure}`" if o.status == "failed" else "—"
        lines.append(f"| `{m.name}` | {m.description} | `{m.path}` | {verdict} | {test} | {o.seconds:.0f} |")
    return "\n".join(lines) + "\n"


# -- command line -------------------------------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not usage + message
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _split(values: list[str]) -> list[str]:
    return [v for text in values for v in text.split(",") if v]


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = _Parser(prog="mutation_check.py", description=__doc__.split("\n\n")[0],
                epilog="Mutations: " + ", ".join(m.name for m in MUTATIONS))
    p.add_argument("--list", action="store_true", help="list the mutations (name, file, bug) and exit")
    p.add_argument("--only", action="append", default=[], metavar="NAME",
                   help="run only these mutations (repeat, or comma-separate)")
    p.add_argument("--tests", action="append", default=[], metavar="PATTERN",
                   help="run only test files in tests/ whose names match this glob, e.g. 'test_ga_*.py' (repeat, "
                        "or comma-separate; default: every tests/test_*.py)")
    p.add_argument("--out", type=Path, metavar="FILE", help="write the results as a Markdown file")
    p.add_argument("--timeout", type=float, default=1800.0, metavar="S",
                   help="seconds one run of the suite may take (default 1800); past it the mutation reads 'timeout'")
    p.add_argument("--skip-baseline", action="store_true", help="do not first check that the unmutated copy passes")
    p.add_argument("--rev", metavar="COMMIT",
                   help="check the files git holds at this commit (e.g. HEAD) instead of the working tree")
    p.add_argument("--add", action="append", default=[], metavar="PATH",
                   help="with --rev: lay this working-tree file over the commit's (repeat, or comma-separate)")
    p.add_argument("--machine", metavar="TEXT", help="the machine as the report names it (default: detected)")
    args = p.parse_args(argv)
    args.only, args.tests, args.add = _split(args.only), _split(args.tests), _split(args.add)
    if args.add and args.rev is None:
        p.error("--add: expected --rev too (without it the whole working tree is checked)")
    known = {m.name for m in MUTATIONS}
    unknown = [n for n in args.only if n not in known]
    if unknown:
        p.error(f"--only: unknown mutation {unknown[0]!r}; expected one of {', '.join(sorted(known))}")
    if not args.timeout > 0:
        p.error(f"--timeout: expected seconds > 0, got {args.timeout:g}")
    return args


def _minutes(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.0f} min"


def run_all(args: argparse.Namespace, chosen: list[Mutation]):
    """Snapshot the tree, run the baseline (unless skipped), then every chosen mutation: (rows, baseline, the tree
    described)."""
    with tempfile.TemporaryDirectory(prefix="crawlies-mutation-snapshot-") as session:
        tree = Path(session) / "tree"
        described = snapshot(ROOT, tree, rev=args.rev, added=tuple(args.add))
        for m in chosen:
            m.apply((tree / m.path).read_text())
        baseline = None
        if not args.skip_baseline:
            print("baseline: the unmutated copy ...", file=sys.stderr, flush=True)
            baseline = check_one(tree, None, args.tests, args.timeout)
            if baseline.status != "passed":
                raise CheckError(f"the unmutated copy does not pass its tests ({baseline.status}: "
                                 f"{baseline.first_failure}); fix that first, or pass --skip-baseline")
            print(f"baseline: passed in {baseline.seconds:.0f} s", file=sys.stderr, flush=True)
        rows: list[tuple[Mutation, Outcome]] = []
        for k, m in enumerate(chosen, 1):
            print(f"[{k}/{len(chosen)}] {m.name} ({m.path}) ...", file=sys.stderr, flush=True)
            outcome = check_one(tree, m, args.tests, args.timeout)
            rows.append((m, outcome))
            mean = sum(o.seconds for _, o in rows) / len(rows)
            verdict = {"failed": f"caught by {outcome.first_failure}", "passed": "NOT CAUGHT",
                       "timeout": "timed out"}[outcome.status]
            print(f"[{k}/{len(chosen)}] {m.name}: {verdict} in {outcome.seconds:.0f} s; "
                  f"ETA {_minutes(mean * (len(chosen) - k))}", file=sys.stderr, flush=True)
    return rows, baseline, described


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    chosen = [m for m in MUTATIONS if not args.only or m.name in args.only]
    try:
        selected_test_files(ROOT, args.tests, ())  # a pattern that matches nothing fails before any run
        for m in chosen:  # every edit must apply before anything runs
            m.apply((ROOT / m.path).read_text())
        if args.list:
            width = max(len(m.name) for m in chosen)
            for m in chosen:
                print(f"{m.name:<{width}}  {m.path:<22}  {m.description}")
            return 0
        rows, baseline, tree = run_all(args, chosen)
    except CheckError as exc:
        print(f"mutation_check.py: error: {exc}", file=sys.stderr)
        return 2
    given = argv if argv is not None else sys.argv[1:]
    command = shlex.join([".venv/bin/python", "scripts/mutation_check.py", *given])
    report = markdown(rows, baseline, command, args.machine or machine(), tree)
    if args.out:
        args.out.write_text(report)
    width = max(len(m.name) for m, _ in rows)
    for m, o in rows:
        verdict = {"failed": "caught", "passed": "NOT CAUGHT", "timeout": "timeout"}[o.status]
        print(f"{m.name:<{width}}  {verdict:<10}  {o.seconds:6.0f} s  {o.first_failure}")
    return 0 if all(o.status == "failed" for _, o in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
