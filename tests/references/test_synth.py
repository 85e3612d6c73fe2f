"""synth -> capture -> score_capture: a scored test of the whole capture from any mocap file;
the truth.npz contract; clear errors for bad input."""

import numpy as np
import pytest
from support.bvh_files import hierarchy_lines

from challencap_blender.cli import main

pytestmark = pytest.mark.slow  # renders, detects and captures


def _write_bvh(path, names, fps=60.0, frames=40, z_up=False):
    """A small humanoid BVH (cm, Y up, ZXY rotations) with swinging legs and arms, its joints
    named by ``names`` (a dict from our roles to the file's names)."""
    n = names
    tree = [  # (role, parent role, offset cm)
        ("hips", None, (0, 95, 0)), ("spine", "hips", (0, 12, 0)), ("neck", "spine", (0, 40, 0)),
        ("l_arm", "spine", (17, 36, 0)), ("l_forearm", "l_arm", (28, 0, 0)), ("l_hand", "l_forearm", (25, 0, 0)),
        ("r_arm", "spine", (-17, 36, 0)), ("r_forearm", "r_arm", (-28, 0, 0)), ("r_hand", "r_forearm", (-25, 0, 0)),
        ("l_upleg", "hips", (9, -6, 0)), ("l_leg", "l_upleg", (0, -42, 0)), ("l_foot", "l_leg", (0, -40, 0)),
        ("r_upleg", "hips", (-9, -6, 0)), ("r_leg", "r_upleg", (0, -42, 0)), ("r_foot", "r_leg", (0, -40, 0)),
    ]  # fmt: skip
    children = {role: [c for c, p, _ in tree if p == role] for role, _, _ in tree}
    offsets = {role: off for role, _, off in tree}
    lines, order = hierarchy_lines("hips", children, n, offsets, end_site=(0, -5, 0))
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {1 / fps:.6f}"]
    for t in range(frames):
        s = np.sin(2 * np.pi * t / frames)
        swing = {"l_upleg": (0, 30 * s, 0), "r_upleg": (0, -30 * s, 0), "l_leg": (0, 25 * (1 + s), 0),
                 "r_leg": (0, 25 * (1 - s), 0), "l_arm": (-60, 0, 0), "r_arm": (60, 0, 0),
                 "l_forearm": (0, 0, -30 * (1 + s)), "r_forearm": (0, 0, 30 * (1 - s))}  # fmt: skip
        values = [2.0 * t, 95.0, 0.0, 0.0, 0.0, 0.0]
        if z_up:  # the same performance in a Z-up file: the root turned +90 degrees about x
            values = [2.0 * t, 0.0, 95.0, 0.0, 90.0, 0.0]
        for role in order[1:]:
            values += list(swing.get(role, (0, 0, 0)))
        lines.append(" ".join(f"{v:.4f}" for v in values))
    path.write_text("\n".join(lines) + "\n")
    return path


MIXAMO = {"hips": "mixamorig:Hips", "spine": "mixamorig:Spine", "neck": "mixamorig:Neck",
          "l_arm": "mixamorig:LeftArm", "l_forearm": "mixamorig:LeftForeArm", "l_hand": "mixamorig:LeftHand",
          "r_arm": "mixamorig:RightArm", "r_forearm": "mixamorig:RightForeArm", "r_hand": "mixamorig:RightHand",
          "l_upleg": "mixamorig:LeftUpLeg", "l_leg": "mixamorig:LeftLeg", "l_foot": "mixamorig:LeftFoot",
          "r_upleg": "mixamorig:RightUpLeg", "r_leg": "mixamorig:RightLeg",
          "r_foot": "mixamorig:RightFoot"}  # fmt: skip


def _round_trip(tmp_path, source_args, name):
    clip, cap = tmp_path / f"{name}_clip", tmp_path / f"{name}_cap"
    assert main(["synth", *source_args, "--out", str(clip), "--size", "640x360", "--quiet"]) == 0
    intrinsics = (clip / "intrinsics.txt").read_text().strip()
    assert main(["capture", str(clip / "video.mp4"), "--intrinsics", intrinsics, "--out", str(cap),
                 "--stages", "init,hybrid", "--no-blender", "--quiet"]) == 0  # fmt: skip
    return clip, cap


