"""CaptureOptions: the one schema of every capture option.

Each option is declared once here (or in the option groups of fit.py and refine.py) with its
type, default, range and help. The command line (``capture`` flags), the batch jobs file (keys)
and the add-on (scene properties and preferences) are generated from it; ``FRONT_ENDS`` below
says how each front end reaches the few options it does not expose under their own key. The
resolved options are saved with every capture (``provenance``: motion.npz and take.json).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..detect.blazepose.models import DEFAULT_POSE_MODEL, POSE_MODELS
from ..fit.options import FitOptions
from ..model.body import PHENOTYPES
from ..optimize.extremities import HandsFeetOptions
from ..optimize.options import RefineOptions
from ..optimize.world import WorldOptions
from ..util import schema
from ..util.schema import OptionGroup, group, option

#: the solving stages in pipeline order: initial fit, HybridNet, robust optimization
STAGES = ("init", "hybrid", "refine")
#: Blender's default sensor width (mm), used with a focal length when no sensor is given
BLENDER_SENSOR_MM = 36.0


#: --smoothness's default: the temporal weights as chosen (core/optimize/refine.py, core/optimize/extremities.py)
DEFAULT_SMOOTHNESS = 0.5


def parse_stages(text: str | tuple | list) -> tuple[str, ...]:
    """'init,hybrid,refine' (or a sequence) -> the validated stage tuple, in pipeline order.
    The initial fit always runs; 'refine' without 'hybrid' refines the initial fit itself."""
    names = [n.strip() for n in (text.split(",") if isinstance(text, str) else text) if n.strip()]
    unknown = [n for n in names if n not in STAGES]
    if unknown:
        raise ValueError(f"unknown stage(s) {', '.join(unknown)}: choose from {', '.join(STAGES)}")
    if "init" not in names:
        raise ValueError("the stages must include 'init' (the initial fit every later stage starts from)")
    return tuple(n for n in STAGES if n in names)


@dataclass
class BodyOptions(OptionGroup):
    """anny's phenotype sliders for the default body (each 0-1; 0.5 is anny's average adult), and
    whether capture fits them to the performer (``keep_shape`` False, the default)."""

    gender: float = option(0.5, help="anny's gender slider (0 female - 1 male)", min=0.0, max=1.0)
    age: float = option(0.5, help="anny's age slider", min=0.0, max=1.0)
    muscle: float = option(0.5, help="anny's muscle slider", min=0.0, max=1.0)
    weight: float = option(0.5, help="anny's weight slider", min=0.0, max=1.0)
    height: float = option(0.5, help="anny's height slider (0 short - 1 tall)", min=0.0, max=1.0)
    proportions: float = option(0.5, help="anny's proportions slider", min=0.0, max=1.0)
    keep_shape: bool = option(
        False,
        help="use the sliders as they are; otherwise they start the fit of the performer's proportions "
        "to the clip before the robust optimization (core/fit/shape.py)",
        flag="--keep-shape",
        aliases=("keep_shape",),
    )

    def phenotype(self) -> dict[str, float]:
        """The sliders as anny_template's keyword arguments."""
        return {name: getattr(self, name) for name in PHENOTYPES}


