"""The one planner of frame windows and chunks: every stage that works on a long take in parts
(the initial fit's windows, HybridNet's sliding windows and ensemble chunks, the optimization's
windows, the detection's chunks) asks here which frames each part covers."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Block:
    """One part of a take: it works on frames [first, last) and supplies the frames ``keep``
    (inside them); the kept ranges of a plan tile the take."""

    first: int
    last: int
    keep: range


def even_edges(n: int, size: int) -> list[int]:
    """Edges [0, size, 2 size, ..., n] cutting n frames into kept ranges of ``size`` (the last shorter)."""
    return [*range(0, n, max(size, 1)), n]


def blocks(edges: list[int], n: int, before: int = 0, after: int = 0, align: int = 1, align_end: bool = False):
    """The Blocks keeping [edges[i], edges[i + 1]) of n frames, each reaching ``before`` frames
    before its kept range and ``after`` past it (within the take), its first frame rounded down
    to a multiple of ``align``; with ``align_end`` its last rounded up to n minus a multiple of
    ``align`` (a grid anchored at the take's end)."""
    out = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        first = max(a - before, 0) // align * align
        if align_end:
            k = (n - b - after) // align
            last = n if k < 0 else n - k * align
        else:
            last = min(b + after, n)
        out.append(Block(first, last, range(a, b)))
    return out


def sliding_windows(n: int, window: int, step: int) -> list[tuple[int, int]]:
    """[first, last) of windows of ``window`` frames every ``step`` frames over n frames, the last
    one moved back to end on the take's last frame (so it overlaps its neighbour more); one
    window [0, n) where n <= window."""
    if window <= 0 or n <= window:
        return [(0, n)]
    starts = list(range(0, n - window + 1, max(step, 1)))
    if starts[-1] != n - window:
        starts.append(n - window)
    return [(s, s + window) for s in starts]
