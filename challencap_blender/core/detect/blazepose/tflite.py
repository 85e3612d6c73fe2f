"""Read a tflite flatbuffer into plain data: its tensors (shape, name), its constants as
float32/int32 numpy arrays (fp16 weights dequantized, sparse weights densified) and its
operators in execution order, with their options as a dict. Parsing uses the ``tflite``
package (pure Python, generated from TensorFlow's schema); nothing here runs a network."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: tflite TensorType -> numpy dtype (the types these models use)
_DTYPES = {0: np.float32, 1: np.float16, 2: np.int32, 3: np.uint8, 4: np.int64, 9: np.int8}
#: ops whose every input is a constant are folded at load time
_FOLDED = {"DEQUANTIZE", "DENSIFY"}
_ACTIVATIONS = {0: None, 1: "relu", 3: "relu6"}
_PADDINGS = {0: "same", 1: "valid"}


@dataclass
class Operator:
    """One graph node: its builtin name, input/output tensor indices (-1: absent) and options."""

    name: str
    inputs: list[int]
    outputs: list[int]
    options: dict = field(default_factory=dict)


@dataclass
class Graph:
    """A tflite model's single subgraph: tensor shapes and names, constants by tensor index,
    operators in order, and the graph's input and output tensor indices."""

    shapes: list[tuple[int, ...]]
    names: list[str]
    constants: dict[int, np.ndarray]
    operators: list[Operator]
    inputs: list[int]
    outputs: list[int]


def _builtin_names() -> dict[int, str]:
    from tflite.BuiltinOperator import BuiltinOperator

    return {v: k for k, v in vars(BuiltinOperator).items() if not k.startswith("_")}


def _options(op, name: str) -> dict:
    """The options this reader understands, as plain values."""
    import tflite

    table = op.BuiltinOptions()
    if table is None:
        return {}

    def read(cls):
        opts = cls()
        opts.Init(table.Bytes, table.Pos)
        return opts

    if name in ("CONV_2D", "DEPTHWISE_CONV_2D"):
        o = read(tflite.Conv2DOptions if name == "CONV_2D" else tflite.DepthwiseConv2DOptions)
        out = {
            "padding": _PADDINGS[o.Padding()],
            "stride": (o.StrideH(), o.StrideW()),
            "dilation": (o.DilationHFactor(), o.DilationWFactor()),
            "activation": _ACTIVATIONS[o.FusedActivationFunction()],
        }
        return out
    if name == "MAX_POOL_2D":
        o = read(tflite.Pool2DOptions)
        return {
            "padding": _PADDINGS[o.Padding()],
            "stride": (o.StrideH(), o.StrideW()),
            "kernel": (o.FilterHeight(), o.FilterWidth()),
            "activation": _ACTIVATIONS[o.FusedActivationFunction()],
        }
    if name == "ADD":
        return {"activation": _ACTIVATIONS[read(tflite.AddOptions).FusedActivationFunction()]}
    if name == "FULLY_CONNECTED":
        o = read(tflite.FullyConnectedOptions)
        return {"activation": _ACTIVATIONS[o.FusedActivationFunction()], "keep_dims": bool(o.KeepNumDims())}
    if name == "CONCATENATION":
        o = read(tflite.ConcatenationOptions)
        return {"axis": o.Axis(), "activation": _ACTIVATIONS[o.FusedActivationFunction()]}
    if name == "RESIZE_BILINEAR":
        o = read(tflite.ResizeBilinearOptions)
        return {"align_corners": bool(o.AlignCorners()), "half_pixel_centers": bool(o.HalfPixelCenters())}
    if name == "MEAN":
        return {"keep_dims": bool(read(tflite.ReducerOptions).KeepDims())}
    if name == "DEPTH_TO_SPACE":
        return {"block": read(tflite.DepthToSpaceOptions).BlockSize()}
    if name == "RESHAPE":
        o = read(tflite.ReshapeOptions)
        return {"shape": tuple(int(s) for s in o.NewShapeAsNumpy())} if o.NewShapeLength() else {}
    return {}


def _index_vector(metadata, which: str) -> np.ndarray:
    """A sparse dimension's array_segments or array_indices (a union of int32/uint16/uint8 vectors)."""
    import tflite

    kind = getattr(metadata, f"Array{which}Type")()
    table = getattr(metadata, f"Array{which}")()
    cls = {1: tflite.Int32Vector, 2: tflite.Uint16Vector, 3: tflite.Uint8Vector}[kind]
    vec = cls()
    vec.Init(table.Bytes, table.Pos)
    return vec.ValuesAsNumpy().astype(np.int64)


