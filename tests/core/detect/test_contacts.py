"""Feet on the ground (core/detect/contacts.py, core/optimize/ground.py): foot points, contact
probabilities, the ground plane."""

import numpy as np
import pytest

from challencap_blender.core.detect import contacts
from challencap_blender.core.model.landmarks import FOOT_LANDMARKS, NUM_LANDMARKS
from challencap_blender.core.model.skeleton import JOINT_INDEX
from challencap_blender.core.optimize import ground as floor


def test_template_foot_points_are_heels_and_toes_under_the_ankles(template):
    points = floor.template_foot_points(template)
    for side, ankle in ((0, "l_ankle"), (1, "r_ankle")):
        a = template.joints[JOINT_INDEX[ankle]]
        heel, toe = points[2 * side], points[2 * side + 1]
        assert heel[2] < a[2] < toe[2]  # z forward: heel behind, toe in front
        assert 0.12 < toe[2] - heel[2] < 0.35  # a foot's length
        assert 0.03 < a[1] - heel[1] < 0.15 and abs(toe[1] - heel[1]) < 0.03  # flat sole under the ankle
        assert np.sign(heel[0]) == (1 if side == 0 else -1)  # x = the subject's left
    np.testing.assert_allclose(floor.ankle_heights(template), template.joints[[11, 14], 1] - points[[0, 2], 1])
    posed = floor.motion_foot_positions(
        template.skeleton, np.tile([1.0, 0, 0, 0], (2, 15, 1)), np.array([[0, 0, 0], [1.0, 2, 3]]),
        floor.foot_offsets(template),
    )  # fmt: skip
    np.testing.assert_allclose(posed[0], points - template.joints[0], atol=1e-9)
    np.testing.assert_allclose(posed[1] - posed[0], np.broadcast_to([1.0, 2, 3], (4, 3)), atol=1e-9)


def _plane(normal, point):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    return np.concatenate([n, [-n @ np.asarray(point, float)]])