def test_synth_capture_score_round_trip_and_the_truth_contract(tmp_path, capsys):
    import cv2

    from challencap_blender.core.io.motion import Motion
    from challencap_blender.core.model.skeleton import JOINT_NAMES, Skeleton

    clip, cap = _round_trip(tmp_path, ["--clip", "walk", "--frames", "0:24", "--seed", "1"], "walk")
    with np.load(clip / "truth.npz") as truth:
        T = len(truth["joints3d_cam"])
        assert truth["joints3d_cam"].shape == (T, 15, 3) and list(truth["joint_names"]) == list(JOINT_NAMES)
        assert truth["quats"].shape == (T, 15, 4) and truth["root_t"].shape == (T, 3) and truth["K"].shape == (3, 3)
        assert (
            float(truth["fps"]) == 30.0 and truth["phenotype"].shape == (6,) and truth["rest_joints"].shape == (15, 3)
        )
        joints = Skeleton(truth["rest_joints"]).joints_from_quats(truth["quats"], truth["root_t"])
        np.testing.assert_allclose(joints, truth["joints3d_cam"], atol=1e-9)
        K = truth["K"]
        uv = truth["joints3d_cam"][..., :2] / truth["joints3d_cam"][..., 2:] * K[[0, 1], [0, 1]] + K[:2, 2]
        assert (uv >= 0).all() and (uv[..., 0] < 640).all() and (uv[..., 1] < 360).all()  # always in view
        assert truth["masks"].shape[0] == T and truth["masks"].any(axis=(1, 2)).all()
    fx, fy, cx, cy = (float(v) for v in (clip / "intrinsics.txt").read_text().split(","))
    np.testing.assert_allclose([fx, fy, cx, cy], [K[0, 0], K[1, 1], K[0, 2], K[1, 2]], rtol=1e-6)
    video = cv2.VideoCapture(str(clip / "video.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == T and int(video.get(cv2.CAP_PROP_FRAME_WIDTH)) == 640
    video.release()
    # the capture scores against the truth, every stage it saved
    from scripts.bench import score_capture as score

    capsys.readouterr()
    assert (
        score.main(
            [
                "--truth",
                str(clip / "truth.npz"),
                "--motion",
                str(cap / "motion.npz"),
                "--json",
                str(tmp_path / "s.json"),
            ]
        )
        == 0
    )
    table = capsys.readouterr().out
    assert "| initial fit |" in table and "| + HybridNet |" in table and "PA-MPJPE" in table
    import json

    stages = json.loads((tmp_path / "s.json").read_text())["stages"]
    # a walk, frontal enough: the capture is in the right place, within a body's size
    assert stages["initial fit"]["PA-MPJPE"] < 150 and stages["initial fit"]["absolute MPJPE"] < 1000
    assert len(Motion.load(cap / "motion.npz")) == T


def test_a_mixamo_bvh_at_60_fps_films_at_30(tmp_path):
    bvh = _write_bvh(tmp_path / "walk.bvh", MIXAMO, fps=60.0, frames=40)
    clip = tmp_path / "bvh_clip"
    assert main(["synth", "--bvh", str(bvh), "--frames", "0:20", "--out", str(clip), "--size", "480x270",
                 "--quiet"]) == 0  # fmt: skip
    with np.load(clip / "truth.npz") as truth:
        assert len(truth["joints3d_cam"]) in (10, 11)  # 19/60 s of source at 30 fps: 9.5 frame steps
        np.testing.assert_allclose(truth["source_frames"][[0, -1]], [0, 19])
        # the hips' 2 cm a frame forward (60 fps) is the truth's 4 cm a frame (30 fps), in some direction
        step = np.linalg.norm(np.diff(truth["root_t"], axis=0), axis=1)
        assert 0.02 < np.median(step) < 0.08


def test_a_z_up_bvh_stands_upright(tmp_path):
    bvh = _write_bvh(tmp_path / "zup.bvh", MIXAMO, fps=30.0, frames=12, z_up=True)
    clip = tmp_path / "zup_clip"
    assert main(["synth", "--bvh", str(bvh), "--out", str(clip), "--size", "320x240", "--quiet"]) == 0
    with np.load(clip / "truth.npz") as truth:
        j, K = truth["joints3d_cam"], truth["K"]
        v = j[..., 1] / j[..., 2] * K[1, 1] + K[1, 2]
        assert (v[:, 2] < v[:, 0]).all()  # the neck above the pelvis in the image (y down)


def test_bad_synth_input_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "snake.bvh"  # a chain of three bones: no legs, no arms
    bad.write_text("HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation "
                   "Xrotation Yrotation\n JOINT b\n {\n  OFFSET 0 10 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n"
                   "  End Site\n  {\n   OFFSET 0 10 0\n  }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.033\n"
                   + "0 0 0 0 0 0 0 0 0\n" * 2)  # fmt: skip
    out = str(tmp_path / "o")
    assert main(["synth", "--bvh", str(bad), "--out", out, "--quiet"]) == 2
    assert "snake.bvh: no humanoid skeleton" in capsys.readouterr().err
    assert main(["synth", "--clip", "moonwalk", "--out", out, "--quiet"]) == 2
    assert "unknown DeepMimic clip 'moonwalk'" in capsys.readouterr().err
    assert main(["synth", "--clip", "walk", "--frames", "10:10", "--out", out, "--quiet"]) == 2
    assert "nothing to film" in capsys.readouterr().err
    assert main(["synth", "--clip", "walk", "--body", "height=2", "--out", out, "--quiet"]) == 2
    assert "within 0-1" in capsys.readouterr().err
    assert not (tmp_path / "o" / "truth.npz").exists()
