import numpy as np
import pytest

from challencap_blender.references.deepmimic import CLIPS, load_clip, to_capture_joints
from challencap_blender.references.retarget import direction_targets, retarget


def test_every_deepmimic_clip_loads_standing_on_the_ground():
    for name in CLIPS:
        clip = load_clip(name)
        assert clip.positions.shape[1:] == (15, 3) and np.isfinite(clip.positions).all()
        assert 10 < clip.fps < 130
        joints = to_capture_joints(clip)
        # Y up: the lowest ankle touches the floor at some point, the neck is above the pelvis at the start
        assert joints[..., 1].min() < 0.15
        if name not in ("getup_facedown", "getup_faceup", "crawl", "roll"):
            assert joints[0, 2, 1] > joints[0, 0, 1] + 0.3
            # body frame: the left shoulder is at +x at the start (the humanoid faces +z here)
            assert joints[0, 3, 0] > joints[0, 6, 0]


def test_bad_clip_files_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown DeepMimic clip"):
        from challencap_blender.references.deepmimic import clip_path

        clip_path("moonwalk")
    bad = tmp_path / "x.txt"
    bad.write_text('{"Frames": [[1, 2, 3]]}')
    with pytest.raises(ValueError, match="44 values"):
        load_clip(bad)


@pytest.mark.parametrize("name", ["walk", "cartwheel", "backflip"])
def test_retargeted_clips_follow_the_source(skeleton, name):
    clip = load_clip(name)
    source = to_capture_joints(clip)
    motion = retarget(source, skeleton, clip.fps, name=name)
    assert len(motion) == len(source) and motion.fps == pytest.approx(clip.fps)
    joints = motion.joints3d()
    targets = direction_targets(source, skeleton)
    err = np.linalg.norm((joints - joints[:, :1]) - targets, axis=-1)
    assert err.mean() < 0.01, err.mean()
    theta, _ = motion.angles()
    assert np.all(theta >= skeleton.lower - 1e-9) and np.all(theta <= skeleton.upper + 1e-9)
    # bone directions are the source's; lengths the template's
    np.testing.assert_allclose(np.linalg.norm(targets[:, 4] - targets[:, 3], axis=-1), skeleton.bone_lengths[4])


def test_augmentations():
    from challencap_blender.references.augment import mirror, time_warp, turn

    clip = load_clip("kick")
    j = to_capture_joints(clip)
    np.testing.assert_allclose(mirror(mirror(j)), j)
    m = mirror(j)
    np.testing.assert_allclose(m[:, 3, 0], -j[:, 6, 0])  # the left shoulder is the old right one, mirrored
    bone = lambda x: np.linalg.norm(x[:, 4] - x[:, 3], axis=-1)  # noqa: E731
    np.testing.assert_allclose(bone(turn(j, 1.3)), bone(j))
    np.testing.assert_allclose(turn(j, 0.7)[..., 1], j[..., 1])  # heights unchanged
    fast = time_warp(j, speed=2.0)
    assert len(fast) == (len(j) - 1) // 2 + 1 and np.allclose(fast[0], j[0]) and np.allclose(fast[-1], j[-1])
    warped = time_warp(j, wobble=0.4, rng=np.random.default_rng(0))
    assert len(warped) == len(j) and np.allclose(warped[[0, -1]], j[[0, -1]])
    assert not np.allclose(warped, j)
    with pytest.raises(ValueError, match="speed"):
        time_warp(j, speed=0)


def test_two_clips_make_one_performance_by_splice_or_blend():
    from challencap_blender.references.augment import blend, splice

    walk, kick = (to_capture_joints(load_clip(name)) for name in ("walk", "kick"))
    joined = splice(walk, kick, seam=20, start=5, fade=6)
    assert len(joined) == 20 + len(kick) - 5 - 1
    np.testing.assert_allclose(joined[:14], walk[:14])  # the first clip, untouched before the fade
    step = np.linalg.norm(np.diff(joined[:, 0], axis=0), axis=-1)
    assert step.max() < 3 * np.median(step) + 0.02  # the pelvis carries on at the seam: no jump
    rel = lambda x: x - x[:, :1]  # noqa: E731
    bone = lambda x: np.linalg.norm(x[:, 4] - x[:, 3], axis=-1)  # noqa: E731
    np.testing.assert_allclose(bone(joined[20:]), bone(kick[6:]), atol=1e-9)  # the second clip's poses, turned
    mixed = blend(walk, kick, 0.5)
    n = min(len(walk), len(kick))
    assert mixed.shape == (n, 15, 3)
    np.testing.assert_allclose(blend(walk, kick, 0.0)[[0, -1]], walk[[0, -1]], atol=1e-9)  # the first, retimed
    np.testing.assert_allclose(rel(blend(walk, walk, 0.3)), rel(walk), atol=1e-9)
    with pytest.raises(ValueError, match="2\\+ frames"):
        splice(walk, kick, seam=1, start=0)


def test_splice_and_blend_takes_add_to_the_training_set_without_changing_it():
    from dataclasses import replace

    from challencap_blender.references.synthetic_takes import source_joints
    from challencap_blender.training.dataset import DataConfig, take_specs

    config = DataConfig(takes_per_clip=1, random_takes=2)
    plain = take_specs("train", config)
    wider = take_specs("train", replace(config, splice_takes=3, blend_takes=2))
    assert [s for s, _ in wider[: len(plain)]] == [s for s, _ in plain]
    assert config.key() == replace(config, splice_takes=0).key() != replace(config, splice_takes=3).key()
    extra = [s for s, _ in wider[len(plain) :]]
    assert [s.clip.split(":")[0] for s in extra] == ["splice"] * 3 + ["blend"] * 2
    for spec in extra:
        joints = source_joints(spec.clip, spec.speed, spec.wobble, spec.mirror, spec.heading,
                               np.random.default_rng(spec.seed), spec.tumble)  # fmt: skip
        assert joints.shape[1:] == (15, 3) and len(joints) > 20 and np.isfinite(joints).all()
