"""A synthetic reference session: three calibrated cameras around a performance, each clip
started at another moment, and each view as training/sessions.capture_view would give it
(exact keypoints with a pixel of noise, an initial fit sharing one error), for the session
build and fine-tuning tests."""

import numpy as np

from challencap_blender.core.detect.observations import Observations
from challencap_blender.core.model.camera import Camera
from challencap_blender.references import synthetic_motion as synthetic
from challencap_blender.references.calibration import save_calibration
from challencap_blender.training.sessions import View

FPS, T = 30.0, 150
STARTS = {"cam_a": 20, "cam_b": 27, "cam_c": 14}  # each clip's first frame of the performance


def cameras():
    cams = {}
    for name, yaw in zip(STARTS, (0.0, 1.6, -1.9), strict=True):
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])  # looking at the origin from 3.5 m
        cams[name] = Camera(K=np.array([[1200.0, 0, 640], [0, 1200.0, 480], [0, 0, 1]]), width=1280, height=960,
                            R=R, t=np.array([0.0, 0.2, 3.5]), name=name)  # fmt: skip
    return cams


def performance(skeleton):
    rng = np.random.default_rng(3)
    theta = synthetic.smooth_motion(synthetic.random_poses(rng, 20, fraction=0.7), 14)[: T + 40]
    rv = np.stack([np.zeros(len(theta)), np.linspace(0, 2.5, len(theta)), np.full(len(theta), np.pi)], 1)
    quats = skeleton.angles_to_quats(theta, rv)
    root = np.stack([np.sin(np.linspace(0, 3, len(theta))) * 0.3, np.zeros(len(theta)), np.zeros(len(theta))], 1)
    return quats, root


def views(skeleton, performance, cams, blind=None):
    """Each camera's View as capture_view would give it (exact keypoints, a noisy initial fit)."""
    quats, root = performance
    joints = skeleton.joints_from_quats(quats, root)
    rng = np.random.default_rng(4)
    out = {}
    for name, cam in cams.items():
        rows = slice(STARTS[name], STARTS[name] + T)
        kp = cam.project(joints[rows]) + rng.normal(scale=1.0, size=(T, 15, 2))
        conf = np.ones((T, 15))
        if blind is not None and name in blind:
            conf[blind[name]] = 0.0
        world = joints[rows] - joints[rows, :1]
        seen = Observations(kp, conf, world=world @ cam.R.T)
        q_init = quats[rows].copy()
        q_init[:, 4] = quats[rows][:, 4][:, [0, 2, 1, 3]]  # a wrong elbow: what HybridNet learns to mend
        t_cam = root[rows] @ cam.R.T + cam.t
        unposed = Camera(K=cam.K, width=cam.width, height=cam.height, name=name)  # capture's own camera
        out[name] = View(name, seen, q_init / np.linalg.norm(q_init, axis=-1, keepdims=True), t_cam, FPS, unposed)
    return out


def session_folder(tmp_path, cams, names=None, calibration=True):
    folder = tmp_path / "session"
    folder.mkdir(parents=True)
    for name in names or cams:
        (folder / f"{name}.mp4").write_bytes(b"")  # capture_view is replaced: only the names matter
    if calibration:
        save_calibration(cams, folder / "Calib.toml")
    return folder
