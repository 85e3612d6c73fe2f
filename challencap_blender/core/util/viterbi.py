"""The cheapest path through per-frame states (dynamic programming, Viterbi)."""

from __future__ import annotations

import numpy as np


def viterbi(unary: np.ndarray, pairwise: np.ndarray) -> np.ndarray:
    """The state path (T,) int minimising sum_t unary[t, s_t] + sum_t pairwise[t, s_t, s_t+1]:
    ``unary`` (T, K) each frame's cost of each state, ``pairwise`` (T-1, K, K) the cost of
    going from state i at frame t to state j at frame t+1. Ties go to the lower state."""
    unary = np.asarray(unary, float)
    pairwise = np.asarray(pairwise, float)
    T, K = unary.shape
    if pairwise.shape != (max(T - 1, 0), K, K):
        raise ValueError(f"pairwise must be ({T - 1}, {K}, {K}) for unary {unary.shape}, got {pairwise.shape}")
    if T == 0:
        return np.zeros(0, int)
    cost = unary[0].copy()
    back = np.zeros((T, K), int)
    for t in range(1, T):
        total = cost[:, None] + pairwise[t - 1]
        back[t] = np.argmin(total, axis=0)
        cost = total[back[t], np.arange(K)] + unary[t]
    path = np.zeros(T, int)
    path[-1] = int(np.argmin(cost))
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


def viterbi_second_order(unary: np.ndarray, pairwise: np.ndarray, triple: np.ndarray) -> np.ndarray:
    """As viterbi, plus ``triple`` (T-2, K, K, K): the cost of states i, j, k at frames t, t+1,
    t+2 (an acceleration, where pairwise is a velocity). Solved as a first-order chain over
    the (K², ) pairs of consecutive states."""
    unary = np.asarray(unary, float)
    pairwise = np.asarray(pairwise, float)
    triple = np.asarray(triple, float)
    T, K = unary.shape
    if T < 3:
        return viterbi(unary, pairwise)
    if triple.shape != (T - 2, K, K, K):
        raise ValueError(f"triple must be ({T - 2}, {K}, {K}, {K}) for unary {unary.shape}, got {triple.shape}")
    # pair state p = i * K + j at step t stands for (s_t = i, s_t+1 = j), t = 0 .. T-2
    pair_unary = np.empty((T - 1, K * K))
    pair_unary[0] = (unary[0][:, None] + pairwise[0] + unary[1][None, :]).ravel()
    pair_unary[1:] = unary[2:][:, None, :].repeat(K, 1).reshape(T - 2, K * K)  # the new state's cost
    moves = np.full((T - 2, K * K, K * K), np.inf)
    for i in range(K):
        for j in range(K):
            for k in range(K):  # (i, j) -> (j, k)
                moves[:, i * K + j, j * K + k] = pairwise[1:, j, k] + triple[:, i, j, k]
    pairs = viterbi(pair_unary, moves)
    return np.r_[pairs[0] // K, pairs % K]