@dataclass
class CameraOptions(OptionGroup):
    """The capture camera: at most one of ``fov_deg``, ``focal_mm`` (with ``sensor_mm``) or
    ``intrinsics``; none -> the calibrated camera where there is one (the demo), else a phone's
    60 degrees across the longer side (camera.DEFAULT_LONG_SIDE_FOV_DEG)."""

    fov_deg: float | None = option(
        None,
        help="horizontal field of view of the image width, degrees",
        min=1.0,
        max=179.0,
        flag="--fov",
        metavar="DEG",
        aliases=("fov",),
        panel_default=60.0,
    )
    focal_mm: float | None = option(
        None,
        help="lens focal length in mm (Blender's convention, with sensor_mm)",
        min=0.1,
        max=10000.0,
        metavar="F",
        panel_default=26.0,
    )
    sensor_mm: float | None = option(
        None,
        help="sensor width in mm across the longer image side (Blender's AUTO fit), with focal_mm; "
        "none: Blender's 36 mm",
        min=0.1,
        max=1000.0,
        metavar="S",
        panel_default=BLENDER_SENSOR_MM,
    )
    intrinsics: str | None = option(None, help="calibrated intrinsics in pixels, 'FX,FY,CX,CY'", metavar="FX,FY,CX,CY")

    def __post_init__(self):
        super().__post_init__()
        given = [name for name in ("fov_deg", "focal_mm", "intrinsics") if getattr(self, name) is not None]
        if self.sensor_mm is not None and self.focal_mm is None:
            raise ValueError("sensor_mm goes with focal_mm (the sensor alone says nothing of the lens)")
        if len(given) > 1:
            raise ValueError(
                f"give at most one of fov, focal_mm (with sensor_mm) and intrinsics; got {', '.join(given)}"
            )


@dataclass
class HybridNetOptions(OptionGroup):
    """Where HybridNet runs and with which weights."""

    weights: str | None = option(
        None, help="HybridNet weights (.pt from `train`); empty: the shipped model", metavar="PT"
    )
    device: str = option("cpu", help="where HybridNet runs", choices=("cpu", "cuda"))


#: the FBX presets, name -> (label, axes and scale); blender/export.py holds each one's exporter settings
FBX_PRESETS = {"unity": ("Unity", "Y up, -Z forward, metres"), "unreal": ("Unreal", "Z up, X forward, centimetres")}
DEFAULT_FBX_PRESET = "unity"


@dataclass
class ExportOptions(OptionGroup):
    """Files a headless capture writes besides motion.npz and the overlay."""

    fbx_preset: str = option(DEFAULT_FBX_PRESET, help="axes and scale of capture.fbx", choices=tuple(FBX_PRESETS))
    blender: bool = option(True, help="write the Blender scene, check renders and FBX/glTF/BVH exports")
    target: str | None = option(
        None,
        help="bake onto an armature of a .blend (the animator's character) instead of our own: "
        "SCENE.blend:ARMATURE; capture.blend is that scene with the new action",
        metavar="BLEND:ARMATURE",
    )
    bone_map: str = option(
        "auto",
        help="which bones of the target armature the capture drives: auto (recognised by their names), "
        "rigify (its FK controls), mixamo, ue5, ours, or a MAP.json (rigging/bone_map.py)",
        flag="--map",
        metavar="MAP",
    )


#: what each --quality preset sets, where the option itself is not given (the panel's Quality)
QUALITY_PRESETS = {
    "fast": {"pose_model": "lite", "silhouettes": False, "hands_feet": False, "hands": False, "detect_max_side": 960},
    "balanced": {
        "pose_model": DEFAULT_POSE_MODEL,
        "silhouettes": True,
        "hands_feet": True,
        "hands": False,
        "detect_max_side": 0,
    },
    "best": {"pose_model": "full", "silhouettes": True, "hands_feet": True, "hands": True, "detect_max_side": 0},
}


def quality_summary(preset: str) -> str:
    """What a quality preset sets, in short words (the option's help; the panel lists them)."""
    values = QUALITY_PRESETS[preset]
    parts = [
        f"BlazePose {values['pose_model'].title()}",
        "silhouettes" if values["silhouettes"] else "no silhouettes",
        "wrists, ankles solved" if values["hands_feet"] else "wrists, ankles at rest",
        "finger curls" if values["hands"] else "no fingers",
    ]
    if values["detect_max_side"]:
        parts.append(f"{values['detect_max_side']} px frames")
    return "; ".join(parts)


