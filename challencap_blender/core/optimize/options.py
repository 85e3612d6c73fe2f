"""The robust optimization's options (one option group of the capture's schema): the energy
weights and units, the solver's iterations and windows."""

from __future__ import annotations

from dataclasses import dataclass

from ..util.schema import OptionGroup, option

TERMS = ("3d", "2d", "temporal", "silhouette", "world", "contact", "flight", "pin")


@dataclass
class RefineOptions(OptionGroup):
    """Weights, units and solver settings of the robust optimization (see the module docstring)."""

    lambda_2d: float = option(1.0, help="weight of E_2D, the reprojection onto the keypoints", min=0.0)
    lambda_t: float = option(20.0, help="weight of E_T, the temporal smoothness", min=0.0)
    lambda_s: float = option(0.3, help="weight of E_S, the silhouette term", min=0.0)
    min_confidence: float = option(
        0.8,
        help="keypoints below this confidence are left to E_3D (the paper's thred)",
        min=0.0,
        max=1.0,
        advanced=True,
    )
    sigma_angle: float = option(0.2, help="radians: unit of the E_3D and E_T angle residuals", min=1e-9, advanced=True)
    sigma_translation: float = option(0.05, help="metres: unit of E_T's translation residuals", min=1e-9, advanced=True)
    sigma_2d: float = option(
        0.005, help="share of the person's 2D height: unit of E_2D and E_S", min=1e-9, advanced=True
    )
    translation_iterations: int = option(
        6, help="LM iterations of stage 1: the translation of all frames", min=0, advanced=True
    )
    pose_iterations: int = option(12, help="LM iterations of stage 2: the whole pose", min=0, advanced=True)
    silhouette_rounds: int = option(
        2, help="boundary re-selections per stage (LM iterations split among them)", min=1, advanced=True
    )
    boundary_vertices: int = option(64, help="model boundary vertices per frame (E_S)", min=1, advanced=True)
    contour_points: int = option(48, help="mask contour samples per frame (E_S)", min=1, advanced=True)
    surface_vertices: int = option(800, help="template vertices the boundary is chosen from", min=1, advanced=True)
    silhouette_stride: int = option(
        2, help="E_S on every k-th frame (E_T carries it to the others)", min=1, advanced=True
    )
    silhouette_cutoff: float = option(
        0.15, help="share of 2D height: farther silhouette residuals are ignored", min=0.0, advanced=True
    )
    lambda_w: float = option(
        3.0,
        help="weight of E_W: the bones' directions towards BlazePose's world landmarks (0: off)",
        min=0.0,
    )
    sigma_w: float = option(
        0.2, help="unit of E_W: the chord between unit bone directions (about radians)", min=1e-9, advanced=True
    )
    world_outlier: float = option(
        0.5,
        help="E_W's robust scale: bones whose direction is off by more than this chord count less (Cauchy)",
        min=1e-9,
        advanced=True,
    )
    lambda_c: float = option(
        10.0, help="weight of E_C's stillness: the ankles of feet in contact stay put (0: off)", min=0.0
    )
    lambda_g: float = option(
        0.3,
        help="weight of E_C's ground: the ankles of feet in contact at their rest height over the ground plane",
        min=0.0,
    )
    contact_gate: float = option(
        0.5,
        help="E_C weighs a foot by (p - gate) / (1 - gate), clipped to [0, 1], p its heel's contact probability",
        min=0.0,
        max=0.99,
        advanced=True,
    )
    sigma_contact: float = option(
        0.01, help="metres: unit of E_C's slide (per frame) and height residuals", min=1e-9, advanced=True
    )
    lambda_flight: float = option(
        0.0,
        help="weight of E_G: in flight (no foot or hand in contact) the centre of mass falls at 9.81 m/s² (0: off, "
        "the best on the training takes, scripts/bench/world.py --tune: the flights' depth and scale are too far "
        "off for metric g to help yet)",
        min=0.0,
    )
    sigma_flight: float = option(0.02, help="metres: unit of E_G's centre-of-mass residuals", min=1e-9, advanced=True)
    lambda_pin: float = option(
        100.0,
        help="weight of E_pin: on the frames an animator pinned (--pins), the joints stay at the pinned pose's "
        "(strong: the animator's word wins over the keypoints and the feet's contacts)",
        min=0.0,
    )
    sigma_pin: float = option(0.01, help="metres: unit of E_pin's joint residuals", min=1e-9, advanced=True)
    pin_reach: float = option(
        0.0,
        help="seconds either side of a pin over which its correction of HybridNet's pose fades out (E_3D's "
        "target and the start follow it there); 0: the pinned frames alone, their neighbours follow through E_T "
        "(the best on the held-out takes: scripts/bench/pins.py)",
        min=0.0,
        advanced=True,
    )
    pin_bridge: float = option(
        1.0,
        help="seconds: between two pins at most this far apart, their corrections of HybridNet's pose are "
        "interpolated (the animator's keys as a layer over the capture: E_3D's target and the start follow it); "
        "0: no interpolation (pins spaced over a bad stretch: -44.8 % against -38.5 % without, scripts/bench/pins.py)",
        min=0.0,
        advanced=True,
    )
    keypoint_model: str = option(
        "landmarks",
        help="what E_2D (and the initial fit) project: 'landmarks' (mediapipe's own landmark definitions on "
        "the template's surface, core/model/landmarks.py; anny bodies only) or 'joints' (the template's joint centres)",
        choices=("landmarks", "joints"),
        advanced=True,
    )
    terms: tuple[str, ...] = option(
        TERMS, help="energy terms used (switch terms off for ablations)", choices=TERMS, advanced=True
    )
    window_frames: int = option(
        1000,
        help="longer takes are solved in overlapping windows of this many frames, cross-faded where they "
        "overlap (bounds memory on hour-long takes; 0: every frame in one solve)",
        min=0,
        advanced=True,
    )
    window_overlap: int = option(
        60, help="frames neighbouring windows share (their middle half is cross-faded)", min=4, advanced=True
    )
