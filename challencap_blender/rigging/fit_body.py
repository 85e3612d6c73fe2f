"""Fit the anny body to a scan: scale, heading, rotation, translation, phenotype and pose.

Energy: a robust (Geman-McClure) two-way point-to-point distance - scan points to their nearest
body vertex and body vertices to their nearest scan point - plus a weak pose prior. The nearest
neighbours come from scipy KD-trees and are refreshed every few steps (ICP); torch (through
anny's differentiable forward pass) gives the gradients; Adam steps. Coarse to fine:
  1. rigid + scale only, from 4 headings x {A-pose, T-pose} (the rest shape is fixed, so cheap);
  2. + phenotype sliders and the pose of 11 bones, on a few thousand points;
  3. + anny's 254 local-change (per-region shape) parameters, lightly regularized, on more
     points with a tighter robust scale.
All in anny's frame (Z up, facing -Y, metres); scan.to_anny maps the scan's axes there.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..core.model.body import ANNY_JOINT_BONES, PHENOTYPES, anny_capture_weights, anny_model, capture_joints_from_bones
from ..core.model.skeleton import JOINT_NAMES

#: the anny bone whose skinning transform a capture joint's region follows
JOINT_DRIVER_BONES = {"pelvis": "root", "spine": "spine02", "neck": "neck01", **ANNY_JOINT_BONES}

POSE_BONES = (
    "spine03",
    "spine01",
    "neck01",
    "upperarm01.L",
    "upperarm01.R",
    "lowerarm01.L",
    "lowerarm01.R",
    "upperleg01.L",
    "upperleg01.R",
    "lowerleg01.L",
    "lowerleg01.R",
)
#: scan points the body is fitted to, at most (a random sample of denser scans): the nearest scan
#: point to a body vertex still away from the surface costs a KD-tree search through every point
#: in that gap, seconds per refresh on millions of points; 100k points lie ~4 mm apart on a
#: person, far finer than the fit's robust scales
FIT_POINTS = 100_000
#: anny 'local-ref' rotation vectors that raise the A-pose arms to a T-pose
T_POSE = {"upperarm01.L": (0.0, -0.78, 0.0), "upperarm01.R": (0.0, 0.78, 0.0)}


@dataclass
class BodyFitOptions:
    """Steps, sample counts and robust scales of fitting anny to a scan (fit_anny)."""

    stage1_steps: int = 40
    stage2_steps: int = 120
    stage3_steps: int = 60
    refresh_every: int = 4
    points_coarse: int = 3000
    points_fine: int = 10000
    body_points: int = 3000
    sigma_coarse: float = 0.05  # m, robust scale of stages 1-2
    sigma_fine: float = 0.02  # m, stage 3
    pose_prior: float = 1e-3
    local_changes: bool = True  # also fit anny's per-region shape parameters (stage 3)
    local_prior: float = 1e-3  # L2 pull of the local changes towards 0
    seed: int = 0


@dataclass
class FittedBody:
    """The fitted anny body in anny's frame: posed vertices (Vb, 3), faces, capture joints
    (15, 3) of the posed body, capture weights (Vb, 15), parameters and the fit report."""

    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    weights: np.ndarray
    scale: float
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)
    phenotype: dict[str, float]
    pose: dict[str, list[float]]
    joint_transforms: np.ndarray = None  # (15, 4, 4) canonical anny frame: rest A-pose -> fitted pose
    rest_joints: np.ndarray = None  # (15, 3) canonical anny frame (unscaled), zero pose
    report: dict = field(default_factory=dict)


def _rotvec_to_matrix(rv):
    import torch

    theta = torch.linalg.norm(rv, dim=-1, keepdim=True).clamp_min(1e-12)
    k = rv / theta
    K = torch.zeros(rv.shape[:-1] + (3, 3), dtype=rv.dtype)
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K = K - K.transpose(-1, -2)
    eye = torch.eye(3, dtype=rv.dtype).expand_as(K)
    s, c = torch.sin(theta)[..., None], torch.cos(theta)[..., None]
    return eye + s * K + (1 - c) * (K @ K)


def _pose_dict(model, rotvecs):
    import torch

    out = {}
    for i, bone in enumerate(POSE_BONES):
        M = torch.eye(4, dtype=model.dtype)[None].repeat(1, 1, 1)
        M = torch.cat(
            [torch.cat([_rotvec_to_matrix(rotvecs[i])[None], torch.zeros(1, 3, 1, dtype=model.dtype)], 2), M[:, 3:]], 1
        )
        out[bone] = M
    return out


def _posed_heads(out) -> np.ndarray:
    """(B, 3) posed bone heads: each rest head moved by its own bone's skinning transform."""
    import torch

    rest_inv = torch.linalg.inv(out["rest_bone_poses"][0])
    moved = out["bone_poses"][0] @ rest_inv
    heads = out["rest_bone_heads"][0]
    return (moved[:, :3, :3] @ heads[:, :, None])[..., 0] + moved[:, :3, 3]


