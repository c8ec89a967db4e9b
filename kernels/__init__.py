"""Warp model/state/control, physics, device controllers, rollouts and fitness."""

import warp as _wp

# Library code stays quiet: no greeting or per-module compile lines on stdout.
_wp.config.log_level = _wp.LOG_WARNING