def densify(values: np.ndarray, shape: tuple[int, ...], sparsity) -> np.ndarray:
    """The dense (shape) array of a tflite sparse tensor's stored ``values`` (TACO-style
    dimension metadata: DENSE or SPARSE_CSR per traversed dimension; block maps unsupported)."""
    order = [int(d) for d in sparsity.TraversalOrderAsNumpy()]
    if sparsity.BlockMapLength() or len(order) != len(shape):
        raise NotImplementedError("tflite: block-sparse tensors are not supported")
    dense = np.zeros(shape, values.dtype)
    metas = [sparsity.DimMetadata(i) for i in range(sparsity.DimMetadataLength())]
    # walk the traversal order level by level, vectorized: each level holds every stored
    # element's position in the next level's storage and its coordinates so far (n, depth)
    pos, coords = np.zeros(1, np.int64), np.zeros((1, 0), np.int64)
    for meta in metas:
        if meta.Format() == 0:  # DENSE
            size = meta.DenseSize()
            inner = np.tile(np.arange(size), len(pos))
            pos = (pos[:, None] * size + np.arange(size)).ravel()
            coords = np.column_stack([np.repeat(coords, size, axis=0), inner])
        else:  # SPARSE_CSR
            segments, indices = _index_vector(meta, "Segments"), _index_vector(meta, "Indices")
            counts = segments[pos + 1] - segments[pos]
            first = np.repeat(segments[pos] - (np.cumsum(counts) - counts), counts)
            pos = np.arange(int(counts.sum())) + first
            coords = np.column_stack([np.repeat(coords, counts, axis=0), indices[pos]])
    index = [None] * len(shape)
    for depth, dim in enumerate(order):
        index[dim] = coords[:, depth]
    dense[tuple(index)] = values[pos]
    return dense


def read_tflite(path: str | Path) -> Graph:
    """Parse a tflite file into a Graph (constant-only DEQUANTIZE/DENSIFY folded into float32
    constants). Raises ValueError for a file that is not a single-subgraph tflite model."""
    import tflite

    data = Path(path).read_bytes()
    if len(data) < 8 or data[4:8] != b"TFL3":
        raise ValueError(f"{path}: not a tflite model (no TFL3 identifier)")
    model = tflite.Model.GetRootAsModel(data, 0)
    if model.SubgraphsLength() != 1:
        raise ValueError(f"{path}: {model.SubgraphsLength()} subgraphs, expected 1")
    g = model.Subgraphs(0)
    names = _builtin_names()
    shapes, tensor_names, constants, sparse = [], [], {}, {}
    for i in range(g.TensorsLength()):
        t = g.Tensors(i)
        shape = tuple(int(s) for s in t.ShapeAsNumpy()) if t.ShapeLength() else ()
        shapes.append(shape)
        tensor_names.append(t.Name().decode())
        buf = model.Buffers(t.Buffer())
        if buf is not None and buf.DataLength():
            raw = np.frombuffer(buf.DataAsNumpy().tobytes(), _DTYPES[t.Type()])
            if t.Sparsity() is not None:
                sparse[i] = (raw, t.Sparsity())
            else:
                constants[i] = raw.reshape(shape)
    operators = []
    for i in range(g.OperatorsLength()):
        op = g.Operators(i)
        code = model.OperatorCodes(op.OpcodeIndex())
        name = names.get(max(code.BuiltinCode(), code.DeprecatedBuiltinCode()), "CUSTOM")
        ins = [int(op.Inputs(j)) for j in range(op.InputsLength())]
        outs = [int(op.Outputs(j)) for j in range(op.OutputsLength())]
        if name == "DENSIFY":
            raw, sparsity = sparse.pop(ins[0])
            constants[outs[0]] = densify(raw, shapes[outs[0]], sparsity)
            continue
        if name == "DEQUANTIZE" and ins[0] in constants:
            constants[outs[0]] = constants.pop(ins[0]).astype(np.float32)
            continue
        if name in _FOLDED:
            raise NotImplementedError(f"{path}: {name} of a non-constant tensor")
        operators.append(Operator(name, ins, outs, _options(op, name)))
    for i, arr in constants.items():
        if arr.dtype == np.float16:
            constants[i] = arr.astype(np.float32)
    ins = [int(g.Inputs(j)) for j in range(g.InputsLength())]
    outs = [int(g.Outputs(j)) for j in range(g.OutputsLength())]
    return Graph(shapes, tensor_names, constants, operators, ins, outs)
