"""A fast renderer of the posed template that reads as a person to a detector: clothing-like
colour regions from the skin weights, smooth Lambert shading under a random light, a
background (plain, gradient, texture or a real video plate), optional motion blur and sensor
noise. Pure numpy/OpenCV on top of core.render.raster: no bpy, ~20-30 ms a 720 px frame on one core
(scripts/bench/render.py).

Regions (``REGIONS``) come from each vertex's dominant capture joint, and the head from its
height above the neck: a take draws one colour per garment (top, trousers, shoes), a skin tone
and a hair colour; sleeves and trouser legs are long or short per take.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..core.model.body import Template
from ..core.model.skeleton import JOINT_INDEX
from ..core.render.raster import project, rasterize

REGIONS = ("skin", "hair", "top", "sleeve", "trousers", "shin", "shoes")
_JOINT_REGION = {
    "pelvis": "trousers", "spine": "top", "neck": "top",
    "l_shoulder": "top", "r_shoulder": "top", "l_elbow": "sleeve", "r_elbow": "sleeve",
    "l_wrist": "skin", "r_wrist": "skin", "l_hip": "trousers", "r_hip": "trousers",
    "l_knee": "shin", "r_knee": "shin", "l_ankle": "shoes", "r_ankle": "shoes",
}  # fmt: skip
BACKGROUNDS = ("plain", "gradient", "texture", "video")
SKIN_TONES = np.array([[0.98, 0.84, 0.72], [0.91, 0.73, 0.58], [0.78, 0.57, 0.42], [0.6, 0.42, 0.3], [0.4, 0.27, 0.2]])
HAIR = np.array([[0.08, 0.06, 0.05], [0.25, 0.16, 0.09], [0.55, 0.38, 0.2], [0.85, 0.75, 0.5], [0.5, 0.5, 0.5]])


def body_regions(template: Template) -> np.ndarray:
    """(V,) index into REGIONS of each rest vertex (body frame: x left, y up, z forward)."""
    names = list(JOINT_INDEX)
    dominant = np.asarray(template.weights).argmax(axis=1)
    region = np.array([REGIONS.index(_JOINT_REGION[names[j]]) for j in dominant])
    v = template.vertices
    neck = template.joints[JOINT_INDEX["neck"]]
    top = v[:, 1].max()
    head = (dominant == JOINT_INDEX["neck"]) & (v[:, 1] > neck[1] + 0.25 * (top - neck[1]))
    region[head] = REGIONS.index("skin")
    hair = head & ((v[:, 1] > neck[1] + 0.78 * (top - neck[1])) | (v[:, 2] < neck[2] - 0.02))
    region[hair] = REGIONS.index("hair")
    return region


@dataclass
class Appearance:
    """One take's look: ``colors`` (len(REGIONS), 3) RGB 0-1, ``light`` (3,) unit direction
    towards the light in the camera frame, ``ambient`` 0-1, ``background`` one of BACKGROUNDS
    with its ``background_seed``, ``blur`` 0-1 (share of the previous frame blended in), ``noise``
    (sensor noise std, 0-255 levels)."""

    colors: np.ndarray
    light: np.ndarray
    ambient: float = 0.35
    background: str = "plain"
    background_seed: int = 0
    blur: float = 0.0
    noise: float = 0.0
    extra: dict = field(default_factory=dict)


def random_appearance(rng: np.random.Generator, blur: bool = True, noise: bool = True) -> Appearance:
    """A random look: garment colours (HSV with moderate saturation), a skin tone and hair from
    palettes, long or short sleeves and trousers, a light from the front half-space above."""
    import cv2

    def garment(value_range=(0.15, 0.95)):
        hsv = np.array([[[rng.uniform(0, 180), rng.uniform(40, 200), 255 * rng.uniform(*value_range)]]], np.uint8)
        return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0] / 255.0

    skin = SKIN_TONES[rng.integers(len(SKIN_TONES))] * rng.uniform(0.92, 1.05)
    colors = {"skin": skin, "hair": HAIR[rng.integers(len(HAIR))], "top": garment(), "trousers": garment((0.1, 0.7)),
              "shoes": garment((0.05, 0.95))}  # fmt: skip
    colors["sleeve"] = colors["top"] if rng.random() < 0.6 else skin
    colors["shin"] = colors["trousers"] if rng.random() < 0.75 else skin
    light = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-1.0, 0.2), -1.0])
    return Appearance(
        colors=np.clip(np.array([colors[r] for r in REGIONS]), 0, 1),
        light=light / np.linalg.norm(light),
        ambient=float(rng.uniform(0.25, 0.5)),
        background=BACKGROUNDS[rng.integers(len(BACKGROUNDS))],
        background_seed=int(rng.integers(1 << 31)),
        blur=float(rng.uniform(0.0, 0.45)) if blur and rng.random() < 0.5 else 0.0,
        noise=float(rng.uniform(0.0, 6.0)) if noise else 0.0,
    )


@lru_cache(maxsize=1)
def video_plates() -> tuple[np.ndarray, ...]:
    """Real background plates (RGB uint8): the per-pixel median of each pose2sim demo view, which
    removes the moving performer (the standing bystander stays, as in real footage)."""
    import importlib.util
    from pathlib import Path

    from ..core.detect.video import iter_frames, probe

    spec = importlib.util.find_spec("Pose2Sim")
    if spec is None or not spec.submodule_search_locations:
        return ()
    videos = sorted((Path(list(spec.submodule_search_locations)[0]) / "Demo_SinglePerson" / "videos").glob("*.mp4"))
    plates = []
    for video in videos:
        n = probe(video).frame_count
        frames = [f for _, f in iter_frames(video, range(0, n, max(1, n // 25)))]
        plates.append(np.median(np.stack(frames), axis=0).astype(np.uint8))
    return tuple(plates)


def make_background(kind: str, size: tuple[int, int], seed: int) -> np.ndarray:
    """(H, W, 3) uint8 RGB background of ``kind`` (BACKGROUNDS) for ``size`` = (width, height)."""
    import cv2

    w, h = size
    rng = np.random.default_rng(seed)
    if kind == "video":
        plates = video_plates()
        if plates:
            plate = plates[rng.integers(len(plates))]
            ph, pw = plate.shape[:2]
            scale = max(w / pw, h / ph) * rng.uniform(1.0, 1.6)  # a random crop of the plate
            big = cv2.resize(plate, (int(np.ceil(pw * scale)), int(np.ceil(ph * scale))), interpolation=cv2.INTER_AREA)
            y0, x0 = rng.integers(big.shape[0] - h + 1), rng.integers(big.shape[1] - w + 1)
            return np.ascontiguousarray(big[y0 : y0 + h, x0 : x0 + w])
        kind = "texture"
    c0, c1 = rng.uniform(20, 235, 3), rng.uniform(20, 235, 3)
    if kind == "plain":
        return np.broadcast_to(c0.astype(np.uint8), (h, w, 3)).copy()
    if kind == "gradient":
        s = np.linspace(0.0, 1.0, h)[:, None, None] if rng.random() < 0.7 else np.linspace(0.0, 1.0, w)[None, :, None]
        return np.broadcast_to(c0 + s * (c1 - c0), (h, w, 3)).astype(np.uint8).copy()
    # texture: smooth noise blobs of two colours plus fine grain
    cells = rng.random((int(rng.integers(3, 12)), int(rng.integers(3, 12))))
    blend = cv2.resize(cells, (w, h), interpolation=cv2.INTER_CUBIC).clip(0, 1)[..., None]
    grain = rng.normal(0.0, 8.0, (h, w, 1))
    return np.clip(c0 + blend * (c1 - c0) + grain, 0, 255).astype(np.uint8)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals of a mesh."""
    v = vertices[faces]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    n = np.stack([np.bincount(faces.ravel(), np.repeat(fn[:, i], 3), len(vertices)) for i in range(3)], axis=1)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


