"""Rigging scans: held-out synthetic scans made here (anny bodies of varied phenotypes, voxel
re-meshed by Blender, some with a clothing layer, noise and holes, in A- and T-pose, in other
units and up axes)."""

import numpy as np
import pytest

pytest.importorskip("bpy")

from support.synthetic_scans import make_scan  # noqa: E402

from challencap_blender.core.model.body import ANNY_TO_BODY, Template  # noqa: E402
from challencap_blender.references import synthetic_motion as synthetic  # noqa: E402
from challencap_blender.rigging.rig import RiggedScan, rig_scan  # noqa: E402
from challencap_blender.rigging.scan import ScanError, normalize_scan, up_rotation  # noqa: E402
from challencap_blender.rigging.transfer import Surface, TransferOptions, closest_points, transfer_weights  # noqa: E402
from challencap_blender.templates import resolve_template  # noqa: E402

Z_TO_Y_UP = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])


def _heading(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


CASES = {
    # name: (phenotype, pose, scan options, axes (anny frame -> file axes), file units)
    "short_clothed_A_mm_yup": (
        dict(gender=0.2, age=0.4, muscle=0.4, weight=0.7, height=0.3, proportions=0.6),
        "A",
        dict(voxel_size=0.01, cloth=0.015, noise=0.002, holes=5),
        Z_TO_Y_UP,
        1000.0,
    ),
    "tall_T_cm_zup_turned": (
        dict(gender=0.9, age=0.6, muscle=0.7, weight=0.4, height=0.8, proportions=0.4),
        "T",
        dict(voxel_size=0.012, decimate=0.5),
        _heading(90),
        100.0,
    ),
    "average_A_m_facing_away": (
        dict(gender=0.5, age=0.5, muscle=0.5, weight=0.5, height=0.5, proportions=0.5),
        "A",
        dict(voxel_size=0.009, noise=0.001),
        Z_TO_Y_UP @ _heading(180),
        1.0,
    ),
}


@pytest.fixture(scope="module", params=list(CASES))
def rigged(request):
    phenotype, pose, scan_opts, axes, units = CASES[request.param]
    s = make_scan(phenotype, pose, seed=3, **scan_opts)
    scan = normalize_scan(s.vertices @ axes.T * units, s.faces, source=request.param)
    rig = rig_scan(scan)
    return request.param, s, axes, rig


@pytest.mark.slow
def test_fitted_joints_are_within_2cm(rigged):
    name, s, axes, rig = rigged
    err = np.linalg.norm(rig.joints - s.true_joints @ axes.T, axis=1)
    assert err.mean() < 0.02, (name, err.round(3))


@pytest.mark.slow
def test_weights_cover_every_vertex_and_sum_to_one(rigged):
    _, s, _, rig = rigged
    assert rig.weights.shape == (len(s.vertices), 15)
    assert (rig.weights >= 0).all()
    np.testing.assert_allclose(rig.weights.sum(1), 1.0, atol=1e-9)
    assert (rig.weights.max(1) > 0).all()


@pytest.mark.slow
def test_skinning_the_scan_follows_the_true_body(rigged):
    """Over a set of poses, each scan vertex moves like its closest point on the true body
    (mean displacement error under 1 cm)."""
    name, s, axes, rig = rigged
    truth = Template(s.true_vertices @ ANNY_TO_BODY.T, s.true_faces, s.true_joints @ ANNY_TO_BODY.T, s.true_weights)
    scan_t = rig.posed_template()
    face, bary, _ = closest_points(s.vertices, s.true_vertices, s.true_faces)
    theta = synthetic.frontal_poses(np.random.default_rng(0), 6, out_of_plane=0.3)
    moved_truth = truth.skin(truth.skeleton.angles_to_quats(theta, np.zeros((6, 3))), np.repeat(truth.joints[:1], 6, 0))
    moved_scan = scan_t.skin(
        scan_t.skeleton.angles_to_quats(theta, np.zeros((6, 3))), np.repeat(scan_t.joints[:1], 6, 0)
    )
    # body frame -> anny frame (row vectors: b @ ANNY_TO_BODY), then the case's file axes
    disp_truth = np.einsum("nk,tnkd->tnd", bary, (moved_truth @ ANNY_TO_BODY - s.true_vertices)[:, s.true_faces[face]])
    disp_scan = (moved_scan - rig.to_body_offset) @ rig.to_body - rig.vertices
    err = np.linalg.norm(disp_scan - disp_truth @ axes.T, axis=-1)
    assert err.mean() < 0.01, (name, err.mean())


def _kabsch(src, dst):
    """Rotation R, translation t minimizing |src @ R.T + t - dst|."""
    cs, cd = src.mean(0), dst.mean(0)
    U, _, Vt = np.linalg.svd((src - cs).T @ (dst - cd))
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cd - cs @ R.T


@pytest.mark.slow
def test_the_capture_template_is_the_scan_unposed_to_the_canonical_rest(rigged):
    """Scanned in a T-pose or an A-pose, the capture template stands in anny's A-pose: up to a
    rigid placement (the fit may lean the pelvis a few degrees), its joints and surface match
    the true body's canonical rest."""
    from support.synthetic_scans import posed_anny

    name, s, axes, rig = rigged
    phenotype = CASES[name][0]
    true_v, true_f, _, true_j = posed_anny(phenotype, "A")
    tpl = rig.template()
    R, t = _kabsch(tpl.joints, true_j @ ANNY_TO_BODY.T)
    err = np.linalg.norm(tpl.joints @ R.T + t - true_j @ ANNY_TO_BODY.T, axis=1)
    assert err.mean() < 0.02, (name, err.round(3))
    _, _, dist = closest_points(tpl.vertices @ R.T + t, true_v @ ANNY_TO_BODY.T, true_f)
    cloth = CASES[name][2].get("cloth", 0.0)
    assert np.median(dist) < 0.01 + cloth, (name, np.median(dist))
    # the arms hang in the A-pose: wrists below the shoulders by over half the arm's length
    # (sin 45 deg ~ 0.7 of it; ~0 in a T-pose)
    for shoulder, wrist in ((3, 5), (6, 8)):
        arm = np.linalg.norm(tpl.joints[wrist] - tpl.joints[shoulder])
        assert tpl.joints[shoulder, 1] - tpl.joints[wrist, 1] > 0.5 * arm


@pytest.mark.slow
def test_report_says_what_was_detected(rigged):
    name, _, _, rig = rigged
    r = rig.report
    expected_units = {"short_clothed_A_mm_yup": "mm", "tall_T_cm_zup_turned": "cm", "average_A_m_facing_away": "m"}
    assert r["units"] == expected_units[name]
    expected_up = {"short_clothed_A_mm_yup": "y", "tall_T_cm_zup_turned": "z", "average_A_m_facing_away": "y"}
    assert r["up"] == expected_up[name]
    assert 0.8 < r["accepted_fraction"] <= 1.0 and r["scan_to_body_mean_m"] < 0.02


def test_units_up_and_bad_meshes():
    rng = np.random.default_rng(0)
    v = rng.uniform(-0.5, 0.5, (1000, 3)) * [0.45, 1.7, 0.25]  # a standing person's box, metres
    f = rng.integers(0, 1000, (2000, 3))
    scan = normalize_scan(v * 100, f)
    assert scan.units == "cm" and scan.up == "y"
    np.testing.assert_allclose(up_rotation("y") @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(up_rotation("-z") @ [0, 0, -1], [0, 0, 1], atol=1e-12)
    with pytest.raises(ScanError, match="no triangles"):
        normalize_scan(v, np.zeros((0, 3), int))
    with pytest.raises(ScanError, match="only 10 vertices"):
        normalize_scan(v[:10], f[:5] % 10)
    with pytest.raises(ScanError, match="--units"):
        normalize_scan(v * 1e5, f)
    with pytest.raises(ScanError, match="plausible"):
        normalize_scan(v * 0.01, f, units="m")
    # a character in any units: its height or its scale instead of the units
    odd = v * 10.7 / 1.7  # 10.7 units tall, in no unit of length
    with pytest.raises(ScanError, match="--height"):
        normalize_scan(odd, f)
    tall = normalize_scan(odd, f, height=1.2)
    assert tall.up == "y" and np.ptp(tall.vertices[:, 1]) == pytest.approx(1.2)
    assert "10.7 file units tall made 1.2 m" in tall.units
    scaled = normalize_scan(odd, f, scale=0.1)
    np.testing.assert_allclose(scaled.vertices, odd * 0.1)
    with pytest.raises(ScanError, match="not both"):
        normalize_scan(odd, f, height=1.2, scale=0.1)
    with pytest.raises(ScanError, match="positive"):
        normalize_scan(odd, f, height=-1.0)


def test_closest_points_match_brute_force():
    rng = np.random.default_rng(1)
    verts = rng.normal(size=(60, 3))
    faces = rng.integers(0, 60, (80, 3))
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    pts = rng.normal(size=(200, 3)) * 1.5
    _, bary, dist = closest_points(pts, verts, faces, k=len(faces))
    assert np.all(bary >= -1e-9) and np.allclose(bary.sum(1), 1)
    # brute force over dense barycentric samples of every triangle never beats it
    s = np.stack(np.meshgrid(np.linspace(0, 1, 30), np.linspace(0, 1, 30)), -1).reshape(-1, 2)
    s = s[s.sum(1) <= 1]
    samples = (
        verts[faces][:, None, 0] * (1 - s.sum(1))[None, :, None]
        + verts[faces][:, None, 1] * s[None, :, :1]
        + verts[faces][:, None, 2] * s[None, :, 1:]
    ).reshape(-1, 3)
    brute = np.linalg.norm(pts[:, None] - samples[None], axis=-1).min(1)
    assert np.all(dist <= brute + 1e-9) and np.all(dist >= brute - 0.15)


def test_inpainting_fills_what_the_body_does_not_reach():
    """A flap sticking out of a surface gets smooth weights from where it is attached."""
    n = 30
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    grid = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], 1)
    quads = np.array(
        [[i * n + j, i * n + j + 1, (i + 1) * n + j] for i in range(n - 1) for j in range(n - 1)]
        + [[i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j] for i in range(n - 1) for j in range(n - 1)]
    )
    scan = grid.copy()
    scan[:, 2] = np.where(grid[:, 0] > 0.7, (grid[:, 0] - 0.7) * 2.0, 0.0)  # the flap leaves the body
    body_w = np.zeros((n * n, 15))
    body_w[:, 0] = 1 - grid[:, 1]
    body_w[:, 1] = grid[:, 1]
    normals = np.tile([0.0, 0, 1], (n * n, 1))
    from challencap_blender.rigging.scan import vertex_normals

    surfaces = (Surface(scan, quads, vertex_normals(scan, quads)), Surface(grid, quads, normals))
    w, known = transfer_weights(*surfaces, body_w, TransferOptions(max_distance=0.05))
    assert known[grid[:, 0] < 0.6].all() and not known[grid[:, 0] > 0.9].any()
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-9)
    # harmonic: smooth across the attachment (no seam) and bounded by the weights at the root
    # (maximum principle); by symmetry the flap averages the two joints
    row = w[:, 1].reshape(n, n)
    assert np.abs(np.diff(row[5:-5], axis=1)).max() < 0.08  # the known part changes 0.034 per column
    flap = grid[:, 0] > 0.9
    assert abs(w[flap, 1].mean() - 0.5) < 0.02
    assert (w[flap, 1].max() < 1.0) and (w[flap, 1].min() > 0.0)
    w4, _ = transfer_weights(*surfaces, body_w, TransferOptions(max_influences=1))
    assert ((w4 > 0).sum(1) == 1).all()


