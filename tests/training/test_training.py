"""Synthetic multi-modal takes, the data split, the training loop and the shipped weights."""

import numpy as np
import pytest
import torch

from challencap_blender.core.detect.observations import Observations
from challencap_blender.core.hybridnet.network import (
    SHIPPED_WEIGHTS,
    align_hemisphere,
    canonical_hemisphere,
    correct_motion,
    load_generator,
    take_world_map,
    world_map,
)
from challencap_blender.core.model.metrics import mpjpe
from challencap_blender.core.model.skeleton import quat_to_rotmat
from challencap_blender.references.synthetic_takes import (
    SyntheticTakeSpec,
    camera_rig,
    load_detector_model,
    make_synthetic_take,
)
from challencap_blender.training import dataset
from challencap_blender.training.dataset import DataConfig, TakeSet
from challencap_blender.training.train import Config, TrainConfig, TrainRun, load_config, train

QUIET = TrainRun(progress=False)


@pytest.fixture(scope="module")
def takes(template):
    model = load_detector_model()
    return [
        make_synthetic_take(
            SyntheticTakeSpec("kick", seed=s, speed=1.5, heading=0.7 * s, mirror=bool(s % 2)), template, model
        )
        for s in range(3)
    ]


def _joints(skeleton, quats):
    return skeleton.joints_from_quats(quats, np.zeros((len(quats), 3)))


def test_take_views_agree_and_the_monocular_fit_is_the_weak_one(takes, skeleton):
    for take in takes:
        gt = _joints(skeleton, take["quats_gt"])
        sv = mpjpe(_joints(skeleton, take["quats_sv"]), gt)
        init = mpjpe(_joints(skeleton, take["quats_init"]), gt)
        assert sv < 0.05, f"4-view fit {1000 * sv:.0f} mm from the truth"
        assert init > 1.5 * sv
        # every joint of the main view lies inside its image and the detector saw most of them
        assert (take["conf"] > 0.3).mean() > 0.8
        T = len(take["quats_gt"])
        for key in ("quats_init", "quats_sv", "quats_gt"):
            assert take[key].shape == (T, 15, 4)
            np.testing.assert_allclose(np.linalg.norm(take[key], axis=-1), 1.0, atol=1e-9)
        # targets share the input's hemisphere, frame by frame (L_sv compares quaternions)
        assert ((take["quats_sv"] * take["quats_init"]).sum(-1) >= 0).all()


