"""C3D marker files as capture joints: named joint centres and Plug-in Gait's markers, Z-up mm
files turned Y up, short gaps filled, long ones left unknown, and clear errors for a file that
is no C3D or has no humanoid skeleton. The files are written here with the c3d package."""

import warnings

import numpy as np
import pytest

from challencap_blender.core.model.skeleton import JOINT_INDEX
from challencap_blender.references.c3d_markers import c3d_capture_joints, harrington_hips, load_c3d

Z_UP = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # Y-up metres -> a Z-up file's axes
LIMBS = [j for j in range(15) if j not in (JOINT_INDEX["pelvis"], JOINT_INDEX["spine"], JOINT_INDEX["neck"])]


def write_c3d(path, labels, positions, rate=100.0, up="+Z", invalid=None):
    """A C3D of ``positions`` (T, M, 3) Y-up metres, written in mm with ``up`` the file's up
    axis ('+Z': turned Z up); ``invalid`` (T, M) bool points marked invalid."""
    import c3d

    writer = c3d.Writer(point_rate=rate)
    writer.set_point_labels(labels)
    writer.set_screen_axis("+X", up)
    pts = positions @ (Z_UP.T if up == "+Z" else np.eye(3)) * 1000.0
    frames = []
    for t in range(len(pts)):
        p = np.zeros((len(labels), 5), np.float32)
        p[:, :3] = pts[t]
        if invalid is not None:
            p[invalid[t], 3] = -1.0
        frames.append((p, np.zeros((0, 0), np.float32)))
    writer.add_frames(frames)
    with open(path, "wb") as handle, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "No analog data found"
        writer.write(handle)
    return path


@pytest.fixture(scope="module")
def truth(skeleton):
    rng = np.random.default_rng(5)
    T = 40
    sway = np.sin(np.linspace(0, 3, T)[:, None, None] + rng.uniform(0, 2 * np.pi, (1, 15, 4)))
    quats = np.tile([1.0, 0, 0, 0], (T, 15, 1)) + 0.3 * sway  # a smooth motion
    quats /= np.linalg.norm(quats, axis=-1, keepdims=True)
    root_t = np.stack([np.linspace(0, 1, T), np.full(T, 0.95), np.zeros(T)], 1)
    return skeleton.joints_from_quats(quats, root_t)


def test_named_joint_centres_in_a_z_up_file_read_back_y_up(tmp_path, truth):
    names = {"l_shoulder": "LSJC", "l_elbow": "LEJC", "l_wrist": "LWJC", "r_shoulder": "RSJC", "r_elbow": "REJC",
             "r_wrist": "RWJC", "l_hip": "LHJC", "l_knee": "LKJC", "l_ankle": "LAJC", "r_hip": "RHJC",
             "r_knee": "RKJC", "r_ankle": "RAJC"}  # fmt: skip
    labels = ["C7", *names.values()]
    positions = np.concatenate([truth[:, [JOINT_INDEX["neck"]]], truth[:, [JOINT_INDEX[j] for j in names]]], 1)
    points = load_c3d(write_c3d(tmp_path / "centres.c3d", labels, positions))
    assert points.fps == 100.0 and points.up == 2 and points.labels == labels
    joints, conf, method = c3d_capture_joints(points)
    assert method == "named joint centres" and conf.all()
    assert np.abs(joints[:, LIMBS] - truth[:, LIMBS]).max() < 1e-4  # (float32 mm)


