"""Output files written whole or not at all: a temp file beside the target, then ``os.replace``.

A full disk, an encoder that fails or a kill mid-write then leaves the old file (or none) — never a truncated
or 0-byte one — and the temp file is removed on failure. The temp file's name comes from
:func:`crawlies.creatures.format.temp_file_beside`, the one the run directories and creature files use.
"""

from __future__ import annotations

import os
from pathlib import Path

from crawlies.creatures.format import temp_file_beside

__all__ = ["AtomicOutput", "atomic_output", "atomic_write_text"]


class AtomicOutput:
    """A temp file beside ``path`` to be written and then committed onto ``path`` (or discarded).

    As a context manager it yields the temp path, commits when the block ends normally and discards on any
    exception (``KeyboardInterrupt`` included)::

        with atomic_output("clip.glb") as tmp:
            tmp.write_bytes(data)

    Attributes:
        path: The output file.
        temp: The temp file (created empty, hidden, in ``path``'s directory).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self.temp = temp_file_beside(self.path)
        os.close(fd)
        self._open = True

    def commit(self) -> Path:
        """Flush the temp file to disk and rename it onto :attr:`path`; on failure discard it and raise."""
        try:
            fd = os.open(self.temp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(self.temp, self.path)
        except BaseException:
            self.discard()
            raise
        self._open = False
        return self.path

    def discard(self) -> None:
        """Remove the temp file (idempotent); :attr:`path` is left as it was."""
        self.temp.unlink(missing_ok=True)
        self._open = False

    def __enter__(self) -> Path:
        return self.temp

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self._open:
            return
        if exc_type is None:
            self.commit()
        else:
            self.discard()


def atomic_output(path: str | os.PathLike[str]) -> AtomicOutput:
    """An :class:`AtomicOutput` for ``path`` (its directory is created if missing)."""
    return AtomicOutput(path)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` so that ``path`` holds either the old or the new content, never a mix (temp file in
    the same directory, fsync, ``os.replace``, fsync of the directory)."""
    path = Path(path)
    fd, tmp = temp_file_beside(path)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_directory(path.parent)
    return path


def _fsync_directory(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return  # not every platform opens directories
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
