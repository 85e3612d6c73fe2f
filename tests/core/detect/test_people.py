"""Who capture follows (--person, core/detect/people.py): the people of the first second, the choice,
identity switches; end to end on a rendered clip with two performers."""

import numpy as np
import pytest

from challencap_blender.core.detect.people import (
    Person,
    choose_person,
    identity_switches,
    match_people,
    parse_person,
    scan_frame_indices,
)

PEOPLE = [  # left to right: a large one at the left, a small one in the middle, a medium one at the right
    Person(np.array([100.0, 100, 400, 700]), 0, 300.0 * 600),
    Person(np.array([600.0, 300, 700, 500]), 0, 100.0 * 200),
    Person(np.array([900.0, 200, 1100, 600]), 2, 200.0 * 400),
]
SIZE = (1280, 720)


def test_each_choice_picks_its_person_and_bad_choices_say_why():
    assert choose_person(PEOPLE, "largest", SIZE) == 0
    assert choose_person(PEOPLE, "center", SIZE) == 1
    assert choose_person(PEOPLE, "3", SIZE) == 2
    assert choose_person(PEOPLE, "650,400", SIZE) == 1  # inside the middle one's box
    assert choose_person(PEOPLE, "850,420", SIZE) == 2  # nearest the right one's box
    with pytest.raises(ValueError, match=r"no person 4; 3 found in the first second \(1-3"):
        choose_person(PEOPLE, "4", SIZE)
    with pytest.raises(ValueError, match="outside the 1280x720 frame"):
        choose_person(PEOPLE, "1300,10", SIZE)
    with pytest.raises(ValueError, match="nobody was found"):
        choose_person([], "largest", SIZE)
    for bad in ("0", "biggest", "1,2,3"):
        with pytest.raises(ValueError, match="--person"):
            parse_person(bad)
    assert parse_person("Centre") == "center" and parse_person(" 12.5, 40 ") == (12.5, 40.0)
    from challencap_blender.core.pipeline.options import CaptureOptions

    with pytest.raises(ValueError, match="--person"):
        CaptureOptions.from_dict({"person": "tallest"})


def test_people_are_matched_across_the_first_second_left_to_right():
    a, b = np.array([500.0, 100, 600, 400]), np.array([100.0, 120, 200, 420])
    people = match_people([(0, [a]), (14, [a + 5, b]), (29, [b + 4, a + 10])])
    assert len(people) == 2
    assert np.allclose(people[0].box, b) and people[0].first_frame == 14  # the left one came in later
    assert np.allclose(people[1].box, a) and people[1].first_frame == 0
    assert scan_frame_indices(100, 30.0) == [0, 14, 28] and scan_frame_indices(1, 30.0) == [0]
    assert scan_frame_indices(2, 30.0) == [0, 1]


def test_identity_switches_are_the_torso_jumping_to_someone_else():
    from challencap_blender.core.model.skeleton import JOINT_INDEX

    T = 40
    kp = np.zeros((T, 15, 2))
    conf = np.ones((T, 15))

    def person(x, scale):
        out = np.zeros((15, 2))
        for name, (dx, dy) in {"l_shoulder": (20, 0), "r_shoulder": (-20, 0), "l_hip": (15, 100),
                               "r_hip": (-15, 100)}.items():  # fmt: skip
            out[JOINT_INDEX[name]] = [x + scale * dx, 200 + scale * dy]
        return out

    for t in range(T):
        kp[t] = person(300 + 2 * t, 1.0) if t < 25 else person(800, 0.5)  # someone else from frame 25
    conf[10:13] = 0.0  # hidden a moment: no switch
    assert identity_switches(kp, conf).tolist() == [25]
    assert identity_switches(kp[:25], conf[:25]).tolist() == []


@pytest.fixture(scope="module")
def two_people(template, tmp_path_factory):
    from support.two_people import two_people_clip

    path = tmp_path_factory.mktemp("two") / "two_people.mp4"
    return path, two_people_clip(template, path)