@dataclass
class CaptureOptions(OptionGroup):
    """Everything ``capture`` needs besides the video: the input, the template, the camera, the
    stages, and each stage's settings (module docstring)."""

    quality: str = option(
        "balanced",
        help="a preset of the detector and the stages, each overridden by its own option where given: "
        + " | ".join(f"{k}: {quality_summary(k)}" for k in QUALITY_PRESETS),
        choices=tuple(QUALITY_PRESETS),
    )
    template: str = option("anny", help="'anny' (the default body), a rig/template .npz or a scan file")
    template_height: float = option(
        0.0,
        help="metres: a scan template (or the panel's selected mesh) modelled in any units is scaled to stand this "
        "tall before it is rigged (0: its units, m, cm or mm, are found from its size)",
        min=0.0,
        max=3.5,
    )
    frames: str | None = option(None, help="frame range, Python slice style 'A:B' (B exclusive)", metavar="A:B")
    keypoints_dir: str | None = option(
        None,
        help="an OpenPose BODY_25 JSON folder to use instead of BlazePose",
        flag="--keypoints",
        metavar="OPENPOSE_DIR",
        aliases=("keypoints",),
    )
    person: str = option(
        "largest",
        help="who to follow: largest (the largest box over the first second), center, N (the N-th from the left, "
        "1-based) or X,Y (the person nearest that pixel in the first frame they appear)",
        metavar="WHO",
    )
    fix_label_flips: bool = option(
        True, help="undo the detector's left/right label swaps (of the whole body, or of the arms or legs alone)"
    )
    confidence: str = option(
        "calibrated",
        help="keypoint confidence C: 'calibrated' (P(keypoint right) from the detector's cues, "
        "core/detect/confidence.py) "
        "or 'visibility' (BlazePose's score); an OpenPose folder keeps its own scores",
        choices=("calibrated", "visibility"),
        advanced=True,
    )
    stages: tuple[str, ...] = option(
        STAGES,
        help="stages to run: init (initial fit, always), hybrid (HybridNet), refine (robust optimization)",
        choices=STAGES,
        metavar="LIST",
    )
    silhouettes: bool = option(
        True, help="use E_S: person masks from BlazePose (or background subtraction for a keypoint folder)"
    )
    feet_on_ground: bool = option(
        True,
        help="feet on the ground (BlazePose only): foot contacts, the ground plane, E_C and flat soles in contact",
    )
    smoothness: float = option(
        DEFAULT_SMOOTHNESS,
        help="how smooth the motion is, 0-1: scales the temporal weights (E_T's lambda_t, the wrists' and ankles' "
        "smoothness) by 100^(2S-1): 0.5 keeps them, 0 divides by 100 (each frame nearly on its own), 1 multiplies "
        "by 100 (heavily smoothed)",
        min=0.0,
        max=1.0,
    )
    hands_feet: bool = option(
        True,
        help="turn the wrists and ankles to BlazePose's hand and foot landmarks (BlazePose only; "
        "core/optimize/extremities.py)",
    )
    pose_model: str = option(
        DEFAULT_POSE_MODEL,
        help="the BlazePose landmark model: lite (the fastest), full, or heavy (2.3x full's detection time; the "
        "best 2D on upright moves, but it mirrors the body through cartwheels and rolls: docs/benchmarks.md)",
        choices=POSE_MODELS,
    )
    track_turns: bool = option(
        True,
        help="keep a tumbling body (flips, cartwheels, rolls): BlazePose's tracking ROI turned on at the body's "
        "spin, tried turned by 90 and 180 degrees where it loses the body, and a lost body searched for again in "
        "crops turned in quarter turns (off: mediapipe's own tracking graph)",
    )
    hands: bool = option(
        False,
        help="fingers: the hand landmarker on the subject's hands, finger curls baked onto rigs with finger "
        "bones (Rigify, Mixamo, UE); a second detector on every frame, so off by default (docs/benchmarks.md)",
    )
    detect_workers: int = option(
        0,
        help="processes for the detection pass over overlapping chunks, each on its share of the cores' threads: "
        "0 = one per core (up to 4) for clips of 300 frames or more, 1 = one stream (core/detect/detection.py)",
        min=0,
        max=32,
        advanced=True,
    )
    detect_max_side: int = option(
        0,
        help="shrink the frames to this many px on their longer side before BlazePose's tracker sees them (0 = as "
        "decoded): faster detection of 4K video for some 2D accuracy (docs/benchmarks.md)",
        min=0,
        max=16384,
        advanced=True,
    )
    body: BodyOptions = group(BodyOptions, help="the default body's shape (anny's phenotype sliders)", prefix="body_")
    camera: CameraOptions = group(CameraOptions, help="the capture camera")
    hybridnet: HybridNetOptions = group(HybridNetOptions, help="HybridNet")
    fit: FitOptions = group(FitOptions, help="the initial monocular fit (solver settings)", prefix="fit_")
    optimization: RefineOptions = group(RefineOptions, help="the robust optimization: energy weights and solver")
    world: WorldOptions = group(WorldOptions, help="the world: gravity, support levels and flight")
    extremities: HandsFeetOptions = group(
        HandsFeetOptions, help="the wrist and ankle solve (hands_feet)", prefix="hands_feet_"
    )
    export: ExportOptions = group(ExportOptions, help="headless outputs")

    def __post_init__(self):
        super().__post_init__()
        self.stages = parse_stages(self.stages)
        from ..detect.people import parse_person

        parse_person(self.person)  # a clear error now, not after the scan

    @classmethod
    def from_dict(cls, data: dict[str, Any], base: CaptureOptions | None = None) -> CaptureOptions:
        """Options from flat keys or nested groups over ``base`` (default: the defaults); an
        unknown key is an error naming it and listing the allowed ones (schema.from_dict). A
        ``quality`` given sets its preset's options (QUALITY_PRESETS) that ``data`` does not give."""
        if "quality" in data and data["quality"] in QUALITY_PRESETS:
            data = {**QUALITY_PRESETS[data["quality"]], **data}
        return schema.from_dict(cls, data, base)

    def to_dict(self) -> dict[str, Any]:
        """The resolved options as nested plain data (what motion.npz and take.json keep)."""
        return schema.to_dict(self)