def test_ground_plane_recovers_a_tilted_floor_despite_outliers(rng):
    truth = _plane([0.2, -0.9, 0.3], [0.1, 1.2, 3.0])
    n = truth[:3]
    u = np.cross(n, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    pts = np.array([0.1, 1.2, 3.0]) + rng.uniform(-0.6, 0.6, (200, 1)) * u + rng.uniform(-0.6, 0.6, (200, 1)) * v
    pts += rng.normal(0, 0.005, pts.shape)
    pts[:20] += 0.3 * n  # a foot in the air, wrongly called in contact
    w = np.ones(len(pts))
    plane = floor.fit_ground_plane(pts.reshape(50, 4, 3), w.reshape(50, 4), up_hint=np.array([0, -1.0, 0]))
    assert np.degrees(np.arccos(min(plane[:3] @ n, 1.0))) < 1.0
    assert abs(plane[3] - truth[3]) < 0.01
    # footprints on a line leave the tilt about that line free: it stays with the up hint
    line = np.array([0.0, 1.0, 3.0]) + np.linspace(-1, 1, 40)[:, None] * np.array([0.0, 0, 1.0])
    plane = floor.fit_ground_plane(line[:, None], np.ones((40, 1)), up_hint=np.array([0.3, -1.0, 0]))
    hint = np.array([0.3, -1.0, 0]) / np.linalg.norm([0.3, -1.0, 0])
    assert plane[:3] @ hint > 0.999 and abs(line @ plane[:3] + plane[3]).max() < 1e-6
    # no contact at all: the up hint through the lowest point
    plane = floor.fit_ground_plane(line[:, None], np.zeros((40, 1)), up_hint=np.array([0, -1.0, 0]))
    np.testing.assert_allclose(plane, [0, -1.0, 0, 1.0], atol=1e-9)


def _walk(T=60, fps=30.0):
    """mediapipe-like landmarks of a person whose left foot is planted while the right one
    swings up and forward (px and world m, world y down like mediapipe's)."""
    lm = np.zeros((T, NUM_LANDMARKS, 3))
    lm[..., 2] = 0.9
    world = np.zeros((T, NUM_LANDMARKS, 3))
    t = np.arange(T) / fps
    lm[:, :, 0], lm[:, :, 1] = 500.0, 400.0  # the body
    for k, idx in enumerate(FOOT_LANDMARKS):
        left = k < 2
        x = 480.0 + 20 * (k % 2)
        lift = 0 * t if left else 60 * np.abs(np.sin(2 * np.pi * t))
        swing = 0 * t if left else 150 * np.sin(2 * np.pi * t)
        lm[:, idx, 0] = x + swing
        lm[:, idx, 1] = 900.0 - lift
        world[:, idx] = np.stack([(x + swing) / 500, 0.9 - lift / 500, 0 * t], -1)
    return lm, world


def test_contact_probabilities_tell_a_planted_foot_from_a_swinging_one():
    lm, world = _walk()
    p = contacts.contact_probabilities(lm, world, torso_px=200.0, fps=30.0)
    assert p.shape == (60, 4) and ((p >= 0) & (p <= 1)).all()
    assert p[:, :2].mean() > 0.6 and p[:, :2].mean() > p[:, 2:].mean() + 0.3, p.mean(0)
    lm[10:20, :, 2] = 0.0  # nobody detected in those frames
    lm[10:20, :, :2] = np.nan
    world[10:20] = np.nan
    p = contacts.contact_probabilities(lm, world, torso_px=200.0, fps=30.0)
    assert (p[10:20] == 0).all() and np.isfinite(p).all()
    with pytest.raises(ValueError, match=r"\(T, 33, 3\)"):
        contacts.contact_features(lm[:, :15], world, 200.0, 30.0)


def test_true_contacts_need_a_foot_low_and_still():
    T = 10
    ankles = np.full((T, 2, 3), 0.08)
    ankles[:, 1, 1] = 0.25  # the right foot high
    assert (
        contacts.true_contacts(ankles, np.array([0, 1.0, 0, 0]), np.full(2, 0.08), fps=30.0).tolist()
        == [[True, False]] * T
    )
    ankles[:, 1, 1] = 0.09
    ankles[:, 1, 0] = np.arange(T) * 0.05  # low, but 1.5 m/s at 30 fps
    assert not contacts.true_contacts(ankles, np.array([0, 1.0, 0, 0]), np.full(2, 0.08), fps=30.0)[:, 1].any()


def test_contact_model_round_trips_and_refuses_other_features():
    model = contacts.load_contact_model()
    again = contacts.ContactModel.from_dict(model.to_dict())
    f = np.random.default_rng(0).normal(size=(5, len(contacts.CONTACT_FEATURES)))
    np.testing.assert_allclose(again.logit(f), model.logit(f))
    d = model.to_dict()
    d["features"] = d["features"][:-1]
    with pytest.raises(ValueError, match="not this version"):
        contacts.ContactModel.from_dict(d)


def test_blender_ground_is_the_capture_ground_plane(rng):
    """ground_camera_matrix with a capture's ground plane: the plane's points land on Blender's
    Z = 0 and its normal becomes +Z, whatever the camera's tilt."""
    from challencap_blender.core.model.blender_space import ground_camera_matrix
    from challencap_blender.core.model.camera import camera_to_blender_world

    plane = _plane([0.1, -0.8, -0.4], [0.2, 1.1, 3.5])
    joints = np.array([0.2, 0.0, 3.5]) + rng.normal(0, 0.3, (10, 15, 3))
    cam = ground_camera_matrix(joints, 0.08, plane)
    n = plane[:3]
    u = np.cross(n, [1.0, 0, 0])
    on_plane = (
        np.array([0.2, 1.1, 3.5]) + rng.uniform(-1, 1, (20, 1)) * u + rng.uniform(-1, 1, (20, 1)) * np.cross(n, u)
    )
    world = camera_to_blender_world(on_plane, cam)
    np.testing.assert_allclose(world[:, 2], 0.0, atol=1e-9)
    above = camera_to_blender_world(on_plane + 0.5 * n, cam)
    np.testing.assert_allclose(above[:, 2], 0.5, atol=1e-9)


def test_flatten_feet_lays_the_soles_on_the_ground_without_moving_a_joint(template, rng):
    """Shanks tilted every which way: where both heel and toe are in contact the sole's normal
    becomes the ground's (or the limit allows no closer), elsewhere nothing changes, and no
    capture joint moves."""
    from challencap_blender.core.model.skeleton import quat_to_rotmat
    from challencap_blender.references import synthetic_motion as synthetic

    sk = template.skeleton
    T = 12
    theta = synthetic.random_poses(rng, T, 0.4, skeleton=sk)
    quats = sk.angles_to_quats(theta, np.tile([np.pi, 0, 0], (T, 1)) + rng.normal(0, 0.1, (T, 3)))
    t = np.tile([0.0, 0.3, 3.0], (T, 1))
    ground = _plane([0.05, -1.0, 0.1], [0, 1.2, 3.0])
    c = np.zeros((T, 4))
    c[: T // 2] = 1.0
    flat = floor.flatten_feet(sk, quats, t, c, ground)
    np.testing.assert_allclose(sk.joints_from_quats(flat, t), sk.joints_from_quats(quats, t), atol=1e-9)
    np.testing.assert_allclose(flat[T // 2 :], quats[T // 2 :], atol=1e-12)
    _, glob0 = sk.forward(quat_to_rotmat(quats), t)
    _, glob1 = sk.forward(quat_to_rotmat(flat), t)
    for j in (11, 14):
        before = np.degrees(np.arccos(np.clip(glob0[: T // 2, j, :, 1] @ ground[:3], -1, 1)))
        after = np.degrees(np.arccos(np.clip(glob1[: T // 2, j, :, 1] @ ground[:3], -1, 1)))
        assert (after <= before + 1e-6).all() and np.median(after) < 5.0, (before, after)


def test_feet_sunk_into_their_level_are_lifted_onto_it_and_the_rest_left_alone(template, rng):
    """A body standing on a plane, sunk 10 cm into it on a few frames with its feet in contact:
    afterwards no foot point in contact is more than SINK_ALLOWANCE under the plane, the lift
    eases in and out, and frames over the plane or out of contact keep their translation."""
    from challencap_blender.references import synthetic_motion as synthetic

    sk = template.skeleton
    T = 30
    quats = sk.angles_to_quats(synthetic.random_poses(rng, T, 0.05, skeleton=sk), np.tile([np.pi, 0, 0], (T, 1)))
    offsets = floor.foot_offsets(template)
    t = np.tile([0.0, 0.0, 3.0], (T, 1))
    ground = _plane([0.0, -1.0, 0.0], [0, 0, 3.0])  # up is -y (the camera's up)
    lowest = (floor.motion_foot_positions(sk, quats, t, offsets) @ ground[:3] + ground[3]).min(1)
    t[:, 1] += lowest[:, None].ravel()  # every frame's lowest foot point on the plane
    sunk = t.copy()
    sunk[10:16, 1] += 0.10  # 10 cm down (y points down)
    c = np.ones((T, 4))
    c[25:] = 0.0
    sunk[25:, 1] += 0.10  # sunk, but not in contact: left alone
    lifted = floor.lift_onto_levels(sk, quats, sunk, offsets, c, None, ground)
    height = floor.motion_foot_positions(sk, quats, lifted, offsets) @ ground[:3] + ground[3]
    assert (height[:25].min(1) >= -floor.SINK_ALLOWANCE - 1e-6).all()
    np.testing.assert_allclose(lifted[25:], sunk[25:])
    np.testing.assert_allclose(lifted[:5], sunk[:5], atol=1e-3)  # far from the sink: within a mm
    lift = (sunk - lifted)[:, 1]
    assert np.abs(np.diff(lift)).max() < 0.06  # eased, not a 10 cm step
    assert (lift >= -1e-12).all()  # only ever up