class PersonRenderer:
    """Renders one take: ``template`` posed by LBS, seen by ``K`` (3, 3) at ``size`` = (width,
    height) px, with ``appearance``. ``render(vertices)`` takes camera-frame vertices (V, 3)
    and returns the RGB frame (H, W, 3) uint8 and the person's mask (H, W) bool (where the
    person is seen, props in front of them hidden); frames are rendered in order (motion blur
    blends the previous one). ``props``: still meshes [(vertices (n, 3) camera frame, faces
    (m, 3))] drawn in a flat light grey with the same light, occluding and occluded."""

    def __init__(self, template: Template, K: np.ndarray, size: tuple[int, int], appearance: Appearance,
                 seed: int = 0, props: list | None = None):  # fmt: skip
        self.faces = np.asarray(template.faces)
        self.props = props or []
        self.body_faces = len(self.faces)
        self.K, self.size, self.look = np.asarray(K, float), (int(size[0]), int(size[1])), appearance
        self.albedo = appearance.colors[body_regions(template)].astype(np.float32)  # (V, 3)
        self.background = make_background(appearance.background, self.size, appearance.background_seed)
        self.rng = np.random.default_rng(seed)
        self._previous: np.ndarray | None = None
        # sensor noise: one field drawn once, shifted at random each frame (drawing a fresh
        # field per frame would cost as much as the rest of the render)
        h, w = self.background.shape[:2]
        self._noise = (
            self.rng.normal(0.0, appearance.noise, (2 * h, 2 * w, 3)).astype(np.float32) if appearance.noise else None
        )

    def render(self, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        faces, n_body = self.faces, len(vertices)
        if self.props:
            vertices = np.concatenate([vertices] + [v for v, _ in self.props])
            offsets = np.cumsum([n_body] + [len(v) for v, _ in self.props])[:-1]
            faces = np.concatenate([faces] + [f + o for (_, f), o in zip(self.props, offsets, strict=True)])
        uv, z = project(vertices, self.K)
        raster = rasterize(uv, z, faces, self.size)
        covered = raster.mask
        mask = covered & (raster.face < self.body_faces) if self.props else covered
        image = self.background.copy()
        prop = covered & ~mask
        if prop.any():  # flat-shaded props: one grey, lit by the face normal
            tri = vertices[faces[raster.face[prop]]]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            n *= np.where(n[:, 2:] > 0, -1.0, 1.0)
            lambert = np.clip(n @ self.look.light, 0.0, 1.0)
            image[prop] = np.clip(190.0 * (0.45 + 0.55 * lambert), 0, 255).astype(np.uint8)[:, None]
        if mask.any():
            tri = faces[raster.face[mask]]  # (N, 3) the covering triangles' vertices
            bary = raster.bary[mask][..., None]  # (N, 3, 1)
            normals = vertex_normals(vertices[:n_body], self.faces).astype(np.float32)
            n = (normals[tri] * bary).sum(1)
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
            n *= np.where(n[:, 2:] > 0, -1.0, 1.0).astype(np.float32)  # two-sided: normals face the camera
            lambert = np.clip(n @ self.look.light.astype(np.float32), 0.0, 1.0)[:, None]
            albedo = (self.albedo[tri] * bary).sum(1)
            shade = 255.0 * albedo * (self.look.ambient + (1.0 - self.look.ambient) * lambert)
            image[mask] = np.clip(shade, 0, 255).astype(np.uint8)
        if self.look.blur or self.look.noise:
            out = image.astype(np.float32)
            if self.look.blur and self._previous is not None:
                out = (1.0 - self.look.blur) * out + self.look.blur * self._previous
            self._previous = out
            if self._noise is not None:
                y0, x0 = self.rng.integers(out.shape[0]), self.rng.integers(out.shape[1])
                out += self._noise[y0 : y0 + out.shape[0], x0 : x0 + out.shape[1]]
            image = np.clip(out, 0, 255).astype(np.uint8)
        return image, mask
