"""Gravity, support levels and flight (core/optimize/gravity.py, support.py, flight.py, world.py)."""

import numpy as np
import pytest

from challencap_blender.core.model.mass import COM_WEIGHTS, SEGMENTS, centre_of_mass
from challencap_blender.core.optimize.flight import (
    ballistic_targets,
    falls_freely,
    feet_leave_ground,
    flight_phases,
    flight_scale,
)
from challencap_blender.core.optimize.gravity import (
    CAMERA_UP,
    Cue,
    G,
    angle,
    balance_cue,
    fit_acceleration,
    image_lines_cue,
    parse_up,
    pick_image_cue,
    unit,
    vote,
)
from challencap_blender.core.optimize.support import contact_cue, find_levels


def tilted_up(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """The world's up in a camera pitched down by ``pitch_deg`` and rolled by ``roll_deg``."""
    p, r = np.radians(pitch_deg), np.radians(roll_deg)
    up = np.array([0.0, -np.cos(p), -np.sin(p)])  # looking down: up leans away from the camera's -y
    c, s = np.cos(r), np.sin(r)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ up


def basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e1 = unit(np.cross(up, [0.0, 0.0, 1.0]))
    return e1, np.cross(up, e1)


def test_mass_table_sums_to_the_whole_body():
    assert sum(share for share, _ in SEGMENTS.values()) == pytest.approx(1.0, abs=1e-3)
    assert COM_WEIGHTS.sum() == pytest.approx(1.0)
    joints = np.random.default_rng(0).normal(size=(3, 15, 3))
    shifted = joints + np.array([1.0, -2.0, 3.0])  # the CoM moves with the body
    assert np.allclose(centre_of_mass(shifted) - centre_of_mass(joints), [1.0, -2.0, 3.0])


def test_the_vote_averages_the_agreeing_cues_and_outvotes_the_odd_one():
    truth = tilted_up(20, 5)
    odd = tilted_up(50, -20)
    cues = [
        Cue("balance", unit(truth + [0.02, 0, 0]), np.radians(5), 50),
        Cue("image lines", truth, np.radians(1), 20),
        Cue("contacts", odd, np.radians(2), 80),  # precise but wrong: the 68° tipped plane of the issue
    ]
    g = vote(cues)
    assert g.source == "vote"
    assert np.degrees(angle(g.up, truth)) < 1.0
    assert list(g.agreed) == [True, True, False]
    assert any("contacts" in w and "outvoted" in w for w in g.warnings)
    assert np.allclose(g.vector, -g.up)


def test_no_cue_falls_back_to_the_camera_vertical_with_a_warning():
    g = vote([None, None])
    assert g.source == "fallback" and np.allclose(g.up, CAMERA_UP)
    assert any("camera's vertical" in w for w in g.warnings)
    # an implausible lone cue (the camera would be on its side) is not believed either
    g = vote([Cue("contacts", np.array([1.0, 0.0, 0.0]), 0.01, 10)])
    assert g.source == "fallback" and np.allclose(g.up, CAMERA_UP)


def test_a_given_up_is_taken_as_it_is():
    assert np.allclose(parse_up("0,-2,0"), [0, -1, 0])
    assert parse_up("auto") is None and parse_up("level") is None
    with pytest.raises(ValueError, match="X,Y,Z"):
        parse_up("up")
    g = vote([Cue("balance", tilted_up(10, 0), 0.1, 5)], given=np.array([0.0, -1.0, 0.0]))
    assert g.source == "given" and np.allclose(g.up, [0, -1, 0])


def test_balance_finds_up_from_a_body_standing_over_its_feet(rng):
    truth = tilted_up(25, -8)
    e1, e2 = basis(truth)
    T = 60
    feet = (np.array([1.0, 0.0, 4.0]) + rng.normal(0, 0.1, (T, 1)) * e1)[:, None] + np.zeros((T, 4, 3))
    feet += np.array([-0.1, -0.1, 0.1, 0.1])[:, None] * e1 + np.array([-0.1, 0.1, -0.1, 0.1])[:, None] * e2
    com = feet.mean(1) + 0.9 * truth + rng.normal(0, 0.02, (T, 3))
    cue = balance_cue(com, feet, np.ones((T, 4)), 30.0)
    assert np.degrees(angle(cue.up, truth)) < 2.0
    assert balance_cue(com, feet, np.zeros((T, 4)), 30.0) is None  # never on its feet: no cue


def box_jump_contacts(rng, up):
    """Contact points of a jump off a 0.8 m box towards the camera: 30 frames on the box top,
    10 in the air, 30 on the floor 1.5 m nearer the camera."""
    e1, e2 = basis(up)
    origin = np.array([0.0, 1.5, 6.0])  # a floor point; e2 runs along the floor (towards or away from the camera)
    frames = []
    for t in range(70):
        if t < 30:
            centre, h = origin, 0.8
        elif t < 40:
            centre, h = origin + 0.75 * e2, 1.3
        else:
            centre, h = origin + 1.5 * e2, 0.0
        drift = 0.3 * np.sin(t / 5) * e1 + 0.25 * np.cos(t / 7) * e2
        foot = [
            centre + drift + h * up + a * e1 + b * e2 for a, b in ((-0.2, -0.1), (-0.2, 0.15), (0.2, -0.1), (0.2, 0.15))
        ]
        frames.append(foot)
    points = np.array(frames) + rng.normal(0, 0.01, (70, 4, 3))
    contacts = np.ones((70, 4))
    contacts[30:40] = 0.0
    return points, contacts


def test_a_jump_off_a_box_gives_two_levels_and_no_tipped_floor(rng):
    up = tilted_up(15, 4)
    points, contacts = box_jump_contacts(rng, up)
    cue = contact_cue(points, contacts, CAMERA_UP, flights=[(30, 40)])
    assert np.degrees(angle(cue.up, up)) < 3.0
    # one plane through both stances is what tipped the world
    from challencap_blender.core.optimize.ground import fit_ground_plane

    one = fit_ground_plane(points, contacts, CAMERA_UP)
    assert np.degrees(angle(one[:3], up)) > 10.0
    levels = find_levels(points, contacts, up)
    assert len(levels) == 2
    assert levels.relative_heights[1] == pytest.approx(0.8, abs=0.03)
    assert (levels.level_of[:30] == 1).all() and (levels.level_of[40:] == 0).all()
    assert (levels.level_of[30:40] == -1).all()
    assert levels.footprints.shape == (2, 4, 3)
    # each footprint lies in its level's plane
    for k in range(2):
        assert np.allclose(levels.footprints[k] @ up + levels.plane(k)[3], 0.0, atol=1e-9)
    # in the air the feet have left both levels; a stance the contact model missed has not
    assert feet_leave_ground(points, levels, (30, 40))
    missed = points.copy()
    missed[30:40] = points[29]  # still on the box top, but no contact seen
    assert not feet_leave_ground(missed, levels, (30, 40))
    assert feet_leave_ground(missed, None, (30, 40))  # without levels nothing says otherwise
    _, e2 = basis(up)
    beside = missed.copy()
    beside[30:40] += 1.2 * e2 + 0.02 * up  # at the box top's height, but past its edge: in the air
    assert not levels.over(beside[35])[:, 1].any() and levels.over(beside[35])[:, 0].all()
    assert feet_leave_ground(beside, levels, (30, 40))


def test_one_floor_stays_one_level(rng):
    up = tilted_up(10, 0)
    points, contacts = box_jump_contacts(rng, up)
    points[:30] -= 0.8 * up  # the box is gone: the same stances on one floor
    levels = find_levels(points, contacts, up)
    assert len(levels) == 1
    assert find_levels(points, contacts, up, max_levels=1).heights.shape == (1,)


def test_contacts_on_one_spot_say_nothing_of_gravity(rng):
    points = np.array([0, 1.0, 4.0]) + rng.normal(0, 0.02, (40, 4, 3))
    assert contact_cue(points, np.ones((40, 4)), CAMERA_UP) is None


def parabola(T=40, fps=30.0, up=(0.0, -1.0, 0.0), start=(0.0, 0.0, 5.0), v0=(0.5, -3.0, 0.2)):
    t = np.arange(T)[:, None] / fps
    return np.array(start) + t * np.array(v0) - 0.5 * G * t**2 * unit(up)


def test_flight_phases_need_every_point_off_the_ground_long_enough():
    c = np.ones((30, 4))
    c[5:8] = 0.1  # 3 frames: contact noise
    c[12:20] = 0.1
    c[15, 0] = 0.9  # one heel still down: not a flight
    c[22:30] = 0.0  # the take ends in the air (a trampoline)
    assert flight_phases(c) == [(16, 20), (22, 30)]  # 12-15 is 3 frames
    c[15, 0] = 0.1
    assert flight_phases(c) == [(12, 20), (22, 30)]
    hands = np.zeros((30, 2), bool)
    hands[14] = True  # a cartwheel's hand on the floor
    assert flight_phases(c, hands) == [(15, 20), (22, 30)]  # 12-13 is too short


def test_free_fall_is_told_from_a_missed_stance():
    up = tilted_up(20, 5)
    com = parabola(up=up)
    assert falls_freely(com, (0, 40), 30.0, up)
    still = np.array([0.0, 0.0, 5.0]) + 0.02 * np.sin(np.arange(40))[:, None] * up  # a lunge's CoM barely moves
    assert not falls_freely(still, (0, 40), 30.0, up)
    # falling, but thrown about in depth far harder than it falls (one view's jitter): not a flight
    e1, _ = basis(up)
    thrown = com + 0.5 * 3.0 * G * (np.arange(40) / 30.0)[:, None] ** 2 * e1
    assert not falls_freely(thrown, (0, 40), 30.0, up)
    acc, _ = fit_acceleration(com, 30.0)
    assert np.allclose(acc, -G * up, atol=1e-6)


def test_ballistic_targets_and_the_scale_a_flight_measures(rng):
    up = tilted_up(10, -5)
    com = parabola(up=up)
    noisy = com + rng.normal(0, 0.01, com.shape)
    target = ballistic_targets(noisy, [(5, 35)], 30.0, up)
    assert np.isnan(target[:5]).all() and np.isnan(target[35:]).all()
    assert np.abs(target[5:35] - com[5:35]).max() < 0.02
    s, sd = flight_scale(com / 1.3, (0, 40), 30.0, up)  # a scene seen at 1/1.3 of its size
    assert s == pytest.approx(1.3, rel=1e-6) and sd < 1e-6
    s, sd = flight_scale(noisy, (0, 40), 30.0, up)
    assert s == pytest.approx(1.0, abs=3 * sd + 0.02)


def draw_scene(K, up, size=(960, 540)):
    """A synthetic image: 12 vertical poles of a room and a floor's receding edges, seen by K with
    the camera's up ``up`` (camera frame), white on grey."""
    import cv2

    image = np.full((size[1], size[0]), 90, np.uint8)
    e1, e2 = basis(up)
    project = lambda X: (K @ X)[:2] / (K @ X)[2]  # noqa: E731
    for k in range(12):  # poles: along up, standing on the floor 1.5 m below the camera
        base = -1.5 * up + (k - 5.5) * 0.8 * e1 + (6 + (k % 3)) * np.array([0, 0, 1.0])
        a, b = project(base), project(base + 2.5 * up)
        cv2.line(image, tuple(int(v) for v in a), tuple(int(v) for v in b), 230, 3, cv2.LINE_AA)
    for k in range(6):  # floor edges running away from the camera: near-vertical in the image
        a3 = -1.5 * up + (k - 2.5) * 0.5 * e1 + 3.0 * e2
        a, b = project(a3), project(a3 + 6.0 * e2)
        cv2.line(image, tuple(int(v) for v in a), tuple(int(v) for v in b), 40, 5, cv2.LINE_AA)
    return image


def test_image_lines_find_the_vertical_among_the_floors_edges():
    K = np.array([[800.0, 0, 480], [0, 800.0, 270], [0, 0, 1]])
    up = tilted_up(18, 6)
    candidates = image_lines_cue(draw_scene(K, up), K)
    assert candidates, "no vanishing point found"
    best = min(candidates, key=lambda c: angle(c.up, up))
    assert np.degrees(angle(best.up, up)) < 1.5
    body = Cue("balance", unit(up + [0.05, 0.0, 0.05]), np.radians(5), 30)
    assert pick_image_cue(candidates, body) is best
    assert pick_image_cue([], body) is None
    far = Cue("balance", tilted_up(-30, 20), np.radians(5), 30)  # the lines are not the body's verticals
    assert pick_image_cue(candidates, far) is None
    assert pick_image_cue(candidates, None) is candidates[0]
    assert image_lines_cue(np.full((200, 300), 128, np.uint8), K) == []  # a blank wall: no candidate


def rest_motion(template, T, root_t, lying=False):
    """T frames of the rest pose at root_t (T, 3), upright in an OpenCV camera (or lying)."""
    from challencap_blender.core.model.skeleton import rotmat_to_quat

    q = np.zeros((T, 15, 4))
    q[..., 0] = 1.0
    R = np.diag([1.0, -1.0, -1.0])  # body y up -> camera -y
    if lying:
        R = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]) @ R  # the body's up along the view
    q[:, 0] = rotmat_to_quat(R)
    return q, np.asarray(root_t, float)