def smoothness_factor(smoothness: float) -> float:
    """The factor ``--smoothness`` S (0-1) puts on the temporal weights: 100^(2S - 1) (1 at the
    default 0.5, 1/100 at 0, 100 at 1)."""
    if not 0.0 <= smoothness <= 1.0:
        raise ValueError(f"smoothness must be within 0-1, got {smoothness}")
    return 100.0 ** (2.0 * smoothness - 1.0)


def solver_options(options: CaptureOptions) -> tuple[RefineOptions, HandsFeetOptions]:
    """The optimization's and the wrist/ankle solve's options with ``options.smoothness``
    applied: lambda_t times smoothness_factor, the wrists' and ankles' frame-to-frame sigma
    divided by its square root (a weight is 1/sigma²)."""
    factor = smoothness_factor(options.smoothness)
    return (
        replace(options.optimization, lambda_t=options.optimization.lambda_t * factor),
        replace(options.extremities, sigma_step=options.extremities.sigma_step / factor**0.5),
    )


def option_leaves() -> list[schema.Leaf]:
    """Every capture option (schema.Leaf), in declaration order."""
    return schema.leaves(CaptureOptions)


#: How each front end reaches the options it does not expose as a control of the option's own
#: key, and why an option is not reachable from one at all. The schema test walks every option
#: against this table.
FRONT_ENDS: dict[str, dict[str, str]] = {
    "cli": {},
    "batch": {},
    "panel": {
        "template": "template_source with template_file, or template_object (a mesh rigged inside the job)",
        "frames": "frame_start / frame_end",
        "stages": "use_hybrid / use_refine",
        "fov_deg": "camera_mode FOV with the fov_deg value",
        "focal_mm": "camera_mode LENS with the focal_mm value",
        "sensor_mm": "camera_mode LENS with the sensor_mm value",
        "intrinsics": "camera_mode INTRINSICS with the intrinsics value",
        "weights": "the add-on preferences (a machine setting)",
        "device": "the add-on preferences (a machine setting)",
    },
}
#: Options a front end cannot set, with the reason.
UNREACHABLE: dict[str, dict[str, str]] = {
    "panel": {
        "blender": "the panel bakes into the open scene; its Export button writes the files",
        "target": "the panel bakes onto its Target Armature field, an armature of the open scene",
    },
}


