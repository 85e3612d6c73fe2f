"""Levenberg-Marquardt over all frames at once: E_T couples only neighbouring frames, so the
normal equations are block-tridiagonal and one block Cholesky (LAPACK on the per-frame blocks)
solves them in time linear in T."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.linalg.lapack import dpotrf, dtrtrs

from ..model.kinematics import POSE_PARAMS
from .energies import Pose, Problem, evaluate_terms, term_energies


def normal_equations(single, coupled, cols: np.ndarray, T: int):
    """Block-tridiagonal Gauss-Newton system on the active parameter columns: diagonal blocks
    (T, n, n), off-diagonal blocks (T-1, n, n) between frames t and t+1, gradient (T, n)."""
    n = len(cols)
    B = np.zeros((max(T - 1, 0), n, n))
    J = np.concatenate([J[..., cols] for _, _, J in single], axis=1) if single else np.zeros((T, 0, n))
    r = np.concatenate([r for _, r, _ in single], axis=1) if single else np.zeros((T, 0))
    Jt = J.transpose(0, 2, 1)
    D = np.matmul(Jt, J)  # batched BLAS, much faster than einsum here
    g = np.matmul(Jt, r[..., None])[..., 0]
    for _, r, Ja, Jb in coupled:
        A, Bm = Ja[..., cols], Jb[..., cols]
        At, Bt = A.transpose(0, 2, 1), Bm.transpose(0, 2, 1)
        D[:-1] += np.matmul(At, A)
        D[1:] += np.matmul(Bt, Bm)
        B += np.matmul(At, Bm)
        g[:-1] += np.matmul(At, r[..., None])[..., 0]
        g[1:] += np.matmul(Bt, r[..., None])[..., 0]
    return D, B, g


def solve_block_tridiagonal(D: np.ndarray, B: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Solve the symmetric block-tridiagonal system [D (T, n, n), B (T-1, n, n)] x = g (T, n):
    a block Cholesky frame after frame (LAPACK potrf/trtrs on n x n blocks), the same factor
    as a banded Cholesky of bandwidth 2n - 1 at a third of scipy's banded solver's time.
    np.linalg.LinAlgError where the system is not positive definite."""
    T, n, _ = D.shape
    factors = np.empty_like(D)  # L_t, lower: D_t - W_{t-1}^T W_{t-1} = L_t L_t^T
    coupling = np.empty((max(T - 1, 0), n, n))  # W_t = L_t^-1 B_t
    y = np.empty((T, n))
    for t in range(T):
        S, rhs = D[t], g[t]
        if t:
            W = coupling[t - 1]
            S, rhs = S - W.T @ W, rhs - W.T @ y[t - 1]
        L, info = dpotrf(S, lower=1, clean=1)
        if info:
            raise np.linalg.LinAlgError(f"the normal equations are not positive definite (frame {t})")
        factors[t] = L
        y[t] = dtrtrs(L, rhs, lower=1)[0]
        if t + 1 < T:
            coupling[t] = dtrtrs(L, B[t], lower=1)[0]
    x = np.empty((T, n))
    x[-1] = dtrtrs(factors[-1], y[-1], lower=1, trans=1)[0]
    for t in range(T - 2, -1, -1):
        x[t] = dtrtrs(factors[t], y[t] - coupling[t] @ x[t + 1], lower=1, trans=1)[0]
    return x


def levenberg_marquardt(p: Problem, pose: Pose, cols: np.ndarray, iterations: int, tick: Callable[[], None]) -> Pose:
    """Projected LM on the parameter columns ``cols`` of every frame at once."""
    T = len(pose.R)
    mode = "translation" if set(cols.tolist()) <= {3, 4, 5} else "pose"
    single, coupled = evaluate_terms(p, pose, mode)
    cost = sum(term_energies(single, coupled).values())
    mu = 1e-3
    idx = np.arange(len(cols))
    for _ in range(iterations):
        D, B, g = normal_equations(single, coupled, cols, T)
        diag = np.einsum("tii->ti", D)
        floor = 1e-6 * max(float(diag.mean()), 1e-12)
        D[:, idx, idx] += mu * np.maximum(diag, floor) + 1e-12
        try:
            step = -solve_block_tridiagonal(D, B, g)
        except np.linalg.LinAlgError:
            mu *= 10
            tick()
            continue
        delta = np.zeros((T, POSE_PARAMS))
        delta[:, cols] = step
        cand = pose.step(delta, p.skeleton)
        c_cost = sum(term_energies(*evaluate_terms(p, cand, None)).values())
        tick()
        if c_cost < cost:
            gain = (cost - c_cost) / max(cost, 1e-300)
            pose, cost = cand, c_cost
            mu = max(mu / 3, 1e-9)
            if gain < 1e-5:
                break
            single, coupled = evaluate_terms(p, pose, mode)
        else:
            mu *= 4
            if mu > 1e6:
                break
    return pose
