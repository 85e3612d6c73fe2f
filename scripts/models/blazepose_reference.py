"""Write tests/core/detect/blazepose/reference_outputs.npz: the TFLite interpreter's outputs of
each pinned BlazePose network on a fixed random input (numpy's PCG64, seed 0, uniform in the
model's input range), which tests/core/detect/blazepose/test_network.py holds our torch runtime
to. Large outputs are kept as a strided sample (every 32nd element) to keep the file small.

Needs the reference interpreter, which is not one of our dependencies:
    python3.11 -m venv /tmp/litert && /tmp/litert/bin/pip install ai-edge-litert "numpy<2"
    /tmp/litert/bin/python scripts/models/blazepose_reference.py
"""

from pathlib import Path

import numpy as np
from ai_edge_litert.interpreter import Interpreter

ROOT = Path(__file__).resolve().parents[2]
MODELS = ROOT / "challencap_blender" / "models"
OUT = ROOT / "tests" / "core" / "detect" / "blazepose" / "reference_outputs.npz"
#: the input range ImageToTensor gives each network
RANGES = {"pose_detection": (-1.0, 1.0)}
STRIDE = 32  # outputs over this many elements are sampled every STRIDE-th
SAMPLE_ABOVE = 4096


def reference_input(shape, name: str) -> np.ndarray:
    """The fixed input of a network (the tests rebuild it the same way)."""
    lo, hi = RANGES.get(name, (0.0, 1.0))
    return np.random.default_rng(0).uniform(lo, hi, shape).astype(np.float32)


def main() -> None:
    out = {}
    for path in sorted(MODELS.glob("*.tflite")):
        name = path.stem
        it = Interpreter(model_path=str(path))
        it.allocate_tensors()
        d = it.get_input_details()[0]
        it.set_tensor(d["index"], reference_input(d["shape"], name))
        it.invoke()
        for k, od in enumerate(it.get_output_details()):
            y = it.get_tensor(od["index"]).ravel()
            out[f"{name}:{k}"] = y[::STRIDE] if y.size > SAMPLE_ABOVE else y
    np.savez_compressed(OUT, **out)
    print(f"wrote {OUT} ({OUT.stat().st_size / 1e3:.0f} kB, {len(out)} outputs)")


if __name__ == "__main__":
    main()