class _Correspondences:
    """Nearest-neighbour pairs between the scan and the current body, refreshed now and then."""

    def __init__(self, points: np.ndarray, rng: np.random.Generator):
        self.points = points
        self.tree = cKDTree(points)
        self.rng = rng
        self.sample = self.nn_body = self.body_idx = self.nn_scan = None

    def refresh(self, body_vertices: np.ndarray, n_scan: int, n_body: int) -> None:
        """Pair a sample of scan points with their nearest body vertices, and a sample of body
        vertices with their nearest scan points."""
        pts = self.points
        self.sample = pts if len(pts) <= n_scan else pts[self.rng.choice(len(pts), n_scan, replace=False)]
        self.nn_body = cKDTree(body_vertices).query(self.sample)[1]
        self.body_idx = self.rng.choice(len(body_vertices), min(n_body, len(body_vertices)), replace=False)
        self.nn_scan = self.tree.query(body_vertices[self.body_idx])[1]

    def loss(self, body, sigma: float):
        """Robust two-way distance of the (torch) body vertices to the scan."""
        import torch

        d_sb = ((torch.from_numpy(self.sample) - body[self.nn_body]) ** 2).sum(-1)
        d_bs = ((body[self.body_idx] - torch.from_numpy(self.points[self.nn_scan])) ** 2).sum(-1)
        return _gm(d_sb, sigma).mean() + _gm(d_bs, sigma).mean()


def _gm(d2, sigma):
    return d2 / (d2 + sigma**2)


def fit_sample(points: np.ndarray, limit: int, seed: int = 0) -> np.ndarray:
    """The scan points (N, 3) the body is fitted to: all of them up to ``limit``, else a random
    sample of ``limit`` in their original order (a photogrammetry scan: as good, and fast)."""
    if len(points) <= limit:
        return points
    keep = np.random.default_rng(seed).choice(len(points), limit, replace=False)
    return points[np.sort(keep)]


def fit_anny(points: np.ndarray, options: BodyFitOptions | None = None, progress=None) -> FittedBody:
    """Fit anny to scan points (N, 3) given in anny's frame (Z up), metres."""
    import torch

    opts = options or BodyFitOptions()
    started = time.perf_counter()
    rng = np.random.default_rng(opts.seed)
    model = anny_model(local_changes=opts.local_changes)
    dtype = model.dtype
    n_local = len(model.local_change_labels)
    scan = _Correspondences(fit_sample(np.asarray(points, dtype=np.float64), FIT_POINTS, opts.seed), rng)
    height = np.ptp(scan.points[:, 2])
    report = progress or (lambda *a: None)

    def run(phenotype_logits, pose_rv, local=None):
        ph = {k: torch.sigmoid(phenotype_logits[i])[None] for i, k in enumerate(PHENOTYPES)}
        lc = torch.tanh(local)[None] if local is not None and n_local else None
        return model(pose_parameters=_pose_dict(model, pose_rv), phenotype_kwargs=ph, local_changes_kwargs=lc)

    best, total = _rigid_start(run, scan, height, opts, report, dtype)
    log_s, rot, trans, logits, pose, local = _fit_everything(run, best, scan, opts, (report, total), n_local, dtype)
    return _fitted_body(
        model, run, (log_s, rot, trans, logits, pose, local), best, scan, n_local, time.perf_counter() - started
    )