@pytest.mark.slow
def test_rig_cli_and_capture_with_a_scan_template(tmp_path, monkeypatch):
    import trimesh

    from challencap_blender.cli import main

    monkeypatch.setenv("CHALLENCAP_CACHE", str(tmp_path / "cache"))
    s = make_scan(dict(gender=0.7, age=0.5, muscle=0.5, weight=0.5, height=0.6, proportions=0.5), "A", voxel_size=0.012)
    obj = tmp_path / "performer.obj"
    trimesh.Trimesh(s.vertices @ Z_TO_Y_UP.T, s.faces, process=False).export(obj)
    assert main(["rig", str(obj), "--out", str(tmp_path / "rig.npz"), "--max-influences", "4", "--quiet"]) == 0
    rig = RiggedScan.load(tmp_path / "rig.npz")
    assert ((rig.weights > 0).sum(1) <= 4).all() and rig.report["up"] == "y"
    with np.load(tmp_path / "rig.npz") as data:
        for key in ("vertices", "faces", "weights", "joints", "joint_names", "report"):
            assert key in data
    # capture with the rig file: the skeleton has the scan's proportions
    out = tmp_path / "cap"
    assert (
        main(
            [
                "capture",
                "--demo",
                "--out",
                str(out),
                "--frames",
                "0:4",
                "--template",
                str(tmp_path / "rig.npz"),
                "--quiet",
                "--no-blender",
            ]
        )
        == 0
    )
    from challencap_blender.core.io.motion import Motion

    motion = Motion.load(out / "motion.npz")
    np.testing.assert_allclose(motion.rest_joints, rig.template().joints)
    # a scan path rigs on the fly once, then comes from the cache
    first = resolve_template(str(obj))
    assert len(list((tmp_path / "cache" / "rigs").glob("*.npz"))) == 1
    second = resolve_template(str(obj))
    np.testing.assert_array_equal(first.weights, second.weights)
    assert main(["rig", str(tmp_path / "nothing.obj"), "--out", str(tmp_path / "x.npz"), "--quiet"]) == 2