@pytest.mark.slow
@pytest.mark.parametrize(
    "who,follows", [("largest", "near"), ("2", "far"), ("center", "far"), ("700,420", "far"), ("1", "near")]
)
def test_capture_follows_the_chosen_person(two_people, tmp_path, who, follows):
    """The near performer is larger; mediapipe's own tracker locks on the far one (alone in
    the first frames). Each --person follows its own, through frames where someone else is
    more prominent; the near one's frames before it walks in are marked hidden."""
    from support.two_people import NEAR_ENTERS, K

    from challencap_blender.cli import main

    path, truth = two_people
    intrinsics = f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"
    argv = ["capture", str(path), "--out", str(tmp_path), "--stages", "init", "--no-blender", "--quiet",
            "--person", who, "--intrinsics", intrinsics]  # fmt: skip
    assert main(argv) == 0
    with np.load(tmp_path / "motion.npz") as data:
        kp, conf = data["keypoints2d"], data["keypoints_conf"]
        seen = conf > 0.3
        gap = {name: np.nanmedian(np.linalg.norm(kp - joints, axis=-1)[seen]) for name, joints in truth.items()}
        other = "far" if follows == "near" else "near"
        assert gap[follows] < 15.0 and gap[other] > 150.0, gap
        assert len(data["people_boxes"]) == 2 and data["identity_switches"].size == 0
        hidden = data["subject_hidden"]
        assert hidden.sum() == (NEAR_ENTERS if follows == "near" else 0), np.flatnonzero(hidden)
        assert not data["fitted"][hidden].any()  # hidden frames are interpolated


@pytest.mark.slow
def test_a_person_that_does_not_exist_is_a_clear_error(two_people, tmp_path, capsys):
    from challencap_blender.cli import main

    path, _ = two_people
    for who, message in (("3", "there is no person 3; 2 found"), ("5000,10", "outside the 1280x720 frame")):
        assert main(["capture", str(path), "--out", str(tmp_path), "--person", who, "--quiet"]) == 2
        assert message in capsys.readouterr().err


@pytest.fixture(scope="module")
def crossing(template, tmp_path_factory):
    from support.two_people import two_people_clip

    path = tmp_path_factory.mktemp("crossing") / "crossing.mp4"
    return path, two_people_clip(template, path, frames=60, cross=True)


@pytest.mark.slow
@pytest.mark.parametrize("who,follows", [("2", "far"), ("1", "near")])
def test_two_people_crossing_keep_their_identities(crossing, tmp_path, capsys, who, follows):
    """The far performer walks behind the near one, hidden for a dozen frames. The near one is
    followed throughout. The far one is never swapped for the near one (who is larger: the
    tracker refuses a torso that grows by more than a third): while hidden they have no
    detection, and where they come out on the other side they are found again (the search
    looks where their speed takes them, with the near one painted out)."""
    from support.two_people import K

    from challencap_blender.cli import main

    path, truth = crossing
    intrinsics = f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"
    out = tmp_path / who
    argv = ["capture", str(path), "--out", str(out), "--stages", "init", "--no-blender", "--quiet",
            "--person", who, "--intrinsics", intrinsics]  # fmt: skip
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 0, err
    other = "near" if follows == "far" else "far"
    with np.load(out / "motion.npz") as data:
        kp, conf = data["keypoints2d"], data["keypoints_conf"]
        switches = data["identity_switches"] - data["frame_indices"][0]  # video frames -> positions
    seen = conf > 0.3
    gap = {name: np.linalg.norm(kp - joints, axis=-1) for name, joints in truth.items()}
    per_frame = {name: np.array([np.nanmedian(g[t][seen[t]]) if seen[t].any() else np.nan for t in range(len(kp))])
                 for name, g in gap.items()}  # fmt: skip
    taken = np.flatnonzero((per_frame[other] < 30.0) & ~(per_frame[follows] < 30.0))  # the other one's frames
    if follows == "near":
        assert np.nanmedian(per_frame[follows][-12:]) < 30.0 and len(taken) <= 2, taken
    else:
        assert len(taken) == 0 and len(switches) == 0, (taken, switches)
        last = slice(-8, None)
        seen_last = np.isfinite(per_frame[follows][last])
        closer = per_frame[follows][last] < per_frame[other][last]
        # found again in at least half of the last 8 frames (fully out from behind by the last 5)
        assert seen_last.sum() >= 4 and closer[seen_last].all(), (per_frame[follows][last], per_frame[other][last])
