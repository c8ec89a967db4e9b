"""A recorded rollout of one world: what the simulator returns and the renderer and exporters consume."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.spec import CreatureSpec

TRAJECTORY_FORMAT_VERSION = 1


@dataclass(frozen=True, eq=False)
class Trajectory:
    """One world's recorded frames.

    Attributes:
        times: Frame times [s], shape (F,).
        positions: Node positions [m], shape (F, node_count, 3).
        muscle_length: Muscle lengths divided by their rest lengths [-], shape (F, muscle_count).
        muscle_command: Muscle commands in [-1, 1] (negative = contract), shape (F, muscle_count).
        claw_grip: 1 where a claw grips the ground, else 0, shape (F, claw_count).
        channel_command: Every controller channel's command (muscles, actuated angular springs, claws),
            shape (F, channel_count); ``None`` when not recorded.
        failed: The world blew up (NaN/inf or out of bounds) and was frozen.
        failed_step: Step at which it failed, or -1.
        creature: The spec that was simulated, when known.
        metadata: Free-form JSON-serialisable extras (task, fitness, controller, ...).
    """

    times: NDArray[np.float64]
    positions: NDArray[np.float64]
    muscle_length: NDArray[np.float64]
    muscle_command: NDArray[np.float64]
    claw_grip: NDArray[np.float64]
    failed: bool = False
    failed_step: int = -1
    channel_command: NDArray[np.float64] | None = None
    creature: CreatureSpec | None = None
    metadata: dict = field(default_factory=dict)

    @property
    def frame_count(self) -> int:
        return int(self.times.shape[0])

    @property
    def com(self) -> NDArray[np.float64]:
        """Centre of mass per frame [m], shape (F, 3); unweighted mean when the creature is unknown."""
        if self.creature is None:
            return self.positions.mean(axis=1)
        m = self.creature.masses
        return (self.positions * m[None, :, None]).sum(axis=1) / m.sum()

    def save(self, path: str | Path) -> Path:
        """Write an ``.npz`` (arrays plus the creature and metadata as JSON; no pickles), replacing ``path``."""
        from crawlies.creatures.atomic import atomic_output
        from crawlies.creatures.format import spec_to_dict

        path = Path(path)
        extra = {
            "format_version": TRAJECTORY_FORMAT_VERSION,
            "failed": bool(self.failed),
            "failed_step": int(self.failed_step),
            "creature": spec_to_dict(self.creature) if self.creature is not None else None,
            "metadata": self.metadata,
        }
        arrays: dict[str, np.ndarray] = {
            "times": self.times, "positions": self.positions, "muscle_length": self.muscle_length,
            "muscle_command": self.muscle_command, "claw_grip": self.claw_grip,
            **({} if self.channel_command is None else {"channel_command": self.channel_command}),
            "info": np.array(json.dumps(extra)),
        }
        # Through a temp file: a full disk or a kill leaves the old file (or none), never a truncated one.
        with atomic_output(path) as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]  # numpy's stubs match **kwds to allow_pickle
        return path

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        """Read a file written by :meth:`save`; raises ``ValueError`` naming the file when malformed."""
        from crawlies.creatures.format import spec_from_dict
        from crawlies.creatures.textfile import load_npz_arrays, parse_json

        path = Path(path)
        try:
            arrays = load_npz_arrays(path)
        except FileNotFoundError:
            raise
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path}: not a crawlies trajectory (.npz): {exc}") from exc
        required = ("times", "positions", "muscle_length", "muscle_command", "claw_grip", "info")
        missing = [k for k in required if k not in arrays]
        if missing:
            raise ValueError(f"{path}: trajectory file lacks arrays {missing}")
        info = parse_json(str(arrays["info"]), source=str(path))
        if not isinstance(info, dict):
            raise ValueError(f"{path}: info: expected a JSON table, got {type(info).__name__}")
        if info.get("format_version") != TRAJECTORY_FORMAT_VERSION:
            raise ValueError(
                f"{path}: format_version: expected {TRAJECTORY_FORMAT_VERSION}, got {info.get('format_version')!r}"
            )
        creature = spec_from_dict(info["creature"], source=str(path)) if info.get("creature") else None
        return cls(
            times=arrays["times"],
            positions=arrays["positions"],
            muscle_length=arrays["muscle_length"],
            muscle_command=arrays["muscle_command"],
            claw_grip=arrays["claw_grip"],
            channel_command=arrays.get("channel_command"),
            failed=bool(info["failed"]),
            failed_step=int(info["failed_step"]),
            creature=creature,
            metadata=info.get("metadata", {}),
        )
