import itertools

import numpy as np
import pytest

from challencap_blender.core.util.viterbi import viterbi, viterbi_second_order


def _cost(path, unary, pairwise, triple=None):
    total = sum(unary[t, s] for t, s in enumerate(path))
    total += sum(pairwise[t, path[t], path[t + 1]] for t in range(len(path) - 1))
    if triple is not None:
        total += sum(triple[t, path[t], path[t + 1], path[t + 2]] for t in range(len(path) - 2))
    return total


def test_both_orders_find_the_cheapest_path_of_every_small_chain(rng):
    for _ in range(60):
        T, K = int(rng.integers(1, 6)), int(rng.integers(1, 4))
        unary, pairwise, triple = rng.random((T, K)), rng.random((T - 1, K, K)), rng.random((max(T - 2, 0), K, K, K))
        paths = list(itertools.product(range(K), repeat=T))
        first = min(paths, key=lambda p: _cost(p, unary, pairwise))
        assert _cost(viterbi(unary, pairwise), unary, pairwise) == pytest.approx(_cost(first, unary, pairwise))
        if T >= 3:
            second = min(paths, key=lambda p: _cost(p, unary, pairwise, triple))
            got = viterbi_second_order(unary, pairwise, triple)
            assert _cost(got, unary, pairwise, triple) == pytest.approx(_cost(second, unary, pairwise, triple))


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="pairwise"):
        viterbi(np.zeros((4, 2)), np.zeros((4, 2, 2)))
    with pytest.raises(ValueError, match="triple"):
        viterbi_second_order(np.zeros((4, 2)), np.zeros((3, 2, 2)), np.zeros((3, 2, 2, 2)))
