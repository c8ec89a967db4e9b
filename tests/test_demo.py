"""`crawlies demo --quick` runs end to end: evolves, renders best.mp4, plots fitness.png."""

from __future__ import annotations

import pytest

from crawlies.cli import main


@pytest.mark.slow
def test_demo_quick_end_to_end(tmp_path, capsys):
    """The quick demo writes a decodable MP4, a fitness plot and a run directory, and resumes in place."""
    import imageio.v3 as iio

    out = tmp_path / "demo"
    argv = ["demo", "--quick", "--out", str(out), "--generations", "2", "--population", "8", "--device", "cpu"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    for name in ("best.mp4", "fitness.png", "best.json", "log.csv", "config.toml"):
        assert (out / name).exists(), name
        assert str(out) in text
    frames = iio.imread(out / "best.mp4")
    assert frames.shape[1:] == (360, 480, 3) and frames.shape[0] >= 100
    assert frames.std() > 5  # not a blank video
    # The demo's walk must also repeat itself (a loopable gait, not a tumble): the run records the weight.
    config = (out / "config.toml").read_text()
    assert "loop_weight = 40.0" in config
    assert 'controller = "gait"' in config and 'name = "natural-walk"' in config
    assert 'optimizer = "cmaes"' in config  # the gait genome is a vector: CMA-ES (benchmarks/gait/cmaes)
    assert "walked" in text and "loop weight 40" in text
    # The summary prints the gait numbers of the same replay that gait.json and the diagram describe.
    import json

    gait = json.loads((out / "gait.json").read_text())
    assert (out / "gait-diagram.png").stat().st_size > 0 and "| stance slip |" in (out / "gait.md").read_text()
    assert f"walked {gait['forward_distance']:.2f} m along its heading" in text
    assert f"gait: {gait['gait']}" in text
    # Running again continues the same run directory instead of failing or starting over.
    assert main(argv) == 0
