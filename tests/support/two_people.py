"""A clip with two rendered performers in it, for the --person tests: one larger (nearer the
camera, at the side), the other smaller, farther, in the middle of the frame and alone in it for
the first frames, so mediapipe's own tracker locks on the smaller one."""

from __future__ import annotations

from pathlib import Path

import numpy as np

K = np.array([[900.0, 0, 640], [0, 900.0, 360], [0, 0, 1]])
SIZE = (1280, 720)
#: root translations (camera frame, metres) of the near, large performer and the far, central one
NEAR = np.array([-1.0, 0.15, 3.2])
FAR = np.array([0.35, 0.35, 6.0])


#: the frame the near performer walks in: mediapipe's tracker has locked on the far one by then
NEAR_ENTERS = 4


#: with ``cross``: the far performer walks from this x (m, camera frame) to the other, passing
#: behind the near one (hidden by them for a few frames)
CROSS_FROM, CROSS_TO = 1.2, -2.6


def two_people_clip(
    template, path: Path, frames: int = 30, seed: int = 3, cross: bool = False
) -> dict[str, np.ndarray]:
    """Render the clip to ``path`` (mp4, 30 fps); returns each performer's projected joints
    {'near': (T, 15, 2), 'far': (T, 15, 2)} px (the near one's before NEAR_ENTERS: NaN).
    ``cross``: the far performer walks across behind the near one (CROSS_FROM to CROSS_TO)."""
    import cv2

    from challencap_blender.core.render.overlay import VideoWriter
    from challencap_blender.references import synthetic_motion as synthetic
    from challencap_blender.references.render import PersonRenderer, random_appearance

    rng = np.random.default_rng(seed)
    sk = template.skeleton
    out, renders = {}, {}
    for name, root, yaw in (("near", NEAR, 0.4), ("far", FAR, 0.0)):
        theta = synthetic.smooth_motion(synthetic.frontal_poses(rng, frames // 10 + 2, 0.1, sk), 10)[:frames]
        rv = synthetic.facing_camera(np.full(frames, yaw))
        t = root + np.linspace(0, 0.15, frames)[:, None] * np.array([1.0, 0, 0])
        if cross and name == "far":
            t = root + np.linspace(CROSS_FROM - root[0], CROSS_TO - root[0], frames)[:, None] * np.array([1.0, 0, 0])
        quats = sk.angles_to_quats(theta, rv)
        joints = sk.joints_from_quats(quats, t)
        out[name] = (joints[..., :2] / joints[..., 2:]) * np.diag(K)[:2] + K[:2, 2]
        look = random_appearance(np.random.default_rng(seed + len(renders)), blur=False, noise=False)
        look.background, look.background_seed = "gradient", seed
        renders[name] = PersonRenderer(template, K, SIZE, look, seed)
        renders[name].verts = template.skin(quats, t)
    out["near"][:NEAR_ENTERS] = np.nan
    writer = VideoWriter(path, 30.0, SIZE)
    try:
        for f in range(frames):
            far, far_mask = renders["far"].render(renders["far"].verts[f])
            near, near_mask = renders["near"].render(renders["near"].verts[f])
            near_mask &= f >= NEAR_ENTERS
            frame = np.where(near_mask[..., None], near, far)  # the near performer in front
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        writer.close(keep=True)
    except BaseException:
        writer.close(keep=False)
        raise
    return out
