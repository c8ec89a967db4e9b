"""Mutated creature files, configs, best.json files and checkpoints never end in a traceback or a hang.

The strategies are scripts/fuzz_inputs.py's (which runs >= 10,000 cases for benchmarks/fuzz/); here a bounded
number of examples per kind, with a fixed seed so a failure repeats.
"""

from __future__ import annotations

import pytest
from test_scripts import _script

fuzz_inputs = _script("fuzz_inputs")

EXAMPLES = {"creature": 300, "config": 120, "best": 80, "checkpoint": 40}


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    return fuzz_inputs.Fixtures.make(tmp_path_factory.mktemp("fuzz"))


@pytest.mark.parametrize("kind", fuzz_inputs.KINDS)
def test_fuzzed_inputs_end_in_a_clean_line(kind, fixtures):
    """Every fuzzed input of this kind is accepted or refused with one line: no traceback, no hang, and a
    damaged checkpoint never changes how a resumed run ends."""
    tally = fuzz_inputs.Tally()
    fuzz_inputs.fuzz(kind, fixtures, tally, examples=EXAMPLES[kind], timeout=60.0, seed=1)
    counts = tally.counts[kind]
    assert sum(counts.values()) == EXAMPLES[kind]
    assert counts["traceback"] == 0 and counts["hang"] == 0 and counts["diverged"] == 0, "\n".join(tally.examples)
    if kind == "checkpoint":  # a damaged newest checkpoint is skipped: the resume ends as the uninterrupted run
        assert counts["ok"] == EXAMPLES[kind]
    else:
        assert counts["clean"] > 0  # the mutations do reach the checks
