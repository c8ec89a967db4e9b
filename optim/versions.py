"""The package versions a result depends on, gathered in one place and recorded with every result file.

A run's numbers are exact only under the versions that made them: Warp compiles the kernels, NumPy's bundled
LAPACK does the SVD of the gait tasks and CMA-ES's eigendecompositions (whose last bits change between
releases), ``cmaes`` and ``nlopt`` are the optimizers, Python runs the rest. ``best.json``
(:func:`crawlies.replays.best_document`), checkpoints and compare's run files record
:func:`package_versions` as ``<name>_version`` fields (:func:`version_fields`); files from before a field
existed simply lack it, and :func:`recorded_versions` leaves such a package out (unknown, not different).

Versions are read from the installed distributions' metadata (no heavy import), so this layer needs neither
the ``crawlies`` facade above it nor the optimizers' packages to be importable.
"""

from __future__ import annotations

import functools
import platform
from collections.abc import Iterable, Mapping
from importlib import metadata
from typing import Any

__all__ = ["PACKAGES", "describe_versions", "drift_from_here", "package_versions", "recorded_versions",
           "version_differences", "version_fields"]

#: Name recorded -> distribution name, in the order files and summaries list them (``python``: the interpreter).
_DISTRIBUTIONS = {"crawlies": "crawlies", "warp": "warp-lang", "numpy": "numpy", "cmaes": "cmaes", "nlopt": "nlopt"}
#: Every package recorded, in order.
PACKAGES: tuple[str, ...] = (*_DISTRIBUTIONS, "python")


@functools.cache
def _installed() -> tuple[tuple[str, str | None], ...]:
    found: list[tuple[str, str | None]] = []
    for name, distribution in _DISTRIBUTIONS.items():
        try:
            found.append((name, metadata.version(distribution)))
        except metadata.PackageNotFoundError:
            found.append((name, None))  # an optional package (cmaes, nlopt) not installed
    return (*found, ("python", platform.python_version()))


def package_versions() -> dict[str, str | None]:
    """``name -> version`` of every package in :data:`PACKAGES` here (``None``: not installed)."""
    return dict(_installed())


def version_fields(versions: Mapping[str, str | None] | None = None) -> dict[str, str | None]:
    """``versions`` (default: :func:`package_versions`) as a result file's fields, ``{"warp_version": ...}``."""
    versions = package_versions() if versions is None else versions
    return {f"{name}_version": version for name, version in versions.items()}


def recorded_versions(doc: Mapping[str, Any]) -> dict[str, str | None]:
    """The versions a result document records in its ``<name>_version`` fields; a package it has no field for
    is left out (the file predates the field: unknown)."""
    return {name: doc[f"{name}_version"] for name in PACKAGES if f"{name}_version" in doc}


def version_differences(a: Mapping[str, str | None], b: Mapping[str, str | None], *,
                        packages: Iterable[str] = PACKAGES) -> list[tuple[str, str | None, str | None]]:
    """``(package, version in a, version in b)`` for each of ``packages`` both record, where they differ."""
    return [(name, a[name], b[name]) for name in packages if name in a and name in b and a[name] != b[name]]


def drift_from_here(doc: Mapping[str, Any], *, packages: Iterable[str] = PACKAGES) -> list[str]:
    """What result document ``doc`` was written with that differs from the versions here, one
    ``"warp 1.19.0 (here 1.20.1)"`` per package of ``packages`` it records (empty: no difference known)."""
    return [f"{name} {then} (here {now})"
            for name, then, now in version_differences(recorded_versions(doc), package_versions(), packages=packages)]


def describe_versions(versions: Mapping[str, str | None]) -> str:
    """``"crawlies 0.1.0, warp 1.20.1, ..., Python 3.11.7"`` (``"none recorded"`` when empty)."""
    parts = [f"{'Python' if name == 'python' else name} {'not installed' if v is None else v}"
             for name in PACKAGES if name in versions for v in (versions[name],)]
    return ", ".join(parts) or "none recorded"
