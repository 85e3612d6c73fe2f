"""The torch runtime runs each pinned tflite network as the TFLite interpreter does: outputs
equal the interpreter's (scripts/models/blazepose_reference.py wrote them) to float rounding."""

from pathlib import Path

import numpy as np
import pytest
import torch

from challencap_blender.core.detect.blazepose.models import FILES, ModelMissingError, model_path, network
from challencap_blender.core.detect.blazepose.tflite import read_tflite

REFERENCE = np.load(Path(__file__).with_name("reference_outputs.npz"))
STRIDE, SAMPLE_ABOVE = 32, 4096  # as the reference script samples large outputs


def _input(shape, name):
    lo, hi = (-1.0, 1.0) if name == "pose_detection" else (0.0, 1.0)
    return np.random.default_rng(0).uniform(lo, hi, shape).astype(np.float32)


@pytest.mark.parametrize("name", sorted(FILES))
def test_network_outputs_equal_the_tflite_interpreters(name):
    net = network(name, "cpu")
    stem = name.removesuffix(".tflite")
    shape = net.graph.shapes[net.graph.inputs[0]]
    outputs = net(torch.from_numpy(_input(shape, stem)))
    assert len(outputs) == len([k for k in REFERENCE.files if k.startswith(stem + ":")])
    for k, out in enumerate(outputs):
        y = out.numpy().ravel()
        y = y[::STRIDE] if y.size > SAMPLE_ABOVE else y
        ref = REFERENCE[f"{stem}:{k}"]
        assert y.shape == ref.shape
        scale = max(float(np.abs(ref).max()), 1e-6)
        # float32 sums in another order: the deep segmentation head drifts most (2e-4 of its range)
        assert np.abs(y - ref).max() <= 5e-4 * scale + 1e-6, (name, k, np.abs(y - ref).max(), scale)


def test_a_batch_runs_each_frame_as_alone():
    net = network("pose_landmark_lite.tflite", "cpu")
    x = torch.from_numpy(np.random.default_rng(1).uniform(0, 1, (3, 256, 256, 3)).astype(np.float32))
    together = net(x)
    alone = net(x[1:2])
    for a, b in zip(together, alone, strict=True):
        assert a.shape[0] == 3 and torch.allclose(a[1:2], b, rtol=1e-4, atol=1e-4)


def test_the_reader_folds_fp16_and_sparse_weights_into_float32_constants():
    graph = read_tflite(model_path("pose_detection.tflite"))  # its 1x1 convolutions are stored sparse
    names = {op.name for op in graph.operators}
    assert not names & {"DEQUANTIZE", "DENSIFY"}
    weights = [graph.constants[op.inputs[1]] for op in graph.operators if op.name == "CONV_2D"]
    assert all(w.dtype == np.float32 and w.ndim == 4 for w in weights)
    assert sum(np.count_nonzero(w == 0) > 0.2 * w.size for w in weights) >= 5  # pruned, densified with zeros


def test_a_file_that_is_no_tflite_model_or_not_the_pinned_one_is_a_clear_error(tmp_path):
    (tmp_path / "x.tflite").write_bytes(b"not a model at all")
    with pytest.raises(ValueError, match="not a tflite model"):
        read_tflite(tmp_path / "x.tflite")
    (tmp_path / "pose_landmark_full.tflite").write_bytes(b"\0" * 64)
    with pytest.raises(ModelMissingError, match="not the pinned file"):
        model_path.__wrapped__("pose_landmark_full.tflite", tmp_path)
    with pytest.raises(ModelMissingError, match="fetch_models"):
        model_path.__wrapped__("pose_landmark_heavy.tflite", tmp_path)
