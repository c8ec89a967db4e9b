"""Package versions: one function gathers them (crawlies.optim.versions), every result file records them
(best.json, evolve checkpoints; compare's run files in test_compare.py), files from before they were recorded
load as unknown, and a resume under other versions says so."""

from __future__ import annotations

import json
import logging
import sys

import crawlies
from crawlies.optim.versions import (
    PACKAGES,
    describe_versions,
    package_versions,
    recorded_versions,
    version_differences,
    version_fields,
)

SMALL = {"population": 10, "generations": 3, "seconds": 0.5, "device": "cpu"}


def test_the_versions_are_the_installed_ones_and_round_trip_through_a_document():
    """package_versions names crawlies, warp, numpy, cmaes, nlopt and Python with the imported modules' versions;
    version_fields -> recorded_versions gives them back, a document without fields gives none (unknown), and
    only packages both sides record can differ."""
    import cmaes
    import nlopt
    import numpy as np
    import warp as wp

    here = package_versions()
    assert PACKAGES == ("crawlies", "warp", "numpy", "cmaes", "nlopt", "python")
    assert here == {"crawlies": crawlies.__version__, "warp": wp.__version__, "numpy": np.__version__,
                    "cmaes": cmaes.__version__, "nlopt": nlopt.__version__, "python": sys.version.split()[0]}
    doc = {"fitness": 1.0, **version_fields()}
    assert recorded_versions(doc) == here and recorded_versions({"fitness": 1.0}) == {}
    assert version_differences({**here, "numpy": "1.0.0"}, here) == [("numpy", "1.0.0", here["numpy"])]
    assert version_differences({"numpy": "1.0.0"}, {"warp": "0.9.0"}) == []  # nothing both record
    assert version_differences({**here, "warp": "0.9.0"}, here, packages=("numpy",)) == []
    assert describe_versions({"numpy": "2.4.6", "python": "3.11.7", "cmaes": None}) == (
        "numpy 2.4.6, cmaes not installed, Python 3.11.7")
    assert describe_versions({}) == "none recorded"
    package_versions()["numpy"] = "changed"  # a copy: the next caller is not affected
    assert package_versions() == here


def test_evolve_records_every_version_and_a_resume_under_other_versions_says_so(tmp_path, caplog):
    """best.json and every checkpoint record all six versions; resuming from a checkpoint written with another
    Warp warns, naming the file and both versions, and the run still resumes."""
    from crawlies.runs import checkpoint_text

    out = tmp_path / "run"
    crawlies.evolve("worm-2d", out=out, seed=1, **SMALL)
    here = package_versions()
    assert recorded_versions(json.loads((out / "best.json").read_text())) == here
    checkpoint = sorted((out / "checkpoints").glob("gen_*.json"))[-1]
    body = json.loads(checkpoint.read_text())
    assert recorded_versions(body["payload"]) == here
    checkpoint.write_text(checkpoint_text({**body["payload"], "warp_version": "0.9.0"},
                                          format_version=body["format_version"]))
    with caplog.at_level(logging.WARNING, logger="crawlies.evolve"):
        result = crawlies.evolve(out=out, resume=True, generations=4)
    assert result.resumed_from == checkpoint
    assert (f"resume: {checkpoint} was written with warp 0.9.0 (here {here['warp']}); the resumed run need not end "
            "as an uninterrupted one") in caplog.text
    caplog.clear()
    crawlies.evolve(out=out, resume=True, generations=5)  # its own checkpoints: nothing to say
    assert "was written with" not in caplog.text