@pytest.mark.slow
def test_rig_template_operator_rigs_the_selected_mesh():
    import bpy

    import challencap_blender
    from challencap_blender.blender.armature import BONES

    bpy.ops.wm.read_factory_settings(use_empty=True)
    challencap_blender.register()
    try:
        s = make_scan(
            dict(gender=0.5, age=0.5, muscle=0.5, weight=0.5, height=0.5, proportions=0.5), "A", voxel_size=0.013
        )
        mesh = bpy.data.meshes.new("performer")
        mesh.from_pydata(s.vertices.tolist(), [], s.faces.tolist())
        obj = bpy.data.objects.new("performer", mesh)
        bpy.context.scene.collection.objects.link(obj)
        obj.location = (2.0, 1.0, 0.0)  # anywhere in the scene
        bpy.context.view_layer.objects.active = obj
        obj.select_set(True)
        bpy.context.view_layer.update()
        before = np.array([obj.matrix_world @ v.co for v in mesh.vertices])
        assert bpy.ops.challencap.rig_template(max_influences=4) == {"FINISHED"}
        arm = obj.parent
        assert arm is not None and arm.type == "ARMATURE" and sorted(b.name for b in arm.data.bones) == sorted(BONES)
        assert [g.name for g in obj.vertex_groups] == list(BONES)
        bpy.context.view_layer.update()
        after = np.array([obj.matrix_world @ v.co for v in mesh.vertices])
        np.testing.assert_allclose(after, before, atol=1e-6)  # parenting kept the mesh in place
        # the armature's joints sit inside the mesh where the true joints are
        heads = np.array([arm.matrix_world @ arm.data.bones[b].head_local for b in BONES])
        assert np.linalg.norm(heads - (s.true_joints + [2.0, 1.0, 0.0]), axis=1).mean() < 0.02
        # posing the left elbow moves the forearm only
        arm.pose.bones["forearm.L"].rotation_mode = "XYZ"
        arm.pose.bones["forearm.L"].rotation_euler = (1.2, 0, 0)
        deps = bpy.context.evaluated_depsgraph_get()
        deps.update()
        posed = obj.evaluated_get(deps).to_mesh()
        moved = np.linalg.norm(np.array([obj.matrix_world @ v.co for v in posed.vertices]) - before, axis=1) > 1e-4
        obj.evaluated_get(deps).to_mesh_clear()
        near_left_hand = np.linalg.norm(before - (s.true_joints[5] + [2.0, 1.0, 0.0]), axis=1) < 0.08
        near_pelvis = np.linalg.norm(before - (s.true_joints[0] + [2.0, 1.0, 0.0]), axis=1) < 0.15
        assert moved[near_left_hand].mean() > 0.95 and moved[near_pelvis].mean() < 0.05
    finally:
        challencap_blender.unregister()


