"""The z-buffer rasterizer and the person renderer: exact coverage, the depth test, silhouettes
without holes, and renders a real detector reads as the person they show."""

import numpy as np
import pytest

from challencap_blender.core.detect.silhouette import mask_shape
from challencap_blender.core.render.masks import render_masks
from challencap_blender.core.render.raster import project, rasterize


def test_coverage_is_the_pixel_centres_inside_and_winding_does_not_matter():
    uv = np.array([[1.5, 1.5], [6.5, 1.5], [6.5, 4.5], [1.5, 4.5]])
    z = np.full(4, 2.0)
    square = np.array([[0, 1, 2], [0, 2, 3]])
    r = rasterize(uv, z, square, (10, 8))
    expected = np.zeros((8, 10), bool)
    expected[2:5, 2:7] = True  # centres x 2..6, y 2..4
    np.testing.assert_array_equal(r.mask, expected)
    np.testing.assert_array_equal(rasterize(uv, z, square[:, ::-1], (10, 8)).mask, expected)
    np.testing.assert_allclose(r.depth[r.mask], 2.0)
    np.testing.assert_allclose(r.bary[r.mask].sum(-1), 1.0, atol=1e-6)


def test_the_nearer_triangle_wins_and_brute_force_agrees(rng):
    # two overlapping triangles at different depths
    uv = np.array([[0, 0], [20, 0], [0, 20], [5, 5], [25, 5], [5, 25]], float)
    z = np.array([3.0, 3.0, 3.0, 2.0, 2.0, 2.0])
    r = rasterize(uv, z, np.array([[0, 1, 2], [3, 4, 5]]), (30, 30))
    assert r.face[8, 8] == 1 and r.face[2, 2] == 0 and r.face[28, 28] == -1
    # random triangles against a per-pixel brute force
    pts = rng.uniform(-5, 45, (60, 2))
    faces = rng.integers(0, 60, (40, 3))
    depth = rng.uniform(1, 5, 60)
    r = rasterize(pts, depth, faces, (40, 40))
    ys, xs = np.mgrid[0:40, 0:40]
    best = np.full((40, 40), np.inf)
    for a, b, c in faces:
        A, B, C = pts[a], pts[b], pts[c]
        area = (B[0] - A[0]) * (C[1] - A[1]) - (B[1] - A[1]) * (C[0] - A[0])
        if abs(area) < 1e-9:
            continue
        w1 = ((xs - A[0]) * (C[1] - A[1]) - (ys - A[1]) * (C[0] - A[0])) / area
        w2 = ((B[0] - A[0]) * (ys - A[1]) - (B[1] - A[1]) * (xs - A[0])) / area
        inside = (w1 >= 0) & (w2 >= 0) & (w1 + w2 <= 1)
        zz = depth[a] + w1 * (depth[b] - depth[a]) + w2 * (depth[c] - depth[a])
        best = np.where(inside & (zz < best), zz, best)
    sure = np.isfinite(best) == r.mask
    assert sure.mean() > 0.995  # only pixel centres on an edge may differ
    both = np.isfinite(best) & r.mask
    np.testing.assert_allclose(r.depth[both], best[both], rtol=1e-4)


@pytest.fixture(scope="module")
def frontal(template):
    """The template facing a 405x720 camera 3.2 m away: camera-frame vertices and K."""
    vertices = template.vertices @ np.diag([1.0, -1.0, -1.0]).T + [0.0, 0.0, 3.2]
    K = np.array([[700.0, 0, 202.5], [0, 700.0, 360.0], [0, 0, 1]])
    return vertices, K


def test_silhouettes_have_no_even_odd_holes(template, frontal):
    """Each triangle filled on its own gives the same mask (one fillPoly of all of them did not)."""
    import cv2

    vertices, K = frontal
    sil = render_masks(vertices, template.faces, K, (405, 720), max_side=720)
    uv, _ = project(vertices, K)
    union = np.zeros((720, 405), np.uint8)
    for tri in np.round(uv[template.faces] * 16).astype(np.int32):
        cv2.fillConvexPoly(union, tri, 1, lineType=cv2.LINE_8, shift=4)
    mask = sil.masks[0]
    # LINE_8 also fills boundary pixels whose centre is outside: ~4 % of a person this small
    assert (mask & union.astype(bool)).sum() / (mask | union.astype(bool)).sum() > 0.95
    holes = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)).astype(bool) & ~mask
    assert holes.sum() < 0.002 * mask.sum()


def test_the_renderers_silhouette_is_the_template_mask(template, frontal):
    import cv2

    from challencap_blender.references.render import PersonRenderer, random_appearance

    vertices, K = frontal
    look = random_appearance(np.random.default_rng(3))
    image, mask = PersonRenderer(template, K, (405, 720), look).render(vertices)
    assert image.shape == (720, 405, 3) and image.dtype == np.uint8
    sil = render_masks(vertices, template.faces, K, (405, 720))
    (h, w), _ = mask_shape((405, 720))
    small = cv2.resize(mask.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA) > 0.5
    iou = (small & sil.masks[0]).sum() / (small | sil.masks[0]).sum()
    assert iou >= 0.98, iou
    # the person is shaded (not a flat colour) and the background shows around them
    inside = image[mask].astype(float)
    assert inside.std(axis=0).max() > 10 and not np.array_equal(image[~mask][:10], inside[:10])


