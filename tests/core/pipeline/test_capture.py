import json

import numpy as np
import pytest

from challencap_blender.cli import main
from challencap_blender.core.io.motion import REQUIRED_KEYS, Motion
from challencap_blender.core.model.body import PHENOTYPES, anny_template
from challencap_blender.core.model.camera import project_points

T_DEMO = 10  # conftest's demo_capture: frames 40:50


def _motion_npz(out):
    with np.load(out / "motion.npz") as data:
        for key in REQUIRED_KEYS:
            assert key in data
            if data[key].dtype.kind == "f":
                assert np.isfinite(data[key]).all(), key
        T = T_DEMO
        assert data["joints3d_cam"].shape == (T, 15, 3) and data["quats"].shape == (T, 15, 4)
        assert data["root_t"].shape == (T, 3) and data["conf"].shape == (T, 15)
        assert data["keypoints2d"].shape == (T, 15, 2) and data["keypoints_conf"].shape == (T, 15)
        assert data["K"].shape == (3, 3) and float(data["fps"]) == 60.0
        assert list(data["frame_indices"]) == list(range(40, 50))
        # the performer stands 2-5 m in front of the calibrated camera
        assert 2.0 < data["root_t"][:, 2].mean() < 5.0
        np.testing.assert_allclose(np.linalg.norm(data["quats"], axis=-1), 1.0, atol=1e-9)
        # C is the calibrated confidence; mediapipe's own score is kept beside it
        conf, visibility = data["keypoints_conf"], data["keypoints_visibility"]
        assert visibility.shape == (T, 15) and ((conf >= 0) & (conf <= 1)).all()
        assert np.abs(conf - visibility).max() > 0.1
    motion = Motion.load(out / "motion.npz")
    np.testing.assert_allclose(motion.joints3d(), np.load(out / "motion.npz")["joints3d_cam"], atol=1e-12)


def _detections_npz(out):
    from challencap_blender.core.io.detections import RefineInputs

    inputs = RefineInputs.load(out / "detections.npz")
    assert len(inputs.observations) == T_DEMO and inputs.quats.shape == (T_DEMO, 15, 4)
    assert inputs.observations.silhouettes is not None and inputs.observations.contacts.shape == (T_DEMO, 4)


