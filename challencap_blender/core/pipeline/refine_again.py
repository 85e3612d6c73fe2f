"""Refine Again: the robust optimization run once more on a capture folder's saved detections,
with other optimization options."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..detect.video import probe
from ..fit.options import FitResult
from ..io.detections import REFINE_INPUTS, RefineInputs
from ..io.motion import Motion
from ..io.pins import PINS_FILE, load_pins, pin_arrays
from ..optimize.world import world_warnings
from ..util.progress import CancelFn, ProgressFn
from .capture import CaptureResult
from .options import STAGES, CaptureOptions, parse_stages, provenance
from .stages import finish_stages
from .trust import frame_trust

#: the options Refine Again may change: the optimization's and the wrist/ankle solve's weights,
#: the smoothness, which terms run, and the outputs; anything else needs a new detection pass,
#: fit or HybridNet (a new capture)
REFINE_AGAIN_GROUPS = ("optimization", "extremities", "export")


REFINE_AGAIN_KEYS = ("smoothness", "silhouettes", "feet_on_ground", "hands_feet")


def refine_again(
    folder: str | Path,
    overrides: dict | None = None,
    progress: ProgressFn | None = None,
    cancel: CancelFn | None = None,
    pins: dict | None = None,
) -> CaptureResult:
    """Run a capture's robust optimization again, alone, from what its folder saved (motion.npz
    and detections.npz: no detection, no fit, no HybridNet), with ``overrides`` (option keys as
    CaptureOptions.from_dict takes them) over the capture's own options. Only the optimization's
    weights, the smoothness, silhouettes / feet on ground / hands and feet and the outputs may
    change (REFINE_AGAIN_*); ValueError names any other. ``pins`` ({video frame: (quats (15, 4),
    root_t (3,))}, core/io/pins.py; default: the folder's own pins.json, if any) are held by E_pin,
    and the motion records their frames (``pinned_frames``). Returns the new CaptureResult (its
    motion keeps every earlier stage's keys, with the new options recorded); write it with
    write_outputs."""
    from dataclasses import replace as dc_replace

    from ..util import schema

    folder = Path(folder)
    inputs = RefineInputs.load(folder / REFINE_INPUTS)
    motion = Motion.load(folder / "motion.npz")
    if pins is None and (folder / PINS_FILE).is_file():
        pins = load_pins(folder / PINS_FILE)  # pins survive every later Refine Again
    if pins:
        seen = inputs.observations
        inputs = dc_replace(inputs, observations=dc_replace(seen, pins=pin_arrays(pins, motion.frame_indices)))
    record = json.loads(str(motion.extras["options"]))
    base = CaptureOptions.from_dict(record["options"])
    options = CaptureOptions.from_dict(dict(overrides or {}), base)
    allowed = set(REFINE_AGAIN_KEYS) | {leaf.key for leaf in option_leaves_of(REFINE_AGAIN_GROUPS)}
    before, after = schema.flatten(base), schema.flatten(options)
    before["stages"], after["stages"] = (tuple(x for x in d["stages"] if x != "refine") for d in (before, after))
    changed = sorted(k for k in after if k not in allowed and not _same_option(after[k], before[k]))
    if changed:
        raise ValueError(
            f"Refine Again reruns only the robust optimization; {', '.join(changed)} "
            "needs a new capture (detection, fit or HybridNet)"
        )
    options.stages = parse_stages(tuple(sorted(set(options.stages) | {"refine"}, key=STAGES.index)))
    if pins and "pin" not in options.optimization.terms:  # a capture saved before E_pin existed
        options.optimization.terms = (*options.optimization.terms, "pin")
    video = Path(str(motion.extras.get("source_video", "")))
    if not video.is_file():
        raise FileNotFoundError(f"the capture's video {video} is gone: Refine Again redraws its overlay from it")
    info = probe(video)
    idx = np.asarray(motion.frame_indices)
    step = int(idx[1] - idx[0]) if len(idx) > 1 else 1
    frames = range(int(idx[0]), int(idx[-1]) + 1, step)
    timings: dict[str, float] = {}
    quats, root_t, refinement, finished = finish_stages(
        inputs, options, progress, cancel, resolve_ends=True, timings=timings,
        evidence=motion.extras.get("hands_feet_evidence"),
    )  # fmt: skip
    extras = {
        k: v
        for k, v in motion.extras.items()
        if k not in ("refine_energies", "hands_feet_evidence", "landmarks3d_cam", "contacts", "ground_plane")
        and k not in WORLD_ARRAYS
    }
    new_record = provenance(options, record.get("video"), demo=bool(record.get("demo")))
    extras |= finished | {"options": np.array(json.dumps(new_record)), "stages": np.array(",".join(options.stages))}
    extras["pinned_frames"] = np.array(sorted(pins or ()), dtype=int)
    new_motion = dc_replace(motion, quats=quats, root_t=root_t, extras=extras)
    new_motion.extras["trust"] = frame_trust(new_motion)
    camera = inputs.camera
    fit = FitResult(*motion.skeleton.quats_to_angles(motion.extras["quats_init"]), motion.extras["root_t_init"],
                    np.asarray(motion.extras.get("fit_cost", np.zeros(len(motion)))),
                    np.asarray(motion.extras.get("fitted", np.ones(len(motion), bool))))  # fmt: skip
    return CaptureResult(
        new_motion, inputs.template, camera, info, frames, fit, timings, inputs.observations.silhouettes, refinement,
        inputs.observations.world, new_record, inputs, world_warnings(finished),
    )  # fmt: skip


#: motion.npz's world arrays (core/optimize/world.World.arrays): made again by every solve
WORLD_ARRAYS = ("gravity", "gravity_cues", "gravity_residuals", "flight_phases", "flight_scale", "support_levels",
                "support_level_of", "support_footprints")  # fmt: skip


def _same_option(a, b) -> bool:
    """Equal option values, floats to single precision (the panel stores float32)."""
    if isinstance(a, float) and isinstance(b, float):
        return abs(a - b) <= 1e-6 * max(1.0, abs(a), abs(b))
    return a == b


def option_leaves_of(groups: tuple[str, ...]) -> list:
    """The schema's option leaves of these top-level groups."""
    from .options import option_leaves

    return [leaf for leaf in option_leaves() if leaf.group in groups]
