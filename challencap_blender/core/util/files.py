"""Writing files so that a crash, a cancel or a full disk never leaves a truncated file under
the final name: write ``NAME.part.SUFFIX`` beside it, then rename (atomic on one filesystem)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path


def part_path(path: str | Path) -> Path:
    """The temporary name ``path`` is written under: 'motion.npz' -> 'motion.part.npz' (the suffix
    is kept, so writers that add one, such as numpy's savez, write exactly there)."""
    path = Path(path)
    return path.with_name(f"{path.stem}.part{path.suffix}")


@contextmanager
def atomic_write(path: str | Path) -> Iterator[Path]:
    """``with atomic_write(path) as tmp:`` write ``tmp``; on success it replaces ``path``, on any
    error (or KeyboardInterrupt) it is removed and ``path`` is left as it was. Creates the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = part_path(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns ``path``."""
    with atomic_write(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def check_output_folder(path: str | Path, flag: str = "--out") -> bool:
    """Make sure ``path`` is a folder this process can write into, before any work: created if
    missing (returns True then, so a failed run can remove it again). ValueError saying what to
    do for a file in its place, or a folder that cannot be written."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{p} is a file, not a folder: give {flag} a folder")
    created = not p.exists()
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / ".challencap-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ValueError(
            f"cannot write into {p} ({exc.strerror or exc}): give {flag} a folder you can write to"
        ) from None
    return created


def remove_if_empty(path: str | Path) -> None:
    """Remove the folder ``path`` if it is empty (a failed run leaves no trace)."""
    with suppress(OSError):
        Path(path).rmdir()
