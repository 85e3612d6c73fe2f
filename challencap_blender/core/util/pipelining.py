"""Overlap I/O-bound steps with the work between them: decoding ahead of a consumer, encoding
behind a producer, each in a background thread (OpenCV's decoder and encoder release the GIL)."""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")
_DONE = object()


def prefetched(items: Iterable[T], depth: int = 4) -> Iterator[T]:
    """``items``, produced by a background thread up to ``depth`` ahead of the consumer. The
    producer's exception is raised here, where its item would have come; closing the generator
    (a ``break``, a cancel) stops the producer at its next item."""
    slots: queue.Queue = queue.Queue(maxsize=max(1, depth))
    stop = threading.Event()

    def produce() -> None:
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        slots.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            slots.put(_DONE)
        except BaseException as exc:  # noqa: BLE001 (handed to the consumer)
            slots.put(exc)

    thread = threading.Thread(target=produce, name="challencap-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            item = slots.get()
            if item is _DONE:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        while thread.is_alive():  # unblock a producer waiting on a full queue
            try:
                slots.get_nowait()
            except queue.Empty:
                thread.join(0.05)


class Behind:
    """Calls ``consume(item)`` for each ``put`` item in a background thread, at most ``depth``
    behind; ``finish()`` waits for the last one. A failure in ``consume`` is raised by the next
    ``put`` or by ``finish``; ``abandon()`` drops what is left (a cancel)."""

    def __init__(self, consume: Callable[[T], None], depth: int = 4):
        self._consume, self._slots, self._error = consume, queue.Queue(maxsize=max(1, depth)), None
        self._dropping = threading.Event()  # abandon(): what is queued is skipped
        self._thread = threading.Thread(target=self._run, name="challencap-behind", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._slots.get()
            if item is _DONE:
                return
            if self._error is None and not self._dropping.is_set():
                try:
                    self._consume(item)
                except BaseException as exc:  # noqa: BLE001 (raised in the caller's thread)
                    self._error = exc

    def _raise(self) -> None:
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def put(self, item: T) -> None:
        self._raise()
        self._slots.put(item)

    def finish(self) -> None:
        if self._thread.is_alive():
            self._slots.put(_DONE)
            self._thread.join()
        self._raise()

    def abandon(self) -> None:
        self._dropping.set()
        if self._thread.is_alive():
            self._slots.put(_DONE)
            self._thread.join()
        self._error = None