def test_plug_in_gait_markers_give_the_limbs_and_harringtons_hips(tmp_path, truth):
    J = JOINT_INDEX
    markers = {f"{s}{m}": truth[:, J[f"{s.lower()}_{joint}"]] for s in "LR"
               for joint, m in (("shoulder", "SHO"), ("elbow", "ELB"), ("knee", "KNE"), ("ankle", "ANK"))}  # fmt: skip
    for s in "LR":
        wrist = truth[:, J[f"{s.lower()}_wrist"]]
        markers[f"{s}WRA"], markers[f"{s}WRB"] = wrist + [0.02, 0, 0], wrist - [0.02, 0, 0]
    hips_mid = 0.5 * (truth[:, J["l_hip"]] + truth[:, J["r_hip"]])
    # a level pelvis facing +Z, 24 cm between the ASIS, 15 cm deep, around the hips' midpoint
    width, depth = 0.24, 0.15
    origin = hips_mid + [0, 0.30 * width + 0.0109, 0.24 * depth + 0.0099]
    markers |= {"LASI": origin + [width / 2, 0, 0], "RASI": origin - [width / 2, 0, 0],
                "LPSI": origin + [0.05, 0, -depth], "RPSI": origin + [-0.05, 0, -depth]}  # fmt: skip
    markers["LFHD"] = truth[:, J["neck"]] + [0, 0.2, 0]  # other markers are ignored
    labels = list(markers)
    invalid = np.zeros((len(truth), len(labels)), bool)
    invalid[10:13, labels.index("LKNE")] = True  # a 30 ms gap: filled
    invalid[5:35, labels.index("RANK")] = True  # 300 ms: left unknown
    points = load_c3d(write_c3d(tmp_path / "pig.c3d", labels, np.stack(list(markers.values()), 1), invalid=invalid))
    joints, conf, method = c3d_capture_joints(points)
    assert method == "Plug-in Gait markers"
    assert np.abs(joints[:, J["l_knee"]] - truth[:, J["l_knee"]]).max() < 0.03
    assert conf[:, J["l_knee"]].all() and not conf[5:35, J["r_ankle"]].any() and conf[:5, J["r_ankle"]].all()
    side = 0.33 * width + 0.0073  # Harrington's lateral offset from the pelvis' middle
    assert np.abs(joints[:, J["l_hip"]] - (hips_mid + [side, 0, 0])).max() < 1e-4
    assert np.abs(joints[:, J["r_hip"]] - (hips_mid - [side, 0, 0])).max() < 1e-4
    assert np.abs(joints[:, J["l_elbow"]] - truth[:, J["l_elbow"]]).max() < 1e-4


def test_harrington_hips_lie_behind_below_and_beside_the_asis():
    lasi, rasi = np.array([[0.12, 0, 0]]), np.array([[-0.12, 0, 0]])
    lpsi, rpsi = np.array([[0.05, 0, -0.15]]), np.array([[-0.05, 0, -0.15]])  # x left, y up, z forward
    left, right = harrington_hips(lasi, rasi, lpsi, rpsi)
    assert left[0] == pytest.approx([0.33 * 0.24 + 0.0073, -(0.30 * 0.24 + 0.0109), -(0.24 * 0.15 + 0.0099)])
    assert right[0] == pytest.approx(left[0] * [-1, 1, 1])


def test_a_file_that_is_no_c3d_or_no_humanoid_says_so(tmp_path, truth):
    (tmp_path / "notes.c3d").write_text("not a c3d file")
    with pytest.raises(ValueError, match="not a readable C3D file"):
        load_c3d(tmp_path / "notes.c3d")
    points = load_c3d(write_c3d(tmp_path / "props.c3d", ["Bat1", "Bat2", "Bat3"], truth[:, :3]))
    with pytest.raises(ValueError, match=r"props.c3d: no humanoid skeleton: its points \(Bat1, Bat2, Bat3\)"):
        c3d_capture_joints(points, "props.c3d")


def test_a_c3d_file_is_a_marker_reference_of_a_session(tmp_path, truth):
    from challencap_blender.references.session import find_session
    from challencap_blender.references.synth import load_source

    names = ("LShoulder", "LElbow", "LWrist", "RShoulder", "RElbow", "RWrist", "LHip", "LKnee", "LAnkle", "RHip",
             "RKnee", "RAnkle")  # fmt: skip
    joints = [JOINT_INDEX[j] for j in ("l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist", "l_hip",
                                        "l_knee", "l_ankle", "r_hip", "r_knee", "r_ankle")]  # fmt: skip
    (tmp_path / "lib").mkdir()
    path = write_c3d(tmp_path / "lib" / "roll.c3d", list(names), truth[:, joints], rate=60.0, up="+Y")
    assert find_session(tmp_path / "lib").mocap == [path]
    positions, conf, fps, name = load_source(bvh=path)
    assert fps == 60.0 and name == "roll (named joint centres)" and conf.all()
    assert np.abs(positions[:, LIMBS] - truth[:, LIMBS]).max() < 1e-4
