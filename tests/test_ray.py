"""crawlies on a Ray cluster that the test starts on this machine (loopback, 2 CPUs): island evolve on Ray
actors equals in-process islands; a compare on Ray equals the local compare, and survives a killed worker."""

from __future__ import annotations

import csv
import json
import logging
import os
import signal
import threading
import time
from pathlib import Path

import pytest

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # Ray's switch to bind the node to loopback
ray = pytest.importorskip("ray")

import crawlies  # noqa: E402
from crawlies.cli import main  # noqa: E402
from crawlies.distributed import ray_executor  # noqa: E402
from crawlies.optim.compare import compare  # noqa: E402
from crawlies.runs import read_log  # noqa: E402

SMALL = {"population": 8, "generations": 4, "seconds": 0.5, "device": "cpu", "seed": 3}
ISLANDS = {"islands": 2, "migration_interval": 2, "migrants": 2}
#: 4 runs of a few seconds each on one core; a checkpoint after every iteration, so a killed run has one.
COMPARE = {"optimizers": ("ga", "cmaes"), "creatures": ("worm-2d",), "tasks": ("walk",), "seeds": (0, 1),
           "budget": 320, "seconds": 3.0, "checkpoints": 4, "device": "cpu", "video": False,
           "checkpoint_seconds": 1e-3, "sections": {"ga": {"population": 8}}}


@pytest.fixture(scope="module")
def cluster():
    """A fresh local Ray instance with 2 CPUs and a small object store, shut down after the module."""
    if ray.is_initialized():
        ray.shutdown()
    ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=80 * 1024**2,
             logging_level=logging.WARNING, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def local_compare(tmp_path_factory) -> Path:
    """The reference: the same compare in this process."""
    out = tmp_path_factory.mktemp("local-compare")
    compare(out=out, **COMPARE)
    return out


def _results_without_wall(out: Path) -> list[dict[str, str]]:
    with open(out / "results.csv", newline="") as fh:
        return [{k: v for k, v in row.items() if k != "wall_seconds"} for row in csv.DictReader(fh)]


def _best(path: Path) -> dict:
    return json.loads((path / "best.json").read_text())


def _log_without_wall(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k != "wall_seconds"} for row in read_log(path)]


def test_cluster_is_on_loopback_with_two_cpus(cluster):
    """The test cluster is this machine's loopback node with exactly 2 CPUs."""
    resources = cluster.cluster_resources()
    assert resources["CPU"] == 2 and "node:127.0.0.1" in resources


def test_island_evolve_on_ray_equals_in_process_islands(cluster, tmp_path):
    """One Ray actor per island gives the same best.json and log (but wall time) as islands in one process."""
    local, remote = tmp_path / "local", tmp_path / "ray"
    crawlies.evolve("worm-2d", out=local, **SMALL, **ISLANDS)
    result = crawlies.evolve("worm-2d", out=remote, ray=True, **SMALL, **ISLANDS)
    assert _best(remote) == _best(local)
    assert _log_without_wall(remote / "log.csv") == _log_without_wall(local / "log.csv")
    assert result.rollouts == 2 * (8 + 4 * 6)


def test_ray_without_islands_is_an_error(cluster, tmp_path):
    """--ray applies to island runs; a single population asks for islands instead of silently ignoring it."""
    with pytest.raises(ValueError, match=r"ray: expected an island run \(islands >= 2\)"):
        crawlies.evolve("worm-2d", out=tmp_path / "run", ray=True, **SMALL)
    assert not (tmp_path / "run").exists()


def test_compare_on_ray_gives_the_local_results(cluster, local_compare, tmp_path, capsys):
    """`crawlies compare --ray`: runs as Ray tasks stream into the same results.csv (but wall time), summary
    and plot as a local compare; rerunning skips every finished run."""
    import tomli_w

    config = tmp_path / "compare.toml"
    config.write_text(tomli_w.dumps({k: v for k, v in COMPARE.items() if k != "sections"} | COMPARE["sections"]))
    out = tmp_path / "out"
    assert main(["compare", "--config", str(config), "--out", str(out), "--ray"]) == 0
    assert _results_without_wall(out) == _results_without_wall(local_compare)
    done = [line for line in capsys.readouterr().err.splitlines() if " done " in line]
    assert len(done) == 4 and (out / "summary.md").exists() and (out / "convergence.png").exists()
    again = compare(out=out, executor=ray_executor(), **COMPARE)
    assert again.ran == 0 and again.skipped == 4


def _busy_workers(raylet_pid: int) -> list[int]:
    """PIDs of this cluster's worker processes that are executing a compare run (by their Ray process title)."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            title = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")[0]
            ppid = int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        if ppid == raylet_pid and title == b"ray::_execute_on_worker":
            pids.append(int(entry))
    return pids


def test_compare_survives_a_killed_worker(cluster, local_compare, tmp_path):
    """SIGKILL of a worker mid-run: Ray retries that run from its checkpoint; every run is present once and
    the results equal the local compare's."""
    raylet_pid = ray._private.worker._global_node.all_processes["raylet"][0].process.pid
    killed: list[int] = []

    def kill_one_busy_worker() -> None:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            in_progress = list(tmp_path.glob("runs/**/*.checkpoint.json"))
            busy = _busy_workers(raylet_pid)
            if len(in_progress) >= 2 and busy:  # both running runs have a checkpoint to resume from
                os.kill(busy[0], signal.SIGKILL)
                killed.append(busy[0])
                return
            time.sleep(0.01)

    killer = threading.Thread(target=kill_one_busy_worker)
    killer.start()
    result = compare(out=tmp_path, executor=ray_executor(), **COMPARE)
    killer.join()
    assert killed, "no worker was killed (runs too short to catch one in progress?)"
    rows = _results_without_wall(tmp_path)
    assert rows == _results_without_wall(local_compare)
    runs = [(r["optimizer"], r["seed"], r["rollouts"]) for r in rows]
    assert len(runs) == len(set(runs)) == 4 * COMPARE["checkpoints"]
    assert result.ran == 4 and any(doc["resumed"] for doc in result.runs)
    assert not list(tmp_path.glob("runs/**/*.checkpoint.json"))


def test_resource_shares_and_device_choice():
    """Islands get whole CPUs when there are enough, else fractions that fit; GPUs are used where asked for."""
    from crawlies.distributed import _wants_gpu, resource_share

    assert resource_share(16, 4) == 4 and resource_share(2, 3) == 0.6666 and 3 * resource_share(2, 3) <= 2
    assert resource_share(8, 2, cap=1.0) == 1.0 and resource_share(1, 4, cap=1.0) == 0.25
    assert _wants_gpu({"cpu"}, 4) is False and _wants_gpu({None}, 0) is False and _wants_gpu({None}, 2) is True
    assert _wants_gpu({"cuda:0"}, 1) is True
    with pytest.raises(ValueError, match="expected a Ray cluster with a GPU"):
        _wants_gpu({"cuda:0"}, 0)


def test_bench_ray_smoke(cluster, capsys):
    """`scripts/bench_ray.py --smoke` runs on the connected cluster and prints its Markdown block."""
    import runpy

    bench = runpy.run_path(str(Path(__file__).resolve().parents[1] / "scripts" / "bench_ray.py"))
    assert bench["main"](["--smoke"]) == 0
    printed = capsys.readouterr().out
    assert "<!-- bench_ray: begin -->" in printed and "| Ray, 2 workers, cold |" in printed
    assert ray.is_initialized()
