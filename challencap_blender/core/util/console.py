"""Our own lines on the terminal, everything the libraries print in a log file.

While ``quiet_console(log)`` is active, the process's file descriptors 1 and 2 go to ``log``:
there land Python's ``print`` and ``warnings`` from any library, logging handlers, and what C and
C++ code writes (Warp, TFLite, absl, Blender's renders and exporters, EGL). ``say`` and
TerminalProgress write to ``terminal()``: the stdout or stderr the process started with. Outside
``quiet_console`` (``--verbose``, the add-on, the tests) ``terminal()`` is ``sys.stdout`` /
``sys.stderr`` and nothing is redirected."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

_TERMINAL: dict[str, TextIO] = {}


def terminal(err: bool = True) -> TextIO:
    """The stream our own output goes to: the starting stderr (``err``) or stdout."""
    return _TERMINAL.get("err" if err else "out") or (sys.stderr if err else sys.stdout)


def say(text: str, err: bool = True) -> None:
    """One of our messages on the terminal (stderr; ``err=False``: stdout, e.g. the files written)."""
    print(text, file=terminal(err), flush=True)


def _terminal_stream(stream: TextIO, fd: int, saved: int) -> TextIO:
    """``stream`` itself unless it writes to descriptor ``fd`` (about to be redirected): then a
    new stream on ``saved``, the descriptor's copy. (A stream on no descriptor, such as a test's
    or an IDE's capture, keeps receiving our lines.)"""
    try:
        if stream.fileno() != fd:
            return stream
    except (AttributeError, OSError, ValueError):
        return stream
    return os.fdopen(os.dup(saved), "w", buffering=1, encoding="utf-8", errors="replace")


@contextlib.contextmanager
def quiet_console(log: str | Path) -> Iterator[Path]:
    """Send file descriptors 1 and 2 to ``log`` (appended, created with its folder) until the
    block ends; ``terminal()`` is the original pair meanwhile. Yields the log's path. Where the
    process has no usable descriptors 1 and 2 (a windowed Python), nothing is redirected."""
    log = Path(log)
    try:
        saved = os.dup(1), os.dup(2)
    except OSError:
        yield log
        return
    log.parent.mkdir(parents=True, exist_ok=True)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    sink = open(log, "ab", buffering=0)  # noqa: SIM115 - held open for the block
    own = {"out": _terminal_stream(sys.stdout, 1, saved[0]), "err": _terminal_stream(sys.stderr, 2, saved[1])}
    _TERMINAL.update(own)
    os.dup2(sink.fileno(), 1)
    os.dup2(sink.fileno(), 2)
    try:
        yield log
    finally:
        for stream in (sys.stdout, sys.stderr, *_TERMINAL.values()):
            with contextlib.suppress(Exception):
                stream.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for stream in _TERMINAL.values():
            if stream not in (sys.stdout, sys.stderr):
                stream.close()
        _TERMINAL.clear()
        for fd in saved:
            os.close(fd)
        sink.close()
