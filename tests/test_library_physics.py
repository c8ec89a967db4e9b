"""Every built-in creature is physically sound: it settles and stays still, and survives hard actuation."""

from __future__ import annotations

import numpy as np
import pytest

from crawlies.creatures.format import list_creatures, load_creature
from crawlies.kernels.simulate import simulate

NAMES = [e.name for e in list_creatures()]


@pytest.fixture(scope="module")
def settled():
    """All built-ins in one mixed population, relaxed for 10 s."""
    specs = [load_creature(n) for n in NAMES]
    return dict(zip(NAMES, simulate(specs, seconds=10.0, device="cpu", record_every=100), strict=True))


@pytest.mark.parametrize("name", NAMES)
def test_settles_and_stays_still(settled, name):
    """With no actuation, no node moves more than 2 mm over the last 5 of 10 s."""
    traj = settled[name]
    assert not traj.failed
    drift = np.abs(traj.positions[-1] - traj.positions[50]).max()
    assert drift < 2e-3, f"{name} drifted {drift * 1e3:.2f} mm"


@pytest.fixture(scope="module")
def shaken():
    """All built-ins driven by random bang-bang commands (full range, new every 0.1 s) for 10 s."""
    specs = [load_creature(n) for n in NAMES]
    rng = np.random.default_rng(0)
    tables = [np.sign(rng.uniform(-1, 1, (100, s.channel_count))) for s in specs]
    return dict(zip(NAMES, simulate(specs, controls=tables, seconds=10.0, device="cpu", record_every=100),
                    strict=True))


@pytest.mark.parametrize("name", NAMES)
def test_survives_random_full_range_actuation(shaken, name):
    """Random full-range actuation for 10 s never trips the failure flag or sinks a node into the ground."""
    traj = shaken[name]
    assert not traj.failed
    spec = load_creature(name)
    radius = np.array([n.radius for n in spec.nodes])
    assert (traj.positions[:, :, 1] - radius).min() > -0.05
