"""scripts/mutation_check.py lists its mutations, applies one to a copy that imports its own code, and reports it;
and the tests its first run showed missing (each names the mutation it catches)."""

from __future__ import annotations

import hashlib
import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "mutation_check.py"
# Inside a mutation check's copy the script is not run: the copy is no git checkout to copy, and its mutated file
# no longer holds that mutation's text, which the script checks before anything else.
outside_a_copy = pytest.mark.skipif(bool(os.environ.get("CRAWLIES_MUTATION_CHECK_COPY")),
                                    reason="running inside a mutation check's copy")


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=300)


def _module():
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        return importlib.import_module("mutation_check")
    finally:
        sys.path.remove(str(ROOT / "scripts"))


@outside_a_copy
def test_list_names_every_mutation_and_each_applies_to_the_current_code():
    """--list prints one line per mutation (each edit's text found exactly once, or the script fails), covering
    the force law, damping, crossover, mutation operators, loop RMS, slip and fitness sign."""
    res = _run("--list")
    assert res.returncode == 0, res.stderr
    names = [line.split()[0] for line in res.stdout.splitlines()]
    assert names == [m.name for m in _module().MUTATIONS]
    required = ("force-law-sign", "spring-damping-scale", "crossover-identity-opcodes", "crossover-identity-vectors",
                "replace-op-off", "perturb-op-off", "insert-op-off", "delete-op-off", "point-mutation-off",
                "subtree-mutation-off", "gaussian-mutation-off", "loop-error-rms-to-mean", "stance-slip-off",
                "fitness-sign-walk")
    for name in required:
        assert name in names


@outside_a_copy
def test_a_mutation_is_caught_in_a_copy_and_the_checkout_is_untouched(tmp_path):
    """The identity op-code crossover, applied to a copy, fails the operator tests there (so the copy imports its
    mutated code, not this checkout's), the Markdown table says so, and this checkout's file is unchanged."""
    before = hashlib.sha256((ROOT / "optim" / "operators.py").read_bytes()).hexdigest()
    out = tmp_path / "check.md"
    res = _run("--only", "crossover-identity-opcodes", "--tests", "test_operator_semantics.py", "--out", str(out))
    assert res.returncode == 0, res.stderr[-2000:]
    assert hashlib.sha256((ROOT / "optim" / "operators.py").read_bytes()).hexdigest() == before
    assert "baseline: passed" in res.stderr and "[1/1] crossover-identity-opcodes" in res.stderr
    report = out.read_text()
    assert "**1 of 1 mutations caught.**" in report and "- Baseline (the unmutated copy): passed" in report
    row = next(line for line in report.splitlines() if line.startswith("| `crossover-identity-opcodes`"))
    assert "| yes | `tests/test_operator_semantics.py::test_one_point_crossover" in row


@outside_a_copy
def test_a_mutation_the_selected_tests_miss_is_reported_not_caught(tmp_path):
    """A loop-metric bug is invisible to the operator tests: reported as not caught, with exit status 1."""
    out = tmp_path / "check.md"
    res = _run("--only", "loop-error-rms-to-mean", "--tests", "test_operator_semantics.py", "--skip-baseline",
               "--out", str(out))
    assert res.returncode == 1, res.stderr[-2000:]
    assert "NOT CAUGHT" in res.stderr and "**0 of 1 mutations caught.**" in out.read_text()


@outside_a_copy
@pytest.mark.parametrize(("args", "message"), [
    (("--only", "no-such-bug"), "--only: unknown mutation 'no-such-bug'"),
    (("--tests", "test_nothing_*.py", "--skip-baseline", "--only", "force-law-sign"), "matched none"),
])
def test_bad_arguments_fail_with_one_line(args, message):
    """An unknown mutation or a test pattern matching nothing is a one-line error with exit status 2."""
    res = _run(*args)
    assert res.returncode == 2 and message in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_an_edit_whose_text_is_not_found_exactly_once_is_an_error():
    """A mutation must apply exactly once: text missing or repeated is a CheckError naming the mutation and file."""
    mc = _module()
    m = mc.Mutation("demo", "x.py", "a = 1", "a = 2", "demo")
    assert m.apply("b = 0\na = 1\n") == "b = 0\na = 2\n"
    for text, count in (("b = 0\n", 0), ("a = 1\na = 1\n", 2)):
        with pytest.raises(mc.CheckError, match=rf"mutation demo: x.py: expected its text once, found it {count}"):
            m.apply(text)
