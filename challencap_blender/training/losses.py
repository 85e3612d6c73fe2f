"""The paper's losses (Sec. 4.1, Eqs. 1-4), on motion maps (B, T, 60) of wxyz quaternions.

L_sv  = sum_t ||Q_hat_t - Q_sv_t||^2 + lambda_quat * sum_t sum_i (||Q_hat_t^(i)|| - 1)^2
L_adv = E[(D(Q_hat) - 1)^2]
L_D   = E[(D(Q_mb) - 1)^2] + E[D(Q_hat)^2]
L_G   = L_sv + L_adv
Sums run over frames and joints, averaged over the batch.
"""

from __future__ import annotations

import torch

LAMBDA_QUAT = 1e-5


def sparse_view_loss(q_hat: torch.Tensor, q_sv: torch.Tensor, lambda_quat: float = LAMBDA_QUAT) -> torch.Tensor:
    """L_sv for (B, T, 60) predictions and sparse-view references."""
    fit = ((q_hat - q_sv) ** 2).sum(dim=(1, 2))
    norms = q_hat.reshape(*q_hat.shape[:-1], -1, 4).norm(dim=-1)
    unit = ((norms - 1.0) ** 2).sum(dim=(1, 2))
    return (fit + lambda_quat * unit).mean()


def adversarial_loss(d_fake: torch.Tensor) -> torch.Tensor:
    """L_adv = E[(D(Q_hat) - 1)^2] (least-squares GAN), for D's outputs (B,) on predictions."""
    return ((d_fake - 1.0) ** 2).mean()


def discriminator_loss(d_real: torch.Tensor, d_fake: torch.Tensor) -> torch.Tensor:
    """L_D = E[(D(Q_mb) - 1)^2] + E[D(Q_hat)^2]."""
    return ((d_real - 1.0) ** 2).mean() + (d_fake**2).mean()


def generator_loss(q_hat, q_sv, d_fake, use_sv: bool = True, use_adv: bool = True) -> torch.Tensor:
    """L_G = L_sv + L_adv, either term switchable off for the paper's ablations."""
    loss = q_hat.new_zeros(())
    if use_sv:
        loss = loss + sparse_view_loss(q_hat, q_sv)
    if use_adv:
        loss = loss + adversarial_loss(d_fake)
    return loss