def _rigid_start(run, scan, height: float, opts: BodyFitOptions, report, dtype):
    """Stage 1: rigid + scale from 4 headings x 2 arm poses, on the fixed rest shape; the best
    start and the fit's total steps (for progress)."""
    import torch

    zero_logits = torch.zeros(len(PHENOTYPES), dtype=dtype)
    candidates = []
    for pose_name in ("A", "T"):
        rv = torch.zeros(len(POSE_BONES), 3, dtype=dtype)
        if pose_name == "T":
            for bone, v in T_POSE.items():
                rv[POSE_BONES.index(bone)] = torch.tensor(v, dtype=dtype)
        with torch.no_grad():
            verts0 = run(zero_logits, rv)["vertices"][0]
        for yaw in np.arange(4) * np.pi / 2:
            candidates.append((pose_name, yaw, rv, verts0))
    total = len(candidates) + opts.stage2_steps + opts.stage3_steps
    best = None
    for k, (pose_name, yaw, rv, verts0) in enumerate(candidates):
        state = _rigid_fit(verts0, scan, yaw, height, opts)
        if best is None or state["loss"] < best["loss"]:
            best = dict(state, pose_name=pose_name, rv=rv)
        report("fit body", k + 1, total)
    best["candidates"] = len(candidates)
    return best, total


def _fit_everything(run, best: dict, scan, opts: BodyFitOptions, progress, n_local: int, dtype):
    """Stages 2-3: everything (scale, rotation, translation, phenotype logits, pose, local
    changes), coarse then fine, from ``best``; ``progress`` = (report, total steps)."""
    import torch

    report, total = progress
    log_s = torch.tensor(best["log_s"], dtype=dtype, requires_grad=True)
    rot = torch.tensor(best["rot"], dtype=dtype, requires_grad=True)
    trans = torch.tensor(best["trans"], dtype=dtype, requires_grad=True)
    logits = torch.zeros(len(PHENOTYPES), dtype=dtype, requires_grad=True)
    pose = best["rv"].clone().requires_grad_(True)
    local = torch.zeros(max(n_local, 1), dtype=dtype, requires_grad=True)
    optim = torch.optim.Adam(
        [
            {"params": [log_s, rot, trans], "lr": 0.005},
            {"params": [pose], "lr": 0.02},
            {"params": [logits], "lr": 0.05},
            {"params": [local], "lr": 0.01},
        ]
    )
    steps = [(opts.points_coarse, opts.sigma_coarse)] * opts.stage2_steps + [
        (opts.points_fine, opts.sigma_fine)
    ] * opts.stage3_steps
    done = best["candidates"]
    for step, (n_points, sigma) in enumerate(steps):
        fine = step >= opts.stage2_steps  # local changes only once the body is roughly in place
        out = run(logits, pose, local if fine and n_local else None)
        body = _transform(out["vertices"][0], log_s, rot, trans)
        if step % opts.refresh_every == 0 or step == opts.stage2_steps:
            scan.refresh(body.detach().numpy(), n_points, opts.body_points)
        loss = scan.loss(body, sigma) + opts.pose_prior * (pose**2).sum()
        if fine and n_local:
            loss = loss + opts.local_prior * (torch.tanh(local) ** 2).sum()
        optim.zero_grad()
        loss.backward()
        optim.step()
        done += 1
        report("fit body", done, total)
    return log_s, rot, trans, logits, pose, local