def test_no_upright_frame_and_no_contact_falls_back_with_a_warning(template):
    from challencap_blender.core.optimize.world import estimate_world

    T = 40
    q, t = rest_motion(template, T, np.tile([0.0, 0.5, 4.0], (T, 1)), lying=True)
    world = estimate_world(template, q, t, np.zeros((T, 4)), 30.0)
    assert world.gravity.source == "fallback" and np.allclose(world.gravity.up, CAMERA_UP)
    assert any("camera's vertical" in w for w in world.warnings)
    assert world.levels is None and world.phases == []
    assert world.ground_plane is None
    arrays = world.arrays()
    assert np.allclose(arrays["gravity"], [0, 1, 0]) and arrays["flight_phases"].shape == (0, 2)


def test_a_trampoline_flight_that_never_lands_is_found_and_scaled(template):
    from challencap_blender.core.optimize.world import estimate_world

    T, fps = 24, 30.0
    up = np.array([0.0, -1.0, 0.0])
    t = np.arange(T)[:, None] / fps
    root = np.array([0.0, 0.2, 4.0]) + t * np.array([0.0, -3.5, 0.0]) - 0.5 * G * t**2 * up  # up, then down
    q, root = rest_motion(template, T, root)
    world = estimate_world(template, q, root, np.zeros((T, 4)), fps)
    assert world.phases == [(0, T)]  # in the air from the first frame to the last
    s, sd = world.scales[0]
    assert s == pytest.approx(1.0, abs=0.01)
    assert world.gravity.source == "vote" and np.degrees(angle(world.gravity.up, up)) < 2.0  # the flight says so


