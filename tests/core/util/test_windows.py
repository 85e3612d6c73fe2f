"""The one planner of windows and chunks (core/util/windows.py)."""

import pytest

from challencap_blender.core.util.windows import blocks, even_edges, sliding_windows


@pytest.mark.parametrize("n, size", [(1, 5), (10, 3), (100, 7), (64, 64)])
def test_kept_ranges_tile_the_take(n, size):
    plan = blocks(even_edges(n, size), n, before=4, after=2)
    assert [f for b in plan for f in b.keep] == list(range(n))
    for b in plan:
        assert b.first == max(b.keep.start - 4, 0) and b.last == min(b.keep.stop + 2, n)


def test_alignment_of_the_first_and_last_frames():
    n, align = 103, 8
    for b in blocks(even_edges(n, 20), n, before=5, after=5, align=align):
        assert b.first % align == 0 and b.first <= max(b.keep.start - 5, 0)
    for b in blocks(even_edges(n, 20), n, before=5, after=5, align=align, align_end=True):
        assert (n - b.last) % align == 0 and b.last >= min(b.keep.stop + 5, n)


@pytest.mark.parametrize("n, window, step", [(10, 20, 5), (100, 32, 24), (101, 32, 16), (33, 32, 1)])
def test_sliding_windows_cover_the_take_and_end_on_its_last_frame(n, window, step):
    windows = sliding_windows(n, window, step)
    assert windows[0][0] == 0 and windows[-1][1] == n
    assert all(last - first == min(window, n) for first, last in windows)
    assert all(b[0] - a[0] <= step for a, b in zip(windows, windows[1:], strict=False))