def file_sha256(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def provenance(options: CaptureOptions, video: str | Path | None = None, demo: bool = False) -> dict[str, Any]:
    """What made a capture: the resolved options, the package version, the HybridNet weights
    file and its SHA-256, and the input video (``demo``: the built-in calibrated demo clip)."""
    from ..._version import __version__
    from ..hybridnet.network import SHIPPED_WEIGHTS

    weights = Path(options.hybridnet.weights or SHIPPED_WEIGHTS)
    return {
        "options": options.to_dict(),
        "version": __version__,
        "hybridnet_weights": str(weights.resolve()) if options.hybridnet.weights else "shipped",
        "hybridnet_weights_sha256": file_sha256(weights) if weights.is_file() else None,
        "video": str(Path(video).resolve()) if video is not None else None,
        "demo": bool(demo),
    }


def load_provenance(path: str | Path) -> dict[str, Any]:
    """The provenance saved with a capture: ``path`` is its motion.npz, its take.json, or a folder
    holding either (ValueError where none is saved)."""
    import numpy as np

    path = Path(path)
    if path.is_dir():
        path = next((path / n for n in ("motion.npz", "take.json") if (path / n).is_file()), path / "motion.npz")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file (give a capture's motion.npz or take.json)")
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as data:
            if "options" not in data:
                raise ValueError(f"{path} has no saved options (captured before they were recorded)")
            return json.loads(str(data["options"]))
    try:
        record = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a motion.npz or take.json ({exc})") from None
    if not isinstance(record, dict) or not isinstance(record.get("options"), dict):
        raise ValueError(f"{path} has no saved options")
    return record["options"]


def options_markdown() -> str:
    """docs/options.md: every capture option, group by group, as the schema declares it (its
    key in batch jobs and motion.npz, its CLI flag, default, range or choices, and help)."""
    titles = {name: g["help"] for name, g in schema.groups(CaptureOptions).items()}
    out = [
        "# Capture options",
        "",
        "Generated from the options schema (`challencap_blender/core/pipeline/options.py`) by",
        "`.venv/bin/python -m scripts.options_doc`; a test fails when this page is stale. Every option",
        "is a CLI flag of `capture`, a key of a batch job (`jobs.toml`) and, unless noted in",
        "[panel.md](panel.md), a property of the Blender panel; the resolved options are saved in every",
        "capture's `motion.npz` (`options`).",
    ]
    group = None
    for leaf in option_leaves():
        if leaf.group != group:
            group = leaf.group
            out += [
                "",
                f"## {titles[group].capitalize() if group else 'General'}" + (f" (`{group}`)" if group else ""),
                "",
            ]
            out += ["| key | flag | default | values | what it does |", "|---|---|---|---|---|"]
        lo, hi, choices = leaf.meta["min"], leaf.meta["max"], leaf.meta["choices"]
        values = ", ".join(map(str, choices)) if choices else leaf.kind
        if lo is not None or hi is not None:
            values += f" in [{'' if lo is None else lo}, {'' if hi is None else hi}]"
        help_text = leaf.help.replace("|", "\\|") + (" (advanced)" if leaf.meta["advanced"] else "")
        out.append(f"| `{leaf.key}` | `{leaf.flag}` | `{leaf.shown_default}` | {values} | {help_text} |")
    return "\n".join(out) + "\n"