def test_a_detector_finds_the_rendered_person_where_the_joints_project(template, frontal):
    from challencap_blender.core.detect.keypoints import PoseDetector
    from challencap_blender.core.model.skeleton import JOINT_INDEX, LEFT_RIGHT_SWAP
    from challencap_blender.references.render import PersonRenderer, random_appearance

    vertices, K = frontal
    joints = template.joints @ np.diag([1.0, -1.0, -1.0]).T + [0.0, 0.0, 3.2]
    truth, _ = project(joints, K)
    torso = np.linalg.norm(truth[JOINT_INDEX["neck"]] - truth[JOINT_INDEX["pelvis"]])
    with PoseDetector(segmentation=False) as detector:
        for seed in range(2):
            look = random_appearance(np.random.default_rng(seed), blur=False)
            image, _ = PersonRenderer(template, K, (405, 720), look, seed).render(vertices)
            kp, conf = detector.detect(image)
            sure = conf > 0.5
            assert sure.sum() >= 12, seed
            # a frontal, symmetric body may be read from behind (its mirror): that is the
            # detector's own failure the renders exist to show, so either labelling counts here
            err = min(
                (np.linalg.norm(k - truth, axis=1)[sure] / torso for k in (kp, kp[LEFT_RIGHT_SWAP])), key=np.median
            )
            assert np.median(err) < 0.12 and np.max(err) < 0.35, (seed, err.round(2))


@pytest.mark.slow
def test_a_synthetic_take_seen_by_the_real_detector(template):
    """detector='render': the main view is rendered and detected by capture's own pass; its
    keypoints land on the true joints where the detector is right, the extra streams (world
    landmarks, label flips, masks, the confidence's features) come along, the calibrated
    confidence scores wrong keypoints lower than right ones, and the reference views stay on
    the model."""
    from challencap_blender.core.model.metrics import mpjpe
    from challencap_blender.core.model.skeleton import JOINT_INDEX, LEFT_RIGHT_SWAP, Skeleton
    from challencap_blender.references.synthetic_takes import (
        SyntheticTakeSpec,
        load_detector_model,
        make_synthetic_take,
    )

    spec = SyntheticTakeSpec("walk", seed=5, speed=1.4, wobble=0.0)
    take = make_synthetic_take(spec, template, load_detector_model(), detector="render")
    T = len(take["quats_gt"])
    assert take["keypoints"].shape == (T, 15, 2) and take["conf"].shape == (T, 15)
    assert take["world"].shape == (T, 15, 3) and take["label_flips"].shape == (T,)
    assert take["detected_masks"].shape[0] == T and take["detected_masks"].any(axis=(1, 2)).mean() > 0.9
    assert take["features"].shape[:2] == (T, 15) and take["visibility"].shape == (T, 15)
    assert ((take["conf"] >= 0) & (take["conf"] <= 1)).all()
    skeleton = Skeleton(take["rest_joints"])
    joints = skeleton.joints_from_quats(take["quats_gt"], take["root_t_gt"])
    K = take["K"]
    uv = joints[..., :2] / joints[..., 2:] * K[[0, 1], [0, 1]] + K[:2, 2]
    torso = np.linalg.norm(uv[:, JOINT_INDEX["neck"]] - uv[:, JOINT_INDEX["pelvis"]], axis=-1)[:, None]
    np.testing.assert_allclose(take["joints2d"], uv, atol=1e-6)
    found = take["visibility"] > 0.5
    err = (
        np.minimum(
            np.linalg.norm(take["keypoints"] - uv, axis=-1),
            np.linalg.norm(take["keypoints"][:, LEFT_RIGHT_SWAP] - uv, axis=-1),
        )
        / torso
    )
    assert found.mean() > 0.8 and np.median(err[found]) < 0.15
    wrong = np.linalg.norm(take["keypoints"] - uv, axis=-1) / torso > 0.2
    assert take["conf"][found & wrong].mean() < take["conf"][found & ~wrong].mean() - 0.1
    zero = np.zeros((T, 3))
    sv = mpjpe(skeleton.joints_from_quats(take["quats_sv"], zero), skeleton.joints_from_quats(take["quats_gt"], zero))
    assert sv < 0.05  # L_sv's 4-view reference, from the error model, as before
    with pytest.raises(ValueError, match="'model' or 'render'"):
        make_synthetic_take(spec, template, load_detector_model(), detector="blender")


def test_a_take_the_real_detector_cannot_see_is_skipped_with_a_warning(template, monkeypatch):
    from challencap_blender.references import synthetic_takes
    from challencap_blender.references.synthetic_takes import NobodyDetectedError, SyntheticTakeSpec
    from challencap_blender.training import dataset

    def nobody(template, quats, root_t, main, seed, confidence="calibrated"):
        T = len(quats)
        return {"keypoints": np.zeros((T, 15, 2)), "conf": np.zeros((T, 15)), "world": np.full((T, 15, 3), np.nan),
                "label_flips": np.zeros(T, bool)}  # fmt: skip

    monkeypatch.setattr(synthetic_takes, "detect_rendered", nobody)
    spec = SyntheticTakeSpec("walk", seed=3, wobble=0.0)
    with pytest.raises(NobodyDetectedError, match="walk take"):
        synthetic_takes.make_synthetic_take(spec, template, synthetic_takes.load_detector_model(), detector="render")
    monkeypatch.setattr(dataset, "_template", lambda body: template)
    with pytest.warns(UserWarning, match="skipped: walk take"):
        assert dataset._make_take((spec, {}, "render")) is None