def test_closest_points_in_chunks_match_one_pass(template, monkeypatch):
    """A scan of millions of vertices is matched to the body in chunks (bounded memory): the
    chunked answer is the one-pass answer, exactly."""
    from challencap_blender.rigging import transfer

    rng = np.random.default_rng(3)
    points = template.vertices[rng.integers(0, len(template.vertices), 2500)] + rng.normal(0, 0.01, (2500, 3))
    whole = closest_points(points, template.vertices, template.faces)
    monkeypatch.setattr(transfer, "CLOSEST_CHUNK", 333)
    chunked = closest_points(points, template.vertices, template.faces)
    for a, b in zip(whole, chunked, strict=False):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_a_non_manifold_scan_with_debris_rigs_like_its_clean_self(tmp_path):
    """What scanners and hand edits leave: flipped and duplicated triangles, fins (edges with
    four faces), loose vertices and a scrap of floor beside the person. The rig fits on the
    person and still weights every vertex of the mesh as given."""
    phenotype, pose, scan_opts, axes, units = CASES["average_A_m_facing_away"]
    s = make_scan(phenotype, pose, seed=3, **scan_opts)
    rng = np.random.default_rng(5)
    faces = s.faces.copy()
    flip = rng.uniform(size=len(faces)) < 0.1
    faces[flip] = faces[flip][:, ::-1]
    n = len(s.vertices)
    a, b = s.faces[:40, 0], s.faces[:40, 1]
    apex = 0.5 * (s.vertices[a] + s.vertices[b]) + rng.normal(0, 0.01, (40, 3))
    fins = np.concatenate([np.stack([a, b, n + np.arange(40)], 1)] * 2)  # two more faces on each edge
    loose = rng.uniform(-2.0, 2.0, (30, 3))  # referenced by no face
    floor = np.array([[1.2, -0.9, 0.3], [1.5, -0.9, 0.3], [1.2, -0.9, 0.6], [1.5, -0.9, 0.6]]) @ axes
    m = n + 40 + 30
    vertices = np.concatenate([s.vertices, apex, loose, floor])
    faces = np.concatenate([
        faces, faces[rng.choice(len(faces), 300, replace=False)], fins, [[m, m + 1, m + 2], [m + 1, m + 3, m + 2]],
    ])  # fmt: skip
    clean_scan = normalize_scan(s.vertices @ axes.T * units, s.faces, source="clean")
    scan = normalize_scan(vertices @ axes.T * units, faces, source="messy")
    assert (scan.units, scan.up, scan.person.sum()) == (clean_scan.units, clean_scan.up, n + 40)
    assert any("34 loose or debris vertices" in note for note in scan.notes), scan.notes
    clean, messy = rig_scan(clean_scan), rig_scan(scan)
    assert messy.weights.shape == (len(vertices), 15)
    np.testing.assert_allclose(messy.weights.sum(1), 1.0, atol=1e-9)
    assert np.linalg.norm(messy.joints - clean.joints, axis=1).max() < 0.02
    assert np.abs(messy.weights[:n] - clean.weights).sum(1).mean() < 0.05