def test_the_world_terms_hold_each_heel_on_its_level(template, rng):
    from challencap_blender.core.optimize.world import estimate_world, world_terms

    T = 60
    root = np.tile([0.0, 0.2, 4.0], (T, 1))
    root[40:] += [0.0, 0.8, -1.0]  # a drop of 0.8 m (camera y is down), one metre nearer
    q, root = rest_motion(template, T, root)
    contacts = np.ones((T, 4))
    contacts[25:40] = 0.0
    root[25:40] = np.linspace(root[24], root[40], 17)[1:-1]  # no free fall: a missed stance, not a flight
    world = estimate_world(template, q, root, contacts, 30.0, gravity=vote([], given=CAMERA_UP))
    assert len(world.levels) == 2
    assert world.levels.relative_heights[1] == pytest.approx(0.8, abs=0.01)
    assert world.phases == []  # it did not fall freely
    terms = world_terms(world, template, q, root, 30.0)
    assert terms.heel_d.shape == (T, 2) and (terms.phase == -1).all()
    assert np.allclose(np.abs(terms.heel_d[:15] - terms.heel_d[45:]), 0.8, atol=0.01)  # the box, then the floor
    part = terms.frames(slice(10, 20))
    assert part.heel_d.shape == (10, 2) and part.phase.shape == (10,)


