"""prefetched and Behind: the same items in order, failures raised where the caller is, a stop
that ends the background thread."""

import threading
import time

import pytest

from challencap_blender.core.util.pipelining import Behind, prefetched


def test_prefetched_yields_every_item_in_order_and_raises_the_producers_error_in_its_place():
    assert list(prefetched(range(50), depth=3)) == list(range(50))

    def failing():
        yield 1
        yield 2
        raise OSError("disk gone")

    got = []
    with pytest.raises(OSError, match="disk gone"):
        for item in prefetched(failing()):
            got.append(item)
    assert got == [1, 2]


def test_closing_prefetched_early_stops_its_producer():
    made = []

    def endless():
        i = 0
        while True:
            made.append(i)
            yield i
            i += 1

    items = prefetched(endless(), depth=2)
    assert [next(items) for _ in range(3)] == [0, 1, 2]
    items.close()
    count = len(made)
    time.sleep(0.3)
    assert len(made) == count <= 3 + 2 + 1  # what it had made ahead, then nothing more
    assert not any(t.name == "challencap-prefetch" and t.is_alive() for t in threading.enumerate())


def test_behind_consumes_every_item_in_order_and_reports_a_failure_to_the_caller():
    seen = []
    behind = Behind(seen.append, depth=2)
    for i in range(20):
        behind.put(i)
    behind.finish()
    assert seen == list(range(20))

    def refuse(item):
        if item == 3:
            raise OSError("No space left on device")

    behind = Behind(refuse, depth=1)
    with pytest.raises(OSError, match="No space"):
        for i in range(50):
            behind.put(i)
        behind.finish()
    abandoned = []
    behind = Behind(lambda item: (time.sleep(0.01), abandoned.append(item)), depth=8)
    for i in range(8):
        behind.put(i)
    behind.abandon()
    assert len(abandoned) < 8
