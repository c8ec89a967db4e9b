"""Shared fixtures: the device list (cpu always, cuda:0 when present)."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def _devices() -> list[str]:
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    return ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])


DEVICES = _devices()


@pytest.fixture(params=DEVICES)
def device(request) -> str:
    """Every available Warp device."""
    return request.param


@pytest.fixture
def cuda_device() -> str:
    """The CUDA device, skipping the test when none is present."""
    if "cuda:0" not in DEVICES:
        pytest.skip("no CUDA device")
    return "cuda:0"


def unstable_creature():
    """A 2D creature that blows up within a few hundred steps (a stiff muscle on light nodes)."""
    from crawlies.creatures import CreatureBuilder

    b = CreatureBuilder(2, "unstable")
    i, j = b.node((0.0, 0.05), mass=0.01), b.node((0.2, 0.05), mass=0.01)
    b.muscle(i, j, stiffness=1e7, rest_length=0.1)
    return b.build()


@pytest.fixture
def unstable_spec():
    """See :func:`unstable_creature`."""
    return unstable_creature()