def _overlay(out):
    import cv2

    cap = cv2.VideoCapture(str(out / "overlay.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == T_DEMO
    cap.release()


def _image(name):
    def check(out):
        import cv2

        image = cv2.imread(str(out / name))
        assert image is not None and image.std() > 1.0, name  # not blank

    return check


def _checks(out):
    import cv2

    checks = sorted(out.glob("check_0*.png"))
    assert len(checks) == 4 and all(cv2.imread(str(c)) is not None for c in checks)


def _side_checks(out):
    # the side views: the body (its check colour) standing on a grey ground under a light sky
    import cv2

    sides = sorted(out.glob("check_side_*.png"))
    assert len(sides) == 4
    side = cv2.imread(str(sides[0]))
    body = (side[..., 0] > side[..., 2] + 40).mean()  # bluish (BGR)
    assert 0.01 < body < 0.5
    assert side[5, side.shape[1] // 2].mean() > side[-5, side.shape[1] // 2].mean() + 40  # sky over ground


def _exported(name):
    def check(out):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name

    return check


#: every file the demo capture writes, and what makes it right
DEMO_OUTPUTS = {
    "motion.npz": _motion_npz,
    "detections.npz": _detections_npz,
    "overlay.mp4": _overlay,
    "contact_sheet.png": _image("contact_sheet.png"),
    "foot_contacts.png": _image("foot_contacts.png"),
    "check_*.png": _checks,
    "check_side_*.png": _side_checks,
    "capture.blend": _exported("capture.blend"),
    "capture.fbx": _exported("capture.fbx"),
    "capture.glb": _exported("capture.glb"),
    "capture.bvh": _exported("capture.bvh"),
}


@pytest.mark.slow
@pytest.mark.parametrize("output", list(DEMO_OUTPUTS))
def test_capture_demo_writes_the_output(demo_capture, output):
    DEMO_OUTPUTS[output](demo_capture)
    assert not list(demo_capture.glob("*.part*"))  # no temporary twin is left behind


@pytest.mark.slow
def test_demo_landmarks_reproject_and_the_ground_is_under_the_feet(demo_capture):
    with np.load(demo_capture / "motion.npz") as data:
        T = T_DEMO
        # mediapipe's 33 landmarks, flip-fixed; the same on the captured body; the feet
        assert data["landmarks2d"].shape == (T, 33, 2) and data["landmarks_world"].shape == (T, 33, 3)
        assert data["landmarks3d_cam"].shape == (T, 33, 3) and np.isfinite(data["landmarks3d_cam"]).all()
        lm_px = project_points(data["landmarks3d_cam"], data["K"])
        seen = data["landmarks_visibility"] > 0.8
        assert np.median(np.linalg.norm(lm_px - data["landmarks2d"], axis=-1)[seen]) < 40.0
        contacts, plane = data["contacts"], data["ground_plane"]
        assert contacts.shape == (T, 4) and ((contacts >= 0) & (contacts <= 1)).all()
        assert plane.shape == (4,) and abs(np.linalg.norm(plane[:3]) - 1) < 1e-9
        # the ground is under the performer: the pelvis is 0.6-1.3 m over it, up is towards -y (image up)
        assert 0.6 < np.median(data["joints3d_cam"][:, 0] @ plane[:3] + plane[3]) < 1.3
        assert plane[1] < -0.5
        # the world: gravity against the demo camera's calibration (its world's Z is up), the
        # floor perpendicular to it, the cues that voted
        from challencap_blender.core.pipeline.demo import demo_clip

        _, camera = demo_clip()
        true_up = camera.R @ np.array([0.0, 0.0, 1.0])
        gravity = data["gravity"]
        assert abs(np.linalg.norm(gravity) - 1) < 1e-9 and np.allclose(plane[:3], -gravity)
        assert np.degrees(np.arccos(-gravity @ true_up)) < 8.0
        cues = json.loads(str(data["gravity_cues"]))
        assert cues["source"] == "vote" and any(c["agreed"] for c in cues["cues"])
        assert data["support_levels"].shape[1] == 2 and data["support_levels"][0, 0] == 0.0
        assert data["support_level_of"].shape == (T, 4) and data["support_footprints"].shape[1:] == (4, 3)
        assert data["flight_phases"].shape == (0, 2)  # lunges: never in the air


def test_the_blender_scene_has_a_mesh_for_each_support_level(demo_capture):
    pytest.importorskip("bpy")
    import bpy

    levels = len(np.load(demo_capture / "motion.npz")["support_levels"])
    bpy.ops.wm.open_mainfile(filepath=str(demo_capture / "capture.blend"))
    ground = bpy.data.collections["ChallenCap Ground"]
    assert len(ground.objects) == levels and ground.objects[0].name == "ChallenCap Ground"
    z = [v.co.z for v in ground.objects[0].data.vertices]
    assert np.allclose(z, 0.0, atol=0.03)  # the lowest level is Blender's ground, Z = 0
    bpy.ops.wm.read_factory_settings(use_empty=True)


@pytest.mark.slow
def test_demo_body_is_fitted_to_the_clip(demo_capture):
    with np.load(demo_capture / "motion.npz") as data:
        # the default body's proportions were fitted to the clip; the motion is on that body
        body = json.loads(str(data["template_phenotype"]))
        assert body["fitted"] is True and set(body["phenotype"]) == set(PHENOTYPES)
        assert body["reprojection_after"] <= body["reprojection_before"]
        fitted = anny_template(**body["phenotype"])
        np.testing.assert_allclose(data["rest_joints"], fitted.joints, atol=1e-9)
        assert abs(body["height_m"] - fitted.height) < 1e-3


@pytest.mark.slow
def test_demo_wrists_and_ankles_follow_the_hand_and_foot_landmarks(demo_capture):
    """Those landmarks on the captured body reproject closer to the detections than with the
    wrists and ankles at rest."""
    from challencap_blender.core.model.landmarks import load_landmark_regressor, posed_landmarks
    from challencap_blender.core.optimize.extremities import END_JOINT_INDICES, END_LANDMARKS, _landmark_indices

    with np.load(demo_capture / "motion.npz") as data:
        fitted = anny_template(**json.loads(str(data["template_phenotype"]))["phenotype"])
        assert data["hands_feet_evidence"].shape == (T_DEMO, 4) and (data["hands_feet_evidence"] > 0).any()
        assert not np.allclose(np.abs(data["quats"][:, END_JOINT_INDICES, 0]), 1.0)
        at_rest = data["quats"].copy()
        at_rest[:, END_JOINT_INDICES] = [1.0, 0.0, 0.0, 0.0]
        lm_px = project_points(data["landmarks3d_cam"], data["K"])
        rest_px = project_points(posed_landmarks(fitted, at_rest, data["root_t"], load_landmark_regressor()), data["K"])
        ends = np.concatenate([_landmark_indices(j)[1:] for j in END_LANDMARKS])
        seen_ends = (data["landmarks_visibility"] > 0.8)[:, ends]
        solved_err = np.linalg.norm(lm_px[:, ends] - data["landmarks2d"][:, ends], axis=-1)[seen_ends]
        rest_err = np.linalg.norm(rest_px[:, ends] - data["landmarks2d"][:, ends], axis=-1)[seen_ends]
        assert np.median(solved_err) < np.median(rest_err), (np.median(solved_err), np.median(rest_err))


@pytest.mark.slow
def test_demo_stages_reproject_onto_the_detections(demo_capture):
    """Each stage is saved; the initial fit reprojects onto the detections, HybridNet stays near
    them, and the robust optimization (E_2D) brings the motion back onto them."""
    motion = Motion.load(demo_capture / "motion.npz")
    confident = motion.keypoints_conf > 0.5
    assert str(motion.extras["stages"]) == "init,hybrid,refine"
    root_init = motion.extras["root_t_init"]

    def reprojection(quats, root_t):
        joints = motion.skeleton.joints_from_quats(quats, root_t)
        return np.median(np.linalg.norm(project_points(joints, motion.K) - motion.keypoints2d, axis=-1)[confident])

    init = reprojection(motion.extras["quats_init"], root_init)
    hybrid = reprojection(motion.extras["quats_hybrid"], root_init)
    final = reprojection(motion.quats, motion.root_t)
    assert init < 15.0 and hybrid < 40.0
    assert not np.allclose(motion.extras["quats_init"], motion.extras["quats_hybrid"])
    assert final < hybrid and final < 20.0, (init, hybrid, final)


def test_the_confidence_option_keeps_mediapipes_visibility_as_c(tmp_path):
    code = main(["capture", "--demo", "--out", str(tmp_path), "--frames", "40:44", "--stages", "init",
                 "--confidence", "visibility", "--quiet", "--no-blender"])  # fmt: skip
    assert code == 0
    with np.load(tmp_path / "motion.npz") as data:
        np.testing.assert_array_equal(data["keypoints_conf"], data["keypoints_visibility"])
        assert json.loads(str(data["options"]))["options"]["confidence"] == "visibility"


def test_hands_capture_finger_curls_of_the_subjects_hands(tmp_path):
    """--hands: the hand landmarker on the tracked person's hands; each finger's curls,
    bridged and smoothed, inside their limits, and the hands found where the pose's wrists are."""
    from challencap_blender.core.detect.fingers import CURL_LIMITS
    from challencap_blender.core.model.landmarks import MEDIAPIPE_LANDMARK_NAMES

    code = main(["capture", "--demo", "--out", str(tmp_path), "--frames", "40:48", "--stages", "init",
                 "--hands", "--quiet", "--no-blender"])  # fmt: skip
    assert code == 0
    with np.load(tmp_path / "motion.npz") as data:
        T = 8
        assert data["hands_world"].shape == (T, 2, 21, 3) and data["hands2d"].shape == (T, 2, 21, 2)
        curls = data["finger_curls"]
        assert curls.shape == (T, 2, 5, 3) and np.isfinite(curls).all()
        assert ((curls >= CURL_LIMITS[0]) & (curls <= CURL_LIMITS[1])).all()
        found = np.isfinite(data["hands2d"][..., 0, 0])
        assert found.sum() >= T // 2, found
        wrists = data["landmarks2d"][:, [MEDIAPIPE_LANDMARK_NAMES.index(n) for n in ("l_wrist", "r_wrist")]]
        gap = np.linalg.norm(data["hands2d"][:, :, 0] - wrists, axis=-1)[found]
        assert np.median(gap) < 40.0, gap  # px, on a 1080 x 1920 clip
        assert json.loads(str(data["options"]))["options"]["hands"] is True
    with pytest.raises(ValueError, match="--hands runs the hand landmarker"):
        from challencap_blender.core.pipeline.capture import preflight
        from challencap_blender.core.pipeline.options import CaptureOptions

        preflight(CaptureOptions.from_dict({"hands": True, "keypoints_dir": str(tmp_path)}))


def test_refine_only_reruns_the_optimization_from_the_saved_detections(demo_capture, tmp_path, capsys):
    """capture --refine-only DIR: the same options give the same motion exactly; new ones are
    recorded and change it; what would need a new capture, a folder without saved detections
    and one without a capture are clear errors."""
    import shutil

    folder = tmp_path / "cap"
    shutil.copytree(demo_capture, folder)
    before = Motion.load(folder / "motion.npz")
    assert main(["capture", "--refine-only", str(folder), "--no-blender", "--quiet"]) == 0
    same = Motion.load(folder / "motion.npz")
    np.testing.assert_array_equal(same.quats, before.quats)
    np.testing.assert_array_equal(same.root_t, before.root_t)
    np.testing.assert_array_equal(same.extras["quats_hybrid"], before.extras["quats_hybrid"])
    assert main(["capture", "--refine-only", str(folder), "--smoothness", "1", "--lambda-2d", "0.5",
                 "--no-blender", "--quiet", "--out", str(tmp_path / "smooth")]) == 0  # fmt: skip
    smooth = Motion.load(tmp_path / "smooth" / "motion.npz")
    options = json.loads(str(smooth.extras["options"]))["options"]
    assert options["smoothness"] == 1.0 and options["optimization"]["lambda_2d"] == 0.5
    assert not np.allclose(smooth.quats, before.quats)
    accel = lambda m: np.abs(np.diff(m.joints3d(), n=2, axis=0)).mean()  # noqa: E731
    assert accel(smooth) < accel(before)
    np.testing.assert_array_equal(smooth.extras["quats_init"], before.extras["quats_init"])
    assert (tmp_path / "smooth" / "overlay.mp4").is_file()
    capsys.readouterr()
    assert main(["capture", "--refine-only", str(folder), "--fov", "50", "--quiet"]) == 2
    assert "fov_deg needs a new capture" in capsys.readouterr().err
    (folder / "detections.npz").unlink()
    assert main(["capture", "--refine-only", str(folder), "--quiet"]) == 2
    assert "no saved detections" in capsys.readouterr().err
    assert main(["capture", "--refine-only", str(tmp_path / "nothing"), "--quiet"]) == 2
    assert "no capture there" in capsys.readouterr().err


def test_capture_stages_are_validated_and_ordered():
    from challencap_blender.core.pipeline.options import parse_stages

    assert parse_stages("refine, init") == ("init", "refine")
    with pytest.raises(ValueError, match="include 'init'"):
        parse_stages("hybrid,refine")
    with pytest.raises(ValueError, match="unknown stage.*hybird"):
        parse_stages("init,hybird")
    # a capture with --stages init: test_options' rerun from the saved options


@pytest.mark.slow
def test_capture_with_openpose_keypoints(tmp_path, demo_capture):
    from challencap_blender.core.detect.openpose import save_openpose

    motion = Motion.load(demo_capture / "motion.npz")
    folder = tmp_path / "openpose"
    save_openpose(
        folder, [[(k, c)] for k, c in zip(motion.keypoints2d, motion.keypoints_conf, strict=False)], first_frame=40
    )
    from challencap_blender.core.pipeline.demo import demo_clip

    video, _ = demo_clip()
    code = main(
        [
            "capture",
            str(video),
            "--out",
            str(tmp_path / "op"),
            "--frames",
            "40:50",
            "--keypoints",
            str(folder),
            "--fov",
            "35",
            "--quiet",
            "--no-blender",
        ]
    )
    assert code == 0
    # files are matched to video frames by the frame number OpenPose puts in their names
    op = Motion.load(tmp_path / "op" / "motion.npz")
    np.testing.assert_allclose(op.keypoints2d, motion.keypoints2d, atol=1e-3)
    assert op.K[0, 0] != motion.K[0, 0]  # --fov replaced the calibrated intrinsics


@pytest.mark.slow
def test_check_renders_overlay_the_performer(demo_capture):
    """The skinned mesh in the check renders covers the performer's detected torso joints, and
    leaves most of the frame (the background) as the video."""
    import cv2

    from challencap_blender.core.detect.video import iter_frames
    from challencap_blender.core.pipeline.demo import demo_clip

    motion = Motion.load(demo_capture / "motion.npz")
    video, _ = demo_clip()
    checks = {int(p.stem.split("_")[1]): p for p in demo_capture.glob("check_0*.png")}
    frames = dict(f for f in iter_frames(video, range(min(checks), max(checks) + 1), rgb=False) if f[0] in checks)
    for frame, path in checks.items():
        image = cv2.imread(str(path)).astype(int)
        original = cv2.resize(frames[frame], (image.shape[1], image.shape[0]), interpolation=cv2.INTER_AREA)
        covered = np.abs(image - original).sum(-1) > 40  # where the mesh was drawn
        assert 0.02 < covered.mean() < 0.4
        t = list(motion.frame_indices).index(frame)
        scale = image.shape[1] / motion.image_size[0]
        for j in (0, 1, 2, 9, 12):  # pelvis, spine, neck, hips
            u, v = (motion.keypoints2d[t, j] * scale).astype(int)
            assert covered[max(v - 4, 0) : v + 5, max(u - 4, 0) : u + 5].mean() > 0.5, (path.name, j)


def test_capture_bad_inputs_are_clear_errors(tmp_path, capsys):
    out = ["--out", str(tmp_path / "o"), "--quiet", "--no-blender"]  # --no-blender: the same with or without bpy
    assert main(["capture", str(tmp_path / "missing.mp4"), *out]) == 2
    assert "video not found" in capsys.readouterr().err
    bad = tmp_path / "bad.mp4"
    bad.write_text("nope")
    assert main(["capture", str(bad), *out]) == 2
    assert "cannot open" in capsys.readouterr().err or "no decodable" in capsys.readouterr().err
    assert main(["capture", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert "VIDEO or --demo" in capsys.readouterr().err
    assert not (tmp_path / "o" / "motion.npz").exists()


def test_hybridnet_device_choice():
    import torch

    from challencap_blender.core.detect.observations import Observations
    from challencap_blender.core.pipeline.options import HybridNetOptions
    from challencap_blender.core.pipeline.stages import check_device, run_hybridnet

    q = np.tile(np.array([1.0, 0, 0, 0]), (8, 15, 1))
    seen = Observations(np.zeros((8, 15, 2)), np.ones((8, 15)))
    with pytest.raises(ValueError, match="device must be"):
        check_device("tpu")
    with pytest.raises(ValueError, match="tpu"):
        HybridNetOptions(device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="sees no CUDA GPU"):
            run_hybridnet(q, seen, HybridNetOptions(device="cuda"))
    else:  # the same answer on the GPU, to float32 precision
        on_gpu = run_hybridnet(q, seen, HybridNetOptions(device="cuda"))
        np.testing.assert_allclose(on_gpu, run_hybridnet(q, seen), atol=1e-4)


@pytest.mark.slow
def test_ctrl_c_stops_the_command_line_capture_and_writes_nothing(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "interrupted"
    proc = subprocess.Popen(
        [sys.executable, "-m", "challencap_blender", "capture", "--demo", "--out", str(out)],
        stderr=subprocess.PIPE,
        text=True,
        # as from a terminal: a test run started in the background (`cmd &`, nohup) ignores
        # SIGINT, the child would inherit that, and Python then installs no KeyboardInterrupt
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    seen = ""
    # the progress bars go to stderr; wait for frames being detected, not just the bar
    while "5/100" not in seen and proc.poll() is None:
        seen += proc.stderr.read(1)
    time.sleep(0.3)  # well inside the 100-frame detection
    start = time.monotonic()
    proc.send_signal(signal.SIGINT)
    rest = proc.communicate(timeout=60)[1]
    stopped_after = time.monotonic() - start
    assert proc.returncode == 130, seen + rest
    assert "cancelled: nothing new was written" in rest and "Traceback" not in rest
    assert not (out / "motion.npz").exists() and not list(out.glob("*.part*"))
    print(f"Ctrl-C to exit: {stopped_after:.2f} s")


def test_without_bpy_the_blender_outputs_are_refused_before_the_capture_runs(tmp_path, capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "bpy" else real(name, *a))
    assert main(["capture", "--demo", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "bpy" in err and "--no-blender" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_the_same_clip_is_scanned_for_people_once_per_process(monkeypatch):
    """A warm engine captures the same clip again and again: its person scan is remembered,
    keyed by the video file's fingerprint and the frames."""
    from challencap_blender.core.detect import people as people_module
    from challencap_blender.core.detect.video import probe
    from challencap_blender.core.pipeline import capture as capture_module
    from challencap_blender.core.pipeline.demo import demo_clip

    video, _ = demo_clip()
    calls = []
    original = people_module.people_in_frame
    monkeypatch.setattr(people_module, "people_in_frame", lambda *a, **k: calls.append(1) or original(*a, **k))
    monkeypatch.setattr(capture_module, "_SCANS", {})
    info = probe(video)
    first = capture_module.find_subject(video, range(40, 52), info, "largest")
    scanned = len(calls)
    again = capture_module.find_subject(video, range(40, 52), info, "largest")
    assert scanned > 0 and len(calls) == scanned and again[1] == first[1]
    capture_module.find_subject(video, range(41, 53), info, "largest")  # other frames: scanned anew
    assert len(calls) > scanned
