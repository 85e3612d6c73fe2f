"""Edit an .mp4's container in place, for the bad-input tests (no ffmpeg here): the video
track's display matrix (a phone's portrait rotation metadata) and its sample durations (a
variable frame rate). Both are fixed-size fields of ISO-BMFF boxes, so the file's layout
does not change."""

from __future__ import annotations

import struct
from pathlib import Path

CONTAINERS = {b"moov", b"trak", b"mdia", b"minf", b"stbl", b"edts"}


def _boxes(data: bytes, start: int, end: int):
    """(type, offset of the box, offset of its payload, end) of each box in data[start:end]."""
    i = start
    while i + 8 <= end:
        size, kind = struct.unpack(">I4s", data[i : i + 8])
        header = 8
        if size == 1:
            size, header = struct.unpack(">Q", data[i + 8 : i + 16])[0], 16
        elif size == 0:
            size = end - i
        yield kind, i, i + header, i + size
        i += size


def find_boxes(data: bytes, kind: bytes, start: int = 0, end: int | None = None) -> list[tuple[int, int]]:
    """(payload offset, end) of every box of ``kind``, searching inside the container boxes."""
    end = len(data) if end is None else end
    found = []
    for k, _, payload, stop in _boxes(data, start, end):
        if k == kind:
            found.append((payload, stop))
        if k in CONTAINERS:
            found += find_boxes(data, kind, payload, stop)
    return found


def set_rotation(path: Path, degrees: int) -> None:
    """Give the (first) track the display matrix of a ``degrees`` (90/180/270) rotation, as a
    phone filming in portrait writes it."""
    data = bytearray(path.read_bytes())
    payload, _ = find_boxes(bytes(data), b"tkhd")[0]
    version = data[payload]
    matrix_at = payload + 4 + (32 if version == 1 else 20) + 8 + 8  # times, id, duration; reserved; layer...
    one, minus = 0x00010000, 0xFFFF0000
    matrix = {  # a, b, u, c, d, v of the 3x3 display matrix (u, v: 2.30 fixed point, 0 here)
        90: (0, one, 0, minus, 0, 0),
        180: (minus, 0, 0, 0, minus, 0),
        270: (0, minus, 0, one, 0, 0),
    }[degrees]
    data[matrix_at : matrix_at + 24] = struct.pack(">6I", *matrix)
    path.write_bytes(bytes(data))


def _path_to(data: bytes, kind: bytes, start: int = 0, end: int | None = None) -> list[int] | None:
    """Offsets of the boxes from the top level down to the first box of ``kind``."""
    end = len(data) if end is None else end
    for k, at, payload, stop in _boxes(data, start, end):
        if k == kind:
            return [at]
        if k in CONTAINERS:
            inner = _path_to(data, kind, payload, stop)
            if inner is not None:
                return [at, *inner]
    return None


def set_sample_durations(path: Path, durations: list[int]) -> None:
    """Give the video track's frames these durations (in its timescale's ticks), one per
    frame: a variable frame rate. The stts box is rebuilt with one entry per frame and its
    parents' sizes grown to match; the moov box must come after the media data (OpenCV's
    writer puts it there), so no chunk offset moves."""
    data = bytes(path.read_bytes())
    chain = _path_to(data, b"stts")
    assert chain is not None and _path_to(data, b"mdat")[0] < chain[0], "moov must follow mdat"
    stts_at = chain[-1]
    old_size = struct.unpack(">I", data[stts_at : stts_at + 4])[0]
    body = data[stts_at + 8 : stts_at + 12] + struct.pack(">I", len(durations))
    body += b"".join(struct.pack(">II", 1, int(d)) for d in durations)
    box = struct.pack(">I4s", 8 + len(body), b"stts") + body
    grow = len(box) - old_size
    out = bytearray(data[:stts_at] + box + data[stts_at + old_size :])
    for at in chain[:-1]:  # moov, trak, mdia, minf, stbl
        size = struct.unpack(">I", out[at : at + 4])[0]
        out[at : at + 4] = struct.pack(">I", size + grow)
    path.write_bytes(bytes(out))


def timescale(path: Path) -> int:
    """The video track's media timescale (ticks per second, from its mdhd)."""
    data = path.read_bytes()
    payload, _ = find_boxes(data, b"mdhd")[0]
    version = data[payload]
    at = payload + 4 + (16 if version == 1 else 8)
    return struct.unpack(">I", data[at : at + 4])[0]