def test_weight_transfer_in_chunks_matches_one_pass(template, monkeypatch):
    """The per-vertex work of transfer_weights runs in chunks and its Laplacian is built only
    around the inpainted vertices (bounded memory for photogrammetry scans): the same weights.
    Ground truth: those rows of the whole mesh's Laplacian, and an argsort influence limit."""
    from challencap_blender.rigging import transfer
    from challencap_blender.rigging.scan import vertex_normals

    rng = np.random.default_rng(4)
    scan = template.vertices + rng.normal(0, 0.002, template.vertices.shape)
    scan[template.vertices[:, 1] > 1.45] *= 1.05  # the head off the body: inpainted
    normals = vertex_normals(scan, template.faces)
    body_normals = vertex_normals(template.vertices, template.faces)
    args = (
        Surface(scan, template.faces, normals),
        Surface(template.vertices, template.faces, body_normals),
        template.weights,
    )
    whole, known = transfer_weights(*args, TransferOptions(max_influences=3))
    assert 0.02 < (~known).mean() < 0.5
    monkeypatch.setattr(transfer, "CLOSEST_CHUNK", 777)
    chunked, known_chunked = transfer_weights(*args, TransferOptions(max_influences=3))
    np.testing.assert_array_equal(known, known_chunked)
    np.testing.assert_allclose(chunked, whole, atol=1e-12)
    assert ((whole > 0).sum(1) <= 3).all()

    unknown = np.flatnonzero(~known)
    around = (~known)[template.faces].any(1)
    full = transfer.cotangent_laplacian(scan, template.faces)[unknown]
    local = transfer.cotangent_laplacian(scan, template.faces[around])[unknown]
    assert abs(full - local).max() < 1e-9 * abs(full).max()

    w = rng.uniform(size=(2000, 15))
    expected = w.copy()
    np.put_along_axis(expected, np.argsort(w, axis=1)[:, :-4], 0.0, axis=1)
    transfer.keep_largest(w, 4)
    np.testing.assert_array_equal(w, expected)


