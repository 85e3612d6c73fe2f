"""Run a tflite Graph (tflite.py) in torch, batched: 4-D activations are held NCHW (torch's
fast layout) and every op maps tflite's NHWC semantics onto it, so outputs equal the tflite
reference interpreter's up to float rounding. Supports the ops of the BlazePose detector,
landmark (lite/full/heavy), palm and hand models; anything else fails at load, by name."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from .tflite import Graph, read_tflite

SUPPORTED = {
    "CONV_2D", "DEPTHWISE_CONV_2D", "ADD", "PAD", "MAX_POOL_2D", "RESIZE_BILINEAR", "DEPTH_TO_SPACE",
    "RESHAPE", "CONCATENATION", "LOGISTIC", "MEAN", "FULLY_CONNECTED", "PRELU",
}  # fmt: skip
#: the memory layout of 4-D activations and weights: NCHW by shape, NHWC in memory (tflite's own
#: order), where torch's CPU convolutions skip a reorder per call: 1.6-2x faster on BlazePose
CHANNELS_LAST = torch.channels_last
#: an NHWC axis -> the NCHW axis holding it
_NCHW_AXIS = {0: 0, 1: 2, 2: 3, 3: 1}


def _activate(x: torch.Tensor, activation: str | None) -> torch.Tensor:
    """A fused activation, in place (every op's output is a fresh tensor)."""
    if activation == "relu":
        return x.clamp_(min=0.0)
    if activation == "relu6":
        return x.clamp_(0.0, 6.0)
    return x


def _same_pads(size: int, kernel: int, stride: int, dilation: int = 1) -> tuple[int, int]:
    """tflite/TF 'SAME' padding of one spatial axis: (before, after); the odd pixel goes after."""
    effective = (kernel - 1) * dilation + 1
    out = -(-size // stride)
    total = max((out - 1) * stride + effective - size, 0)
    return total // 2, total - total // 2


def _to_nhwc(x: torch.Tensor) -> torch.Tensor:
    return x.permute(0, 2, 3, 1) if x.dim() == 4 else x


class TfliteNetwork(torch.nn.Module):
    """A tflite model as a torch module: ``forward(images)`` takes (N, H, W, C) float32 (the
    model's own input layout) and returns its outputs in the model's order, NHWC where 4-D."""

    def __init__(self, graph: Graph):
        super().__init__()
        unknown = sorted({op.name for op in graph.operators} - SUPPORTED)
        if unknown:
            raise NotImplementedError(f"tflite ops not supported: {', '.join(unknown)}")
        self.graph = graph
        self._consts: dict[int, torch.Tensor] = {}
        for i, arr in graph.constants.items():
            self._consts[i] = torch.from_numpy(np.array(arr, copy=True))
        self._weights = {}  # per op index: prepared torch weights (NCHW layouts)
        for k, op in enumerate(graph.operators):
            self._weights[k] = self._prepare(op)
        self._conv_pads, self._skipped = self._fold_pads()

    def _fold_pads(self) -> tuple[dict[int, tuple[int, tuple[int, int]]], set[int]]:
        """Explicit spatial zero PADs, symmetric on each axis and read by 'valid' convolutions
        alone, folded into those convolutions: ({convolution's op index: (the PAD's input, the
        padding)}, the PADs' op indices, never run). The convolution pads instead, and the padded
        copy is never made (a copy of the whole activation: ~10 % of the landmark model's time)."""
        readers: dict[int, list[int]] = {}
        for k, op in enumerate(self.graph.operators):
            for i in op.inputs:
                readers.setdefault(i, []).append(k)
        folded, skipped = {}, set()
        for index, op in enumerate(self.graph.operators):
            if op.name != "PAD" or op.outputs[0] in self.graph.outputs:
                continue
            p = self._const(op.inputs[1])
            if p is None or p.numel() != 8:
                continue
            (n0, n1), (top, bottom), (left, right), (c0, c1) = p.reshape(4, 2).tolist()
            users = [self.graph.operators[j] for j in readers.get(op.outputs[0], [])]
            if (n0, n1, c0, c1) != (0, 0, 0, 0) or top != bottom or left != right or not users:
                continue
            if all(u.name in ("CONV_2D", "DEPTHWISE_CONV_2D") and u.options["padding"] == "valid"
                   and u.inputs[0] == op.outputs[0] for u in users):  # fmt: skip
                for j in readers[op.outputs[0]]:
                    folded[j] = (op.inputs[0], (top, left))
                skipped.add(index)
        return folded, skipped

    @classmethod
    def from_file(cls, path) -> TfliteNetwork:
        return cls(read_tflite(path)).eval()

    def _const(self, index: int) -> torch.Tensor | None:
        return self._consts.get(index) if index >= 0 else None

    def _prepare(self, op) -> tuple:
        """Constant weights in torch's layout for one op (kept in order, used by forward)."""
        w = self._const(op.inputs[1]) if len(op.inputs) > 1 else None
        b = self._const(op.inputs[2]) if len(op.inputs) > 2 else None
        if op.name == "CONV_2D":
            return (w.permute(0, 3, 1, 2).contiguous(memory_format=CHANNELS_LAST), b)  # OHWI -> OIHW
        if op.name == "DEPTHWISE_CONV_2D":
            return (w.permute(3, 0, 1, 2).contiguous(memory_format=CHANNELS_LAST), b)  # 1HW(C*M) -> (C*M)1HW
        if op.name == "PRELU":
            return (w.reshape(-1, 1, 1) if w.dim() == 3 else w,)  # (1, 1, C) -> (C, 1, 1)
        if op.name == "FULLY_CONNECTED":
            return (w, b)
        return ()

    def _spatial_pad(self, x: torch.Tensor, op, kernel, fill: float = 0.0) -> torch.Tensor:
        if op.options["padding"] != "same":
            return x
        (sh, sw), (dh, dw) = op.options["stride"], op.options.get("dilation", (1, 1))
        top, bottom = _same_pads(x.shape[2], kernel[0], sh, dh)
        left, right = _same_pads(x.shape[3], kernel[1], sw, dw)
        if top == bottom == left == right == 0:
            return x
        return F.pad(x, (left, right, top, bottom), value=fill)

    def _run(self, k: int, op, values: dict[int, torch.Tensor]) -> torch.Tensor:  # noqa: C901, PLR0911, PLR0912
        x = values.get(op.inputs[0])  # None: a folded PAD's output (_fold_pads)
        opts = op.options
        if op.name in ("CONV_2D", "DEPTHWISE_CONV_2D"):
            w, b = self._weights[k]
            padding = 0
            if k in self._conv_pads:  # its PAD folded in (_fold_pads)
                source, padding = self._conv_pads[k]
                x = values[source]
            elif opts["padding"] == "same":
                stride, dilation = opts["stride"], opts["dilation"]
                pads = [_same_pads(x.shape[2 + a], w.shape[2 + a], stride[a], dilation[a]) for a in (0, 1)]
                if all(p[0] == p[1] for p in pads):  # symmetric: let the convolution pad
                    padding = (pads[0][0], pads[1][0])
                else:
                    x = self._spatial_pad(x, op, w.shape[2:])
            groups = x.shape[1] if op.name == "DEPTHWISE_CONV_2D" else 1
            y = F.conv2d(x, w, b, stride=opts["stride"], padding=padding, dilation=opts["dilation"], groups=groups)
            return _activate(y, opts["activation"])
        if op.name == "ADD":
            other = values.get(op.inputs[1])
            if other is None:
                other = self._const(op.inputs[1])
                other = other.reshape(-1, 1, 1) if x.dim() == 4 and other.dim() >= 1 else other
            return _activate(x + other, opts["activation"])
        if op.name == "PAD":
            p = self._const(op.inputs[1]).tolist()  # NHWC [[before, after]] * 4
            if x.dim() == 4:
                return F.pad(x, (*p[2], *p[1], *p[3]))
            return F.pad(x, tuple(v for pair in reversed(p) for v in pair))
        if op.name == "MAX_POOL_2D":
            x = self._spatial_pad(x, op, opts["kernel"], fill=float("-inf"))
            return _activate(F.max_pool2d(x, opts["kernel"], opts["stride"]), opts["activation"])
        if op.name == "RESIZE_BILINEAR":
            size = tuple(int(s) for s in self._const(op.inputs[1]).tolist())
            if opts["align_corners"]:
                return F.interpolate(x, size=size, mode="bilinear", align_corners=True)
            if not opts["half_pixel_centers"]:
                raise NotImplementedError("RESIZE_BILINEAR without half-pixel centres")
            return F.interpolate(x, size=size, mode="bilinear", align_corners=False)
        if op.name == "DEPTH_TO_SPACE":
            r = opts["block"]
            n, c, h, w = x.shape
            x = x.reshape(n, r, r, c // (r * r), h, w).permute(0, 3, 4, 1, 5, 2)  # NHWC depth order
            return x.reshape(n, c // (r * r), h * r, w * r)
        if op.name == "RESHAPE":
            shape = list(opts.get("shape") or self._const(op.inputs[1]).tolist())
            shape[0] = x.shape[0] if shape[0] in (1, -1) else shape[0]  # the batch travels
            y = _to_nhwc(x).reshape(shape)
            return y.permute(0, 3, 1, 2) if y.dim() == 4 else y
        if op.name == "CONCATENATION":
            parts = [values[i] if i in values else self._const(i) for i in op.inputs]
            axis = opts["axis"] % x.dim()
            axis = _NCHW_AXIS[axis] if x.dim() == 4 else axis
            return _activate(torch.cat(parts, dim=axis), opts["activation"])
        if op.name == "LOGISTIC":
            return torch.sigmoid(x)
        if op.name == "MEAN":
            axes = [int(a) % x.dim() for a in np.atleast_1d(self._const(op.inputs[1]).numpy())]
            axes = [_NCHW_AXIS[a] for a in axes] if x.dim() == 4 else axes
            y = x.mean(dim=axes, keepdim=True)
            if opts["keep_dims"]:
                return y
            return _to_nhwc(y).reshape([s for i, s in enumerate(_to_nhwc(y).shape) if i not in
                                        [{0: 0, 2: 1, 3: 2, 1: 3}[a] for a in axes]])  # fmt: skip
        if op.name == "FULLY_CONNECTED":
            w, b = self._weights[k]
            x = _to_nhwc(x).reshape(x.shape[0], -1)
            return _activate(F.linear(x, w, b), opts["activation"])
        if op.name == "PRELU":
            (alpha,) = self._weights[k]
            return torch.where(x >= 0, x, x * alpha)
        raise NotImplementedError(op.name)  # SUPPORTED guards this

    @torch.inference_mode()
    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        x = images.permute(0, 3, 1, 2) if images.dim() == 4 else images
        values = {self.graph.inputs[0]: x.contiguous(memory_format=CHANNELS_LAST) if x.dim() == 4 else x.contiguous()}
        for k, op in enumerate(self.graph.operators):
            if k not in self._skipped:
                values[op.outputs[0]] = self._run(k, op, values)
        return [_to_nhwc(values[i]) for i in self.graph.outputs]

    def _apply(self, fn, recurse=True):  # .to(device) moves the op weights and folded constants
        super()._apply(fn, recurse)
        self._weights = {k: tuple(fn(t) if isinstance(t, torch.Tensor) else t for t in ws)
                         for k, ws in self._weights.items()}  # fmt: skip
        self._consts = {i: fn(t) if t.is_floating_point() else t for i, t in self._consts.items()}
        return self