def _fitted_body(model, run, params, best: dict, scan, n_local: int, seconds: float) -> FittedBody:
    """The FittedBody at the fit's final ``params`` (log_s, rot, trans, logits, pose, local)."""
    import torch

    log_s, rot, trans, logits, pose, local = params
    with torch.no_grad():
        out = run(logits, pose, local if n_local else None)
        s = float(torch.exp(log_s))
        R = _rotvec_to_matrix(rot).numpy()
        t = trans.numpy().copy()
        vertices = s * out["vertices"][0].numpy() @ R.T + t
        heads = s * _posed_heads(out).numpy() @ R.T + t
        skinning = (out["bone_poses"][0] @ torch.linalg.inv(out["rest_bone_poses"][0])).numpy()
        rest_heads = out["rest_bone_heads"][0].numpy()
    labels = list(model.bone_labels)
    joints = capture_joints_from_bones({b: heads[labels.index(b)] for b in ANNY_JOINT_BONES.values()})
    rest_joints = capture_joints_from_bones({b: rest_heads[labels.index(b)] for b in ANNY_JOINT_BONES.values()})
    joint_transforms = np.stack([skinning[labels.index(JOINT_DRIVER_BONES[j])] for j in JOINT_NAMES])
    d_scan = cKDTree(vertices).query(scan.points)[0]
    d_body = scan.tree.query(vertices)[0]
    phenotype = {k: float(torch.sigmoid(logits[i]).detach()) for i, k in enumerate(PHENOTYPES)}
    return FittedBody(
        vertices=vertices,
        faces=model.get_triangular_faces().cpu().numpy(),
        joints=joints,
        weights=anny_capture_weights(model),
        scale=s,
        rotation=R,
        translation=t,
        phenotype=phenotype,
        pose={b: pose[i].detach().numpy().round(4).tolist() for i, b in enumerate(POSE_BONES)},
        joint_transforms=joint_transforms,
        rest_joints=rest_joints,
        report={
            "start_pose": best["pose_name"],
            "local_changes_used": int(n_local),
            "local_changes_max": float(torch.tanh(local.detach()).abs().max()) if n_local else 0.0,
            "heading_deg": round(float(np.degrees(best["yaw"])), 1),
            "scan_to_body_mean_m": float(d_scan.mean()),
            "scan_to_body_p90_m": float(np.percentile(d_scan, 90)),
            "body_to_scan_mean_m": float(d_body.mean()),
            "seconds": round(seconds, 2),
        },
    )


def _transform(v, log_s, rot, trans):
    import torch

    return torch.exp(log_s) * v @ _rotvec_to_matrix(rot).T + trans


def _rigid_fit(verts0, scan: _Correspondences, yaw: float, height: float, opts: BodyFitOptions) -> dict:
    """Scale, rotation (starting at ``yaw`` about Z) and translation of a fixed body shape."""
    import torch

    dtype = verts0.dtype
    v0 = verts0.numpy()
    s0 = height / np.ptp(v0[:, 2])
    c, sn = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1.0]])
    placed = s0 * v0 @ Rz.T
    t0 = np.r_[
        np.median(scan.points[:, :2], 0) - np.median(placed[:, :2], 0), scan.points[:, 2].min() - placed[:, 2].min()
    ]
    log_s = torch.tensor(np.log(s0), dtype=dtype, requires_grad=True)
    rot = torch.tensor(yaw * np.array([0, 0, 1.0]), dtype=dtype, requires_grad=True)
    trans = torch.tensor(t0, dtype=dtype, requires_grad=True)
    optim = torch.optim.Adam([log_s, rot, trans], lr=0.01)
    loss = torch.tensor(np.inf)
    for step in range(opts.stage1_steps):
        body = _transform(verts0, log_s, rot, trans)
        if step % opts.refresh_every == 0:
            scan.refresh(body.detach().numpy(), opts.points_coarse, opts.body_points)
        loss = scan.loss(body, opts.sigma_coarse)
        optim.zero_grad()
        loss.backward()
        optim.step()
    return {
        "loss": float(loss.detach()),
        "log_s": float(log_s.detach()),
        "rot": rot.detach().numpy().copy(),
        "trans": trans.detach().numpy().copy(),
        "yaw": yaw,
    }
