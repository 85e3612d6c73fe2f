"""Writing files so that a crash, a cancel or a full disk never leaves a truncated file under
the final name: write ``NAME.part.SUFFIX`` beside it, then rename (atomic on one filesystem)."""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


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
