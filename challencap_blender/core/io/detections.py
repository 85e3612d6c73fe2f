"""detections.npz: what capture's robust optimization starts from, saved in the capture folder so
that Refine Again can run it alone; its reader beside its writer."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..detect.observations import Observations
from ..detect.silhouette import Silhouettes
from ..model.body import Template
from ..model.camera import Camera
from ..util.files import atomic_write

#: the file in a capture folder with what the optimization started from (Refine Again)
REFINE_INPUTS = "detections.npz"
_REFINE_INPUTS_FORMAT = "challencap-refine-inputs/1"


@dataclass
class RefineInputs:
    """What capture's robust optimization starts from, saved in the capture folder so it can
    run again alone (``refine_again``): the body the motion is on; the camera; the motion
    entering the optimization (quats (T, 15, 4) wxyz after HybridNet, with the hands and feet as
    solved on the fit; root_t (T, 3) m, on the fitted body); and the observations as the solve
    took them: keypoints and landmarks in undistorted pixels, the silhouettes as detected
    (distorted image space), the world joints and landmarks, and the feet's contact
    probabilities whatever ``feet_on_ground`` said (None where the source had none)."""

    template: Template
    camera: Camera
    quats: np.ndarray
    root_t: np.ndarray
    observations: Observations

    _MOTION = ("quats", "root_t")
    _OBSERVED = ("keypoints", "confidence", "world", "contacts", "landmarks", "landmarks_world", "image_up")

    def arrays(self) -> tuple[dict[str, np.ndarray], dict]:
        """(arrays, JSON meta) of everything here (``from_arrays`` reads them back)."""
        t, seen, cam = self.template, self.observations, self.camera
        arrays = {k: getattr(self, k) for k in self._MOTION}
        arrays |= {k: getattr(seen, k) for k in self._OBSERVED if getattr(seen, k) is not None}
        if seen.fps:
            arrays["fps"] = np.float64(seen.fps)
        arrays |= {"template_" + k: getattr(t, k) for k in ("vertices", "faces", "joints", "weights")}
        arrays |= {"K": cam.K, "dist": cam.dist, "image_size": np.array((cam.width, cam.height))}
        if seen.silhouettes is not None:
            arrays |= seen.silhouettes.arrays()
        return arrays, {"format": _REFINE_INPUTS_FORMAT, "template_name": t.name, "template_phenotype": t.phenotype}

    def save(self, path: str | Path) -> None:
        """One compressed .npz (atomic: a partial file never takes the name)."""
        arrays, meta = self.arrays()
        with atomic_write(Path(path)) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def from_arrays(cls, data: dict[str, np.ndarray], meta: dict) -> RefineInputs:
        """The RefineInputs whose ``arrays()`` these are."""
        template = Template(
            data["template_vertices"], data["template_faces"], data["template_joints"], data["template_weights"],
            name=meta.get("template_name", "template"), phenotype=meta.get("template_phenotype") or {},
        )  # fmt: skip
        width, height = (int(v) for v in data["image_size"])
        camera = Camera(K=data["K"], width=width, height=height, dist=data["dist"])
        seen = Observations(
            silhouettes=Silhouettes.from_arrays(data),
            distortion=camera.dist if camera.has_distortion else None,
            fps=float(data["fps"]) if "fps" in data else None,
            **{k: data.get(k) for k in cls._OBSERVED},
        )
        return cls(template, camera, data["quats"], data["root_t"], seen)

    @classmethod
    def load(cls, path: str | Path) -> RefineInputs:
        """Read what ``save`` wrote; FileNotFoundError / ValueError saying what is wrong."""
        import zipfile
        import zlib

        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(
                f"{path.parent}: no saved detections ({REFINE_INPUTS}); Refine Again needs a capture made "
                "with this version (capture it once more)"
            )
        try:
            with np.load(path, allow_pickle=False) as d:
                meta = json.loads(str(d["meta"]))
                if meta.get("format") != _REFINE_INPUTS_FORMAT:
                    raise ValueError(f"{path}: not ChallenCap's saved detections")
                data = {k: d[k] for k in d.files}
        except (OSError, KeyError, EOFError, ValueError, NotImplementedError, zipfile.BadZipFile, zlib.error) as exc:
            raise ValueError(f"{path}: not readable saved detections ({exc})") from None
        try:
            return cls.from_arrays(data, meta)
        except KeyError as exc:
            raise ValueError(f"{path}: saved detections without {exc}") from None