def test_a_camera_that_turns_during_the_clip_is_warned_about(template):
    from challencap_blender.core.model.skeleton import quat_multiply, rotmat_to_quat
    from challencap_blender.core.optimize.world import estimate_world, world_warnings

    T = 60
    q, t = rest_motion(template, T, np.tile([0.0, 0.2, 4.0], (T, 1)))
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    roll = rotmat_to_quat(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]))  # the camera rolls 30° half-way
    q[30:, 0] = quat_multiply(roll[None], q[30:, 0])
    t[30:] = t[30:] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]).T
    world = estimate_world(template, q, t, np.ones((T, 4)), 30.0)
    assert any("camera seems to move" in w for w in world.warnings)
    assert any("camera seems to move" in w for w in world_warnings(world.arrays()))
    still, _ = rest_motion(template, T, np.tile([0.0, 0.2, 4.0], (T, 1)))
    calm = estimate_world(template, still, np.tile([0.0, 0.2, 4.0], (T, 1)), np.ones((T, 4)), 30.0)
    assert not any("camera seems to move" in w for w in calm.warnings)


def test_a_tripod_on_a_slope_sees_a_tilted_world_and_finds_its_up(template, rng):
    from challencap_blender.core.model.skeleton import quat_multiply, rotmat_to_quat
    from challencap_blender.core.optimize.world import estimate_world

    T = 60
    up = tilted_up(25, 8)  # the camera pitched down 25° and rolled 8°
    x = unit(np.cross(up, [0.0, 0.0, 1.0]))
    R_tilt = np.stack([x, -up, np.cross(x, -up)], axis=1)  # camera <- a level camera's frame
    q, t = rest_motion(template, T, np.tile([0.0, 0.2, 4.0], (T, 1)) + rng.normal(0, 0.003, (T, 3)))
    q[:, 0] = quat_multiply(rotmat_to_quat(R_tilt)[None], q[:, 0])
    t = t @ R_tilt.T
    world = estimate_world(template, q, t, np.ones((T, 4)), 30.0)
    assert world.gravity.source == "vote"
    # within the balance cue's own 5° (the rest pose's CoM is 3 cm behind its mid-foot)
    assert np.degrees(angle(world.gravity.up, up)) < 5.0
    assert np.degrees(angle(CAMERA_UP, up)) > 20.0  # the fallback would have tipped it
    assert len(world.levels) == 1
