"""Logistic regression on standardized features, the small classifiers' one fit (foot contacts,
frame trust)."""

from __future__ import annotations

import numpy as np


def fit_logistic(features: np.ndarray, labels: np.ndarray, l2: float = 1e-3):
    """Fit P(label) = sigmoid(((x - mean) / scale) @ weights + bias) on features (N, F) and
    labels (N,) bool by scipy's L-BFGS, ``l2`` on the standardized weights. Returns (mean (F,),
    scale (F,), weights (F,), bias)."""
    from scipy.optimize import minimize

    x = np.asarray(features, float)
    y = np.asarray(labels, float)
    mean, scale = x.mean(0), np.maximum(x.std(0), 1e-6)
    z = (x - mean) / scale

    def loss(p):
        s = z @ p[:-1] + p[-1]
        prob = 1.0 / (1.0 + np.exp(-s))
        nll = np.mean(np.logaddexp(0.0, s) - y * s) + l2 * (p[:-1] @ p[:-1])
        g = np.concatenate([z.T @ (prob - y) / len(y) + 2 * l2 * p[:-1], [np.mean(prob - y)]])
        return nll, g

    res = minimize(loss, np.zeros(z.shape[1] + 1), jac=True, method="L-BFGS-B")
    return mean, scale, res.x[:-1], float(res.x[-1])