def test_a_dense_scan_is_fitted_to_a_sample_that_covers_it_and_a_small_one_to_every_point(template):
    """Scans over FIT_POINTS vertices (photogrammetry) are fitted to a random sample of them,
    which covers the whole body; smaller scans are fitted to every vertex, as before."""
    from challencap_blender.rigging.fit_body import fit_sample

    rng = np.random.default_rng(2)
    small = template.vertices
    assert fit_sample(small, len(small)) is small
    dense = np.repeat(template.vertices, 8, axis=0) + rng.normal(0, 0.003, (8 * len(small), 3))
    sample = fit_sample(dense, len(small))
    assert len(sample) == len(small) and len(np.unique(sample, axis=0)) == len(small)
    np.testing.assert_array_equal(sample, fit_sample(dense, len(small)))  # seeded: the same fit every run
    # every 5 cm cell of the body holding 50 or more points keeps some of them
    cells, counts = np.unique(np.floor(dense / 0.05).astype(int), axis=0, return_counts=True)
    kept = {tuple(c) for c in np.floor(sample / 0.05).astype(int)}
    assert all(tuple(c) in kept for c in cells[counts >= 50])


@pytest.mark.slow
def test_a_stylized_character_in_arbitrary_units_rigs_with_a_warning_not_a_refusal():
    """A big-headed, short-legged humanoid 10 units tall (no unit of length), Y up: refused
    without a size, rigged with --height and a warning; its joints keep their order along the
    body and its ankles are the character's own (its joints moved with the mesh)."""
    from support.synthetic_scans import stylized_humanoid

    from challencap_blender.core.model.skeleton import JOINT_INDEX as J

    v, f, true_joints = stylized_humanoid(units_tall=10.0)
    with pytest.raises(ScanError, match="--height"):
        normalize_scan(v @ Z_TO_Y_UP.T, f)
    rig = rig_scan(normalize_scan(v @ Z_TO_Y_UP.T, f, height=1.2, source="toon"))
    assert rig.report["warnings"] and "far from a human" in rig.report["warnings"][0]
    up = rig.joints[:, 1]  # metres, Y up
    for a, b in (("neck", "pelvis"), ("l_hip", "l_knee"), ("l_knee", "l_ankle"), ("r_hip", "r_knee"),
                 ("r_knee", "r_ankle"), ("l_shoulder", "l_elbow"), ("r_shoulder", "r_elbow")):  # fmt: skip
        assert up[J[a]] > up[J[b]], (a, b, up.round(3))
    truth = true_joints @ Z_TO_Y_UP.T * 1.2 / 10.0
    ankles = [J["l_ankle"], J["r_ankle"]]  # (the hips and the neck land where a human's would: ~20 cm high)
    assert np.linalg.norm(rig.joints[ankles] - truth[ankles], axis=1).max() < 0.03


@pytest.mark.slow
def test_a_body_and_its_remeshed_noisy_copy_rig_to_the_same_joints():
    """Rigging precision (issue 35): the same body, clean and as a scanner leaves it (voxel
    remeshed, subdivided, 3 mm noise, 8 holes), both in cm and Y up, rig to joints within 10 mm
    on average and 25 mm at worst."""
    phenotype = dict(gender=0.3, age=0.5, muscle=0.6, weight=0.4, height=0.6, proportions=0.5)
    from support.synthetic_scans import remesh

    s = make_scan(phenotype, "A", voxel_size=0.008, noise=0.003, holes=8, seed=1)
    vertices, faces = remesh(s.vertices, s.faces, None, subdivide=1)  # every triangle split in four
    assert len(vertices) > 2 * len(s.true_vertices)  # nothing like the clean mesh's topology
    clean = rig_scan(normalize_scan(s.true_vertices @ Z_TO_Y_UP.T * 100, s.true_faces, source="clean"))
    noisy = rig_scan(normalize_scan(vertices @ Z_TO_Y_UP.T * 100, faces, source="noisy"))
    assert clean.report["units"] == noisy.report["units"] == "cm"
    gap = np.linalg.norm(clean.joints - noisy.joints, axis=1)
    assert gap.mean() < 0.010 and gap.max() < 0.025, (1000 * gap).round(1)


def test_the_template_height_option_reaches_the_rigging_of_a_scan_file(tmp_path, monkeypatch):
    from challencap_blender.rigging import rig as rig_module

    seen = {}

    class StopError(Exception):
        pass

    def spy(path, units=None, up=None, readers=None, height=None, scale=None):
        seen["height"] = height
        raise StopError

    monkeypatch.setattr(rig_module, "load_any_scan", spy)
    monkeypatch.setenv("CHALLENCAP_CACHE", str(tmp_path / "cache"))
    scan = tmp_path / "toon.obj"
    scan.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    for height, expected in ((1.2, 1.2), (0.0, None)):
        with pytest.raises(StopError):
            resolve_template(str(scan), height=height)
        assert seen["height"] == expected
