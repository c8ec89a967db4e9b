"""Warp model/state/control, physics, device controllers, rollouts and fitness."""

import warp as _wp

_wp.config.quiet = True
