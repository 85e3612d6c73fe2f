#!/usr/bin/env python
"""Self-calibration from the performer (references/selfcal.py), measured on real footage:
pose2sim's 4-view demo posed from its performer's keypoints alone, against its Qualisys
calibration. Each view is captured as references build captures it, once with the Qualisys
intrinsics (the poses alone are measured) and once with capture's default camera (a phone's
60° across the longer side: what a session without any calibration gets).

    .venv/bin/python -m scripts.bench.self_calibration

Reported per view, in the first view's frame: the rotation error (degrees), the position
error (mm) and the distance to the first view (mm); and the RMS reprojection error.
Writes results/self_calibration.json.
"""

from __future__ import annotations

import argparse

import numpy as np

from scripts.bench.harness import Results

VIEWS = ("cam01", "cam02", "cam03", "cam04")


def main() -> None:
    from challencap_blender.core.model.body import anny_template
    from challencap_blender.core.model.camera import Camera
    from challencap_blender.core.pipeline.demo import demo_clip
    from challencap_blender.references.calibration import load_calibration
    from challencap_blender.references.selfcal import self_calibrate
    from challencap_blender.training.sessions import capture_view

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args = parser.parse_args()
    results = Results("self_calibration", args)
    video, _ = demo_clip()
    truth = load_calibration(video.parent.parent / "calibration" / "Calib.qca.txt")
    bones = anny_template().skeleton.bone_lengths
    columns = ["rotation error (deg)", "position error (mm)", "distance to cam01 (mm)", "focal used (px)"]
    for intrinsics in ("Qualisys", "capture's default (phone 60°)"):
        given = intrinsics == "Qualisys"
        views = [capture_view(video.parent / f"{v}.mp4", truth[v] if given else None) for v in VIEWS]
        cams = [truth[v] if given else views[k].camera for k, v in enumerate(VIEWS)]
        unposed = [Camera(K=c.K, width=c.width, height=c.height, name=v) for c, v in zip(cams, VIEWS, strict=True)]
        kp = np.stack([v.observations.keypoints for v in views], 1)
        conf = np.stack([v.observations.confidence for v in views], 1)
        posed, error = self_calibrate(unposed, kp, conf, bones)
        table = results.table(f"intrinsics: {intrinsics}; RMS reprojection {error:.1f} px", ["view", *columns])
        first = truth[VIEWS[0]]
        for name, cam in zip(VIEWS[1:], posed[1:], strict=True):
            R_rel = truth[name].R @ first.R.T
            t_rel = truth[name].t - R_rel @ first.t
            angle = np.degrees(np.arccos(np.clip((np.trace(cam.R.T @ R_rel) - 1) / 2, -1, 1)))
            where, true_where = -cam.R.T @ cam.t, -R_rel.T @ t_rel
            table.add(name, float(angle), 1000 * float(np.linalg.norm(where - true_where)),
                      1000 * float(np.linalg.norm(true_where)), float(cam.K[0, 0]))  # fmt: skip
        table.print()
    results.write()


if __name__ == "__main__":
    main()
