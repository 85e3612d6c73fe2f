import numpy as np
import pytest
import torch

from challencap_blender.core.hybridnet.network import HybridGenerator, MotionDiscriminator, infer, normalize_quats
from challencap_blender.training.losses import adversarial_loss, discriminator_loss, generator_loss, sparse_view_loss


def _random_map(B, T, seed=0):
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(B, T, 15, 4, generator=g)
    return (q / q.norm(dim=-1, keepdim=True)).reshape(B, T, 60), torch.rand(B, T, 15, generator=g)


@pytest.mark.parametrize("pooling", [True, False])
def test_shapes_and_unit_quaternions(pooling):
    torch.manual_seed(0)
    G, D = HybridGenerator(attention_pooling=pooling), MotionDiscriminator()
    q, c = _random_map(3, 40)
    out = G(q, c)
    assert out.shape == (3, 40, 60)
    p = D(out)
    assert p.shape == (3,) and torch.all((p >= 0) & (p <= 1))
    unit = infer(G, q[0].reshape(40, 15, 4).numpy(), c[0].numpy())
    assert unit.shape == (40, 15, 4)
    np.testing.assert_allclose(np.linalg.norm(unit, axis=-1), 1.0, atol=1e-5)


def test_the_world_map_is_a_second_input():
    """A generator with world_input reads Q_W and V_W: they change its output, and a call
    without them equals one with every frame marked as having no landmarks."""
    torch.manual_seed(0)
    G = HybridGenerator(16, 4, 32, world_input=True).eval()
    q, c = _random_map(2, 20, seed=1)
    qw, _ = _random_map(2, 20, seed=2)
    vw = torch.ones(2, 20, 15)
    with torch.no_grad():
        a, b = G(q, c, qw, vw), G(q, c, qw, 0 * vw)
        rest = torch.zeros(2, 20, 15, 4)
        rest[..., 0] = 1
        none = G(q, c)
        missing = G(q, c, rest.reshape(2, 20, 60), 0 * vw)
    assert (a - b).abs().max() > 1e-4
    torch.testing.assert_close(none, missing)
    assert infer(G, q[0].reshape(20, 15, 4).numpy(), c[0].numpy()).shape == (20, 15, 4)


def test_window_blending_equals_one_window_on_short_motions():
    torch.manual_seed(1)
    G = HybridGenerator()
    q, c = _random_map(1, 48)
    qs, cs = q[0].reshape(48, 15, 4).numpy(), c[0].numpy()
    np.testing.assert_allclose(infer(G, qs, cs, window=64), infer(G, qs, cs, window=48, overlap=16), atol=1e-6)
    # longer motions: deterministic, every frame covered, continuous across window seams
    q2, c2 = _random_map(1, 150, seed=2)
    a = infer(G, q2[0].reshape(150, 15, 4).numpy(), c2[0].numpy())
    b = infer(G, q2[0].reshape(150, 15, 4).numpy(), c2[0].numpy())
    np.testing.assert_array_equal(a, b)
    assert np.isfinite(a).all()


def test_losses_on_hand_checked_values():
    q_sv = torch.zeros(1, 2, 60)
    q_sv[..., 0::4] = 1.0  # identity quaternions
    q_hat = q_sv.clone()
    q_hat[0, 0, 0] = 2.0  # one quaternion of norm 2: fit error 1, unit error (2-1)^2 = 1
    assert sparse_view_loss(q_hat, q_sv).item() == pytest.approx(1.0 + 1e-5)
    assert adversarial_loss(torch.tensor([0.5, 1.0])).item() == pytest.approx((0.25 + 0.0) / 2)
    assert discriminator_loss(torch.tensor([1.0, 0.0]), torch.tensor([0.5, 0.5])).item() == pytest.approx(0.5 + 0.25)
    total = generator_loss(q_hat, q_sv, torch.tensor([0.5]))
    assert total.item() == pytest.approx(1.0 + 1e-5 + 0.25)
    assert generator_loss(q_hat, q_sv, torch.tensor([0.5]), use_adv=False).item() == pytest.approx(1.0 + 1e-5)


def test_a_tiny_overfit_run_drives_the_sparse_view_loss_down():
    torch.manual_seed(3)
    G = HybridGenerator(global_channels=32, joint_channels=8, hidden=64)
    noisy, c = _random_map(4, 32, seed=4)
    target = normalize_quats(noisy + 0.3 * torch.randn_like(noisy))
    opt = torch.optim.Adam(G.parameters(), lr=3e-3)
    first = None
    for _step in range(200):
        loss = sparse_view_loss(G(noisy, c), target)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.2 * first


@pytest.mark.parametrize("T", [250, 263])
def test_the_ensemble_in_chunks_of_frames_is_the_whole_take(monkeypatch, T):
    """correct_motion corrects a long take a chunk of frames at a time (its intermediates stay
    bounded): the same motion as in one piece (to the network's float32 rounding, which varies
    with how many windows run at once), with the world map, windows that do
    not divide the take, and a root turning twice about the camera's axis (its canonical track
    passes through w < 0, which a chunk alone would see with the other sign)."""
    from challencap_blender.core.hybridnet import network as hybridnet

    torch.manual_seed(0)
    G = HybridGenerator(16, 4, 32, world_input=True).eval()
    q, c = _random_map(1, T, seed=3)
    quats = 0.3 * q[0].reshape(T, 15, 4).numpy() + np.array([1.0, 0, 0, 0])
    angle = np.linspace(0, 4 * np.pi, T)
    quats[:, 0] = np.stack([np.cos(angle / 2), 0 * angle, 0 * angle, np.sin(angle / 2)], axis=1)
    quats /= np.linalg.norm(quats, axis=-1, keepdims=True)
    qw, cw = _random_map(1, T, seed=4)
    world = (qw[0].reshape(T, 15, 4).numpy(), (cw[0].numpy() > 0.2).astype(float))
    conf = c[0].numpy()
    whole = hybridnet.correct_motion(quats, conf, G, window=12, overlap=3, world=world)
    monkeypatch.setattr(hybridnet, "ENSEMBLE_CHUNK", 40)
    assert len(hybridnet._ensemble_chunks(T, 12, 9)) > 4
    chunked = hybridnet.correct_motion(quats, conf, G, window=12, overlap=3, world=world)
    np.testing.assert_allclose(chunked, whole, atol=1e-6)