def test_canonical_hemisphere_keeps_rotations_and_a_continuous_root(rng):
    q = rng.normal(size=(50, 15, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    # a root turning smoothly through a full revolution
    angle = np.linspace(0, 2 * np.pi, 50)
    q[:, 0] = np.stack([np.cos(angle / 2), 0 * angle, np.sin(angle / 2), 0 * angle], -1) * rng.choice([-1, 1], (50, 1))
    c = canonical_hemisphere(q)
    np.testing.assert_allclose(quat_to_rotmat(c), quat_to_rotmat(q), atol=1e-12)
    assert (c[:, 1:, 0] >= 0).all()
    assert ((c[1:, 0] * c[:-1, 0]).sum(-1) > 0).all() and c[0, 0, 0] >= 0
    flipped = align_hemisphere(-c, c)
    np.testing.assert_allclose(flipped, c)


def test_camera_rig_frames_the_whole_performance(rng):
    joints = rng.uniform(-1, 1, (40, 15, 3)) + np.array([0.0, 1.0, 0.0])
    cams = camera_rig(rng, joints)
    assert len(cams) == 4
    for c in cams:
        uv = c.project(joints)
        assert (uv[..., 0] > 0).all() and (uv[..., 0] < c.width).all()
        assert (uv[..., 1] > 0).all() and (uv[..., 1] < c.height).all()
        assert (c.world_to_camera(joints)[..., 2] > 0).all()


def test_the_split_holds_out_whole_clips_and_body_shapes():
    config = DataConfig()
    train_specs, test_specs = dataset.take_specs("train", config), dataset.take_specs("test", config)
    train_clips = {s.clip for s, _ in train_specs}
    test_clips = {s.clip for s, _ in test_specs}
    assert {"backflip", "cartwheel", "roll", "spinkick"} <= test_clips
    assert not train_clips & test_clips
    train_bodies = {tuple(sorted(b.items())) for _, b in train_specs}
    test_bodies = {tuple(sorted(b.items())) for _, b in test_specs}
    assert not train_bodies & test_bodies and len(test_bodies) == 3
    # reproducible from the seed
    assert [s.seed for s, _ in dataset.take_specs("train", config)] == [s.seed for s, _ in train_specs]
    # adding random-motion takes leaves the clips' takes (and their cached synthesis) unchanged
    import dataclasses

    fewer = dataset.take_specs("train", dataclasses.replace(config, random_takes=0))
    assert [s for s, _ in fewer] == [s for s, _ in train_specs[: len(fewer)]]
    assert {s.clip for s, _ in train_specs[len(fewer) :]} == {"random"}
    with pytest.raises(ValueError, match="split"):
        dataset.take_specs("validation", config)
    # the shipped prior's held-out clips: added after the others, on the training bodies only
    seen = dataset.take_specs("train", dataclasses.replace(config, held_out_clip_takes=3))
    assert [s for s, _ in seen[: len(train_specs)]] == [s for s, _ in train_specs]
    extra = seen[len(train_specs) :]
    assert sorted(s.clip for s, _ in extra) == sorted(3 * list(dataset.HELD_OUT_CLIPS))
    assert not {tuple(sorted(b.items())) for _, b in extra} & test_bodies


def _takeset(takes, markers):
    keys = dataset.TAKE_KEYS
    lengths = [len(t["quats_init"]) for t in takes]
    return TakeSet(
        {k: np.concatenate([t[k] for t in takes]) for k in keys},
        np.concatenate([[0], np.cumsum(lengths)]),
        [str(t["clip"]) for t in takes],
        np.stack([t["rest_joints"] for t in takes]),
        markers,
        np.array([0, len(markers)]),
    )


def test_takeset_round_trip_and_windows(tmp_path, takes):
    data = _takeset(takes, takes[0]["quats_gt"])
    back = TakeSet.load(data.save(tmp_path / "set.npz"))
    assert back.clips == data.clips
    np.testing.assert_array_equal(back.take(1)["quats_sv"], takes[1]["quats_sv"])
    w = back.windows(10)
    assert len(w) == sum(len(t["quats_init"]) - 9 for t in takes)
    assert (w[:, 1] + 10 <= np.diff(back.offsets)[w[:, 0]]).all()
    assert len(back.marker_windows(10)) == len(takes[0]["quats_gt"]) - 9


def test_config_rejects_unknown_settings(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[train]\nepochz = 3\n")
    with pytest.raises(ValueError, match="epochz"):
        load_config(bad)
    cfg = load_config()  # the shipped config parses, and is the code's defaults
    assert cfg == Config()
    assert cfg.train.batch == 32 and cfg.train.lr_generator == 1e-3 and cfg.train.lr_discriminator == 1e-2
    # the shipped weights were trained from it
    _, meta = load_generator(SHIPPED_WEIGHTS)
    assert Config.from_dict(meta["config"]) == cfg


def test_training_writes_loadable_weights_and_resumes(tmp_path, takes):
    data = _takeset(takes, np.concatenate([t["quats_gt"] for t in takes]))
    cfg = Config(train=TrainConfig(epochs=2, iterations_per_epoch=3, batch=4, window=12, init_fit="stored"))
    cfg.model.global_channels, cfg.model.joint_channels, cfg.model.hidden = 16, 4, 32
    cfg.model.world_input = False
    out = train(cfg, tmp_path / "g.pt", data, QUIET, log=lambda m: None)
    G, meta = load_generator(out)
    assert len(meta["history"]) == 2 and meta["config"]["train"]["window"] == 12
    q = correct_motion(takes[0]["quats_init"], takes[0]["conf"], G, window=12, overlap=3)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-5)
    # resuming a finished run trains nothing more and reproduces the same weights
    again = train(cfg, tmp_path / "g.pt", data, TrainRun(resume=True, progress=False), log=lambda m: None)
    G2, _ = load_generator(again)
    for a, b in zip(G.state_dict().values(), G2.state_dict().values(), strict=False):
        assert torch.equal(a, b)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not weights")
    with pytest.raises(ValueError, match="not a readable"):
        load_generator(bad)
    with pytest.raises(FileNotFoundError, match="train"):
        load_generator(tmp_path / "missing.pt")


@pytest.mark.slow
def test_training_with_the_world_map(tmp_path, takes, skeleton):
    """A generator with the world landmarks' map trains on takes that have them, its weights say
    so, and it uses them; takes without them get a clear error."""
    data = _takeset(takes, np.concatenate([t["quats_gt"] for t in takes]))
    cfg = Config(train=TrainConfig(epochs=1, iterations_per_epoch=2, batch=4, window=12, init_fit="stored"))
    cfg.model.global_channels, cfg.model.joint_channels, cfg.model.hidden = 16, 4, 32
    with pytest.raises(ValueError, match="world landmarks"):
        train(cfg, tmp_path / "w.pt", data, QUIET, log=lambda m: None)
    # the true joints, hip-centred in the camera frame, stand in for mediapipe's world landmarks
    world = [_joints(skeleton, t["quats_gt"]) for t in takes]
    world[0][3] = np.nan  # a frame where nobody was found
    data.arrays["world"] = np.concatenate(world)
    G, meta = load_generator(train(cfg, tmp_path / "w.pt", data, QUIET, log=lambda m: None))
    assert G.world_input and meta["config"]["model"]["world_input"]
    t0 = takes[0]
    maps = world_map(skeleton, world[0])
    assert maps[1][3].max() == 0 and maps[1][2].min() == 1
    with_world = correct_motion(t0["quats_init"], t0["conf"], G, window=12, overlap=3, world=maps)
    without = correct_motion(t0["quats_init"], t0["conf"], G, window=12, overlap=3)
    np.testing.assert_allclose(np.linalg.norm(with_world, axis=-1), 1.0, atol=1e-5)
    # the map reaches the output (a barely trained net: a small but clear difference)
    assert np.abs(align_hemisphere(with_world, without) - without).max() > 1e-3


def test_capture_initial_fits_redo_the_takes_fit_as_capture_does(takes, template):
    """A stored take keeps no camera: its focal length comes back exactly from the truth; the
    refit is capture's initial fit on the default body (same as calling it directly)."""
    from challencap_blender.core.fit.monocular import fit_monocular
    from challencap_blender.core.model.landmarks import keypoint_offsets
    from challencap_blender.core.model.skeleton import Skeleton

    data = _takeset(takes[:2], takes[0]["quats_gt"])
    for k in ("keypoints", "joints2d"):
        data.arrays[k] = np.concatenate([t[k] for t in takes[:2]])
    data.arrays["world"] = np.concatenate([_joints(template.skeleton, t["quats_gt"]) for t in takes[:2]])
    take = data.take(1)
    K = dataset.main_intrinsics(take)
    truth = Skeleton(take["rest_joints"]).joints_from_quats(take["quats_gt"], take["root_t_gt"])
    np.testing.assert_allclose(truth[..., :2] / truth[..., 2:] * K[0, 0] + K[:2, 2], take["joints2d"], atol=1e-6)
    refit = dataset.capture_initial_fits(data, workers=1)
    fit = fit_monocular(
        template.skeleton,
        K,
        Observations(take["keypoints"], take["conf"], world=take["world"]),
        keypoint_offsets=keypoint_offsets(template),
    )
    np.testing.assert_allclose(refit.take(1)["root_t_init"], fit.root_t)
    same = np.abs((refit.take(1)["quats_init"] * fit.quats(template.skeleton)).sum(-1))
    np.testing.assert_allclose(same, 1, atol=1e-9)
    np.testing.assert_array_equal(refit.arrays["quats_sv"], data.arrays["quats_sv"])
    del data.arrays["world"]
    with pytest.raises(ValueError, match="world landmarks"):
        dataset.capture_initial_fits(data, workers=1)


@pytest.mark.slow
def test_shipped_weights_are_small_and_improve_held_out_takes():
    """The shipped model on fresh takes of the four held-out clips by a held-out body (neither
    seen in training; seeds unlike the benchmark's), seen by the real detector as it was trained."""
    from challencap_blender.core.model.body import anny_template

    assert SHIPPED_WEIGHTS.stat().st_size < 20e6
    body = anny_template(**dataset.TEST_BODIES[0])
    sk, model = body.skeleton, load_detector_model()
    init, refined, truth = [], [], []
    for k, clip in enumerate(dataset.HELD_OUT_CLIPS):
        take = make_synthetic_take(
            SyntheticTakeSpec(clip, seed=900 + k, heading=1.3 * k, phenotype=dataset.TEST_BODIES[0]),
            body,
            model,
            detector="render",
        )
        truth.append(_joints(sk, take["quats_gt"]))
        init.append(_joints(sk, take["quats_init"]))
        q = correct_motion(take["quats_init"], take["conf"], world=take_world_map(take, sk))
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-5)
        refined.append(_joints(sk, q))
    truth, init, refined = (np.concatenate(x) for x in (truth, init, refined))
    from challencap_blender.core.model.metrics import pa_mpjpe

    # on these acrobatic renders (mediapipe ~25 % wrong) the pose's shape improves most: here
    # PA-MPJPE 186 -> 150 mm, root-aligned 283 -> 273
    assert pa_mpjpe(refined, truth) < 0.9 * pa_mpjpe(init, truth)
    assert mpjpe(refined, truth) < mpjpe(init, truth)


def test_camera_roll_turns_only_the_root_about_the_optical_axis(rng, skeleton):
    from challencap_blender.training.train import _roll

    q = rng.normal(size=(2, 5, 15, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    angles = torch.tensor([0.7, -2.0])
    rolled = _roll(torch.as_tensor(q.reshape(2, 5, 60), dtype=torch.float64), angles.double()).numpy().reshape(q.shape)
    np.testing.assert_allclose(rolled[..., 1:, :], q[..., 1:, :])
    # joints of the rolled motion = the original joints rotated about the camera's z axis
    sk = skeleton
    for b, a in enumerate(angles.numpy()):
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        j0 = sk.joints_from_quats(q[b], np.zeros((5, 3)))
        j1 = sk.joints_from_quats(rolled[b], np.zeros((5, 3)))
        np.testing.assert_allclose(j1, j0 @ Rz.T, atol=1e-6)


def test_augmentations_keep_the_body_rigid(rng, skeleton):
    from challencap_blender.references.augment import tumble
    from challencap_blender.references.synthetic_takes import random_performance

    joints = skeleton.joints_from_quats(np.tile([1.0, 0, 0, 0], (40, 15, 1)), np.zeros((40, 3)))
    tumbled = tumble(joints, 0.15, rng)
    np.testing.assert_allclose(tumbled[:, 0], joints[:, 0])  # about the pelvis
    # every frame is a rotation of the rest pose: bone lengths unchanged, steps at most the rate
    np.testing.assert_allclose(
        np.linalg.norm(tumbled - tumbled[:, :1], axis=-1), np.linalg.norm(joints - joints[:, :1], axis=-1), atol=1e-12
    )
    quats, root_t = random_performance(skeleton, rng, tumble=0.15)
    T = len(quats)
    assert 60 <= T < 120 and root_t.shape == (T, 3)
    theta, _ = skeleton.quats_to_angles(quats)
    assert (theta >= skeleton.lower - 1e-6).all() and (theta <= skeleton.upper + 1e-6).all()
    step = 2 * np.arccos(np.clip(np.abs((quats[1:, 0] * quats[:-1, 0]).sum(-1)), 0, 1))
    assert step.max() < 0.15 * 5  # a smooth path: rates are N(0, 0.15^2) per axis


def test_the_symmetry_ensemble_is_equivariant(rng, skeleton):
    from challencap_blender.core.hybridnet.network import HybridGenerator, mirror_camera, roll_camera
    from challencap_blender.core.model.skeleton import LEFT_RIGHT_SWAP

    # mirroring a motion map mirrors the body (the anny skeleton is left-right symmetric)
    q = rng.normal(size=(20, 15, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    j = _joints(skeleton, q)
    jm = _joints(skeleton, mirror_camera(q))
    np.testing.assert_allclose(jm[:, LEFT_RIGHT_SWAP] * np.array([-1.0, 1.0, 1.0]), j, atol=1e-9)
    # the ensemble commutes with every symmetry it averages over
    torch.manual_seed(0)
    G = HybridGenerator(16, 4, 32).eval()
    conf = rng.uniform(0.3, 1.0, (20, 15))
    same = lambda a, b: np.testing.assert_allclose(np.abs((a * b).sum(-1)), 1.0, atol=1e-5)  # noqa: E731
    out = correct_motion(q, conf, G, window=12, overlap=3)
    same(correct_motion(mirror_camera(q), conf[:, LEFT_RIGHT_SWAP], G, window=12, overlap=3), mirror_camera(out))
    same(correct_motion(roll_camera(q, np.pi / 2), conf, G, window=12, overlap=3), roll_camera(out, np.pi / 2))
    same(correct_motion(q[::-1], conf[::-1], G, window=12, overlap=3), out[::-1])
    # a single pass is not (so the ensemble is doing the averaging)
    single = correct_motion(q, conf, G, window=12, overlap=3, ensemble=False)
    assert np.abs(np.abs((single * out).sum(-1)) - 1).max() > 1e-3
    # and so does the ensemble of a generator with the world map, the map transformed alike
    torch.manual_seed(1)
    Gw = HybridGenerator(16, 4, 32, world_input=True).eval()
    qw = rng.normal(size=(20, 15, 4))
    qw /= np.linalg.norm(qw, axis=-1, keepdims=True)
    vw = (rng.random((20, 15)) < 0.8).astype(float)
    run = lambda q_, c_, w_: correct_motion(q_, c_, Gw, window=12, overlap=3, world=w_)  # noqa: E731
    out = run(q, conf, (qw, vw))
    swap = LEFT_RIGHT_SWAP
    same(run(mirror_camera(q), conf[:, swap], (mirror_camera(qw), vw[:, swap])), mirror_camera(out))
    same(run(roll_camera(q, np.pi / 2), conf, (roll_camera(qw, np.pi / 2), vw)), roll_camera(out, np.pi / 2))
    same(run(q[::-1], conf[::-1], (qw[::-1], vw[::-1])), out[::-1])


@pytest.mark.slow
def test_two_ddp_processes_train_as_one_process_on_the_same_global_batch(tmp_path, takes):
    """train with ddp=2: two gloo processes, each on half of the same global batch, their gradients
    averaged: the same loss curve as one process within noise (with dropout off, what differs
    is G's BatchNorm statistics, per process on CPU): far closer to it than one process with
    another seed is; a batch that does not divide is a clear error."""
    data = _takeset(takes, np.concatenate([t["quats_gt"] for t in takes]))
    cfg = Config(train=TrainConfig(epochs=2, iterations_per_epoch=4, batch=8, window=12, init_fit="stored"))
    cfg.model.global_channels, cfg.model.joint_channels, cfg.model.hidden = 16, 4, 32
    cfg.model.world_input, cfg.model.dropout = False, 0.0
    one = train(cfg, tmp_path / "one.pt", data, QUIET, log=lambda m: None)
    two = train(cfg, tmp_path / "two.pt", data, TrainRun(progress=False, ddp=2), log=lambda m: None)
    cfg.train.seed = 1
    other = train(cfg, tmp_path / "other.pt", data, QUIET, log=lambda m: None)
    curves = [np.array([h["L_sv"] for h in load_generator(p)[1]["history"]]) for p in (one, two, other)]
    gap, noise = np.abs(curves[1] - curves[0]).max(), np.abs(curves[2] - curves[0]).max()
    assert gap < 0.01 * curves[0].max() and gap < 0.25 * noise, (curves, gap, noise)
    with pytest.raises(ValueError, match="divide"):
        train(cfg, tmp_path / "three.pt", data, TrainRun(progress=False, ddp=3), log=lambda m: None)
