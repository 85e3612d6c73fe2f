"""detections.npz: what capture's robust optimization starts from, saved in the capture folder so
that Refine Again can run it alone; its reader beside its writer."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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
    run again alone (``refine_again``): the body the motion is on; the camera (K (3, 3) px,
    dist, image_size (w, h)); the motion entering the optimization (quats (T, 15, 4) wxyz after
    HybridNet, with the hands and feet as solved on the fit; root_t (T, 3) m, on the fitted
    body); the detections: keypoints (T, 15, 2) undistorted px and confidence (T, 15), the
    silhouettes as detected (distorted image space) or None, mediapipe's world joints (T, 15, 3),
    the feet's contact probabilities (T, 4) whatever ``feet_on_ground`` said, and its 33
    landmarks (T, 33, 3) [undistorted px, visibility] and world landmarks (T, 33, 3) (None where
    the source had none)."""

    template: Template
    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    quats: np.ndarray
    root_t: np.ndarray
    keypoints: np.ndarray
    confidence: np.ndarray
    silhouettes: Silhouettes | None = None
    world: np.ndarray | None = None
    contacts: np.ndarray | None = None
    landmarks: np.ndarray | None = None
    landmarks_world: np.ndarray | None = None

    _ARRAYS = ("quats", "root_t", "keypoints", "confidence", "world", "contacts", "landmarks", "landmarks_world")

    def camera(self) -> Camera:
        return Camera(K=self.K, width=int(self.image_size[0]), height=int(self.image_size[1]), dist=self.dist)

    def arrays(self) -> tuple[dict[str, np.ndarray], dict]:
        """(arrays, JSON meta) of everything here (``from_arrays`` reads them back)."""
        t = self.template
        arrays = {k: getattr(self, k) for k in self._ARRAYS if getattr(self, k) is not None}
        arrays |= {"template_" + k: getattr(t, k) for k in ("vertices", "faces", "joints", "weights")}
        arrays |= {"K": self.K, "dist": self.dist, "image_size": np.array(self.image_size)}
        if self.silhouettes is not None:
            arrays |= self.silhouettes.arrays()
        return arrays, {"format": _REFINE_INPUTS_FORMAT, "template_name": t.name, "template_phenotype": t.phenotype}

    def save(self, path: str | Path) -> None:
        """One compressed .npz (atomic: a partial file never takes the name)."""
        arrays, meta = self.arrays()
        with atomic_write(Path(path)) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def from_arrays(cls, data: dict[str, np.ndarray], meta: dict) -> "RefineInputs":
        """The RefineInputs whose ``arrays()`` these are."""
        template = Template(
            data["template_vertices"], data["template_faces"], data["template_joints"], data["template_weights"],
            name=meta.get("template_name", "template"), phenotype=meta.get("template_phenotype") or {},
        )  # fmt: skip
        sil = Silhouettes.from_arrays(data)
        return cls(
            template, data["K"], data["dist"], tuple(int(v) for v in data["image_size"]),
            silhouettes=sil, **{k: data.get(k) for k in cls._ARRAYS},
        )  # fmt: skip

    @classmethod
    def load(cls, path: str | Path) -> "RefineInputs":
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
        return cls.from_arrays(data, meta)
