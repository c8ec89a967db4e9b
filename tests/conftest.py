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


def arm_creature(dims: int, height: float = 0.2, *, claw: bool = False):
    """Six nodes in a zig-zag chain of bones, two muscles and four angular springs (two actuated), the lowest
    nodes ``height`` above the ground (their radius is 0.05 m: 0.052 rests them on it); with ``claw``, a claw
    on the last node too (every element kind)."""
    from crawlies.creatures import CreatureBuilder

    b = CreatureBuilder(dims, "arm")
    z = 0.0 if dims == 2 else 0.05
    p = [b.node((0.1 * i, height + 0.04 * (i % 2), z * (i % 3 - 1)), mass=0.1 + 0.02 * i) for i in range(6)]
    for i in range(5):
        b.bone(p[i], p[i + 1])
    b.muscle(p[0], p[2])
    b.muscle(p[3], p[5])
    b.angular_spring(p[0], p[1], p[2], stiffness=0.5)
    b.angular_spring(p[1], p[2], p[3], stiffness=0.5, actuated=True)
    b.angular_spring(p[2], p[3], p[4], stiffness=0.4, actuated=True, range=0.8)
    b.angular_spring(p[3], p[4], p[5], stiffness=0.3)
    if claw:
        b.claw(p[5], strength=5.0)
    return b.build()


@pytest.fixture
def unstable_spec():
    """See :func:`unstable_creature`."""
    return unstable_creature()


def gradient_error(problem, x, *, h: float = 1e-3) -> float:
    """|g − fd| / |fd| of a gradient problem at one point x (1, D): its gradient against central differences of
    its true fitness, every coordinate probed at ± h in one batch."""
    import numpy as np

    g = problem.gradient(x)[0]
    probes = np.concatenate([x + h * np.eye(problem.dimension), x - h * np.eye(problem.dimension)])
    f = problem.evaluate(probes)
    fd = (f[: problem.dimension] - f[problem.dimension :]) / (2 * h)
    return float(np.linalg.norm(g - fd) / np.linalg.norm(fd))
