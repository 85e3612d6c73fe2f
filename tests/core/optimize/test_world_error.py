"""The world landmarks' error model (core/optimize/world_error.py) that weighs E_W."""

import numpy as np
import pytest

from challencap_blender.core.model.kinematics import world_targets
from challencap_blender.core.model.skeleton import LEFT_RIGHT_SWAP
from challencap_blender.core.optimize.world_error import (
    WorldErrorModel,
    fit_world_error_model,
    shipped_world_error_model,
)


def test_the_model_weighs_bones_by_their_inverse_error_and_round_trips(tmp_path, rng):
    """Chords drawn with a known spread per bone and confidence: the fitted weights are the
    inverse squared spreads (relative to the overall), mirror twins share theirs, and the model
    survives a save and load; a foreign file is refused."""
    N = 20000
    conf = rng.uniform(0, 1, (N, 14))
    base = np.linspace(0.2, 1.0, 14)
    base = 0.5 * (base + base[LEFT_RIGHT_SWAP[1:] - 1])  # a side-free truth
    spread = base * np.where(conf > 0.5, 0.5, 1.0)
    chords = np.abs(rng.normal(0, 1, (N, 14))) * spread
    chords[:100] = np.nan  # frames without landmarks
    model = fit_world_error_model(chords, conf, bins=2)
    assert model.edges[0] == 0 and model.edges[-1] == 1 and abs(model.edges[1] - 0.5) < 0.02
    w = model.weights(np.array([[0.2] * 14, [0.9] * 14]))
    np.testing.assert_allclose(w, model.overall / np.stack([base, 0.5 * base]) ** 2, rtol=0.1)
    np.testing.assert_allclose(w, w[:, LEFT_RIGHT_SWAP[1:] - 1])
    assert (w[1] > w[0]).all()  # confident bones count more
    model.save(tmp_path / "m.json")
    back = WorldErrorModel.load(tmp_path / "m.json")
    np.testing.assert_allclose(back.weights(conf[:50]), model.weights(conf[:50]))
    (tmp_path / "bad.json").write_text('{"format": "other"}')
    with pytest.raises(ValueError, match="world-landmark error model"):
        WorldErrorModel.load(tmp_path / "bad.json")


def test_the_shipped_model_weighs_e_w(rng):
    """weights/world_error.json loads, was measured on training takes, and gives E_W positive,
    finite weights that differ by bone; missing landmarks still weigh 0."""
    model = shipped_world_error_model()
    assert model.meta["split"] == "train"
    world = rng.normal(0, 0.3, (5, 15, 3))
    world[2] = np.nan
    conf = rng.uniform(0, 1, (5, 15))
    _, plain = world_targets(world, conf)
    _, weighted = world_targets(world, conf, model)
    assert (weighted[2] == 0).all() and (plain[2] == 0).all()
    ok = np.arange(5) != 2
    assert np.isfinite(weighted).all() and (weighted[ok] > 0).all()
    assert weighted[ok].std() > 0 and not np.allclose(weighted, plain)
