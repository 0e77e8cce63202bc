"""ONNX export of a :class:`SegModel`, checked against PyTorch with onnxruntime.

The graph takes ``images``: ``(B, 3, H, W) float32`` RGB pixel values 0-255 (normalization, padding
and the logits resize are inside), at the fixed ``H x W`` given at export; the batch is dynamic. It
returns ``logits``: ``(B, C, H, W) float32`` and ``labels``: ``(B, H, W) uint8``, their argmax over
classes (first maximum, as numpy's) computed in the graph: ask onnxruntime for ``labels`` alone and the
logits never leave it (no full-resolution float copy, no strided numpy argmax over axis 1; effect in
benchmarks/results/pipeline_segment_video.md). Metadata (``classes``, ``height``, ``width``, ``model``,
``input_scale``) are stored in the ONNX file's ``metadata_props``. A SegFormer is exported with its decode head fused and
its activations channels-last (:func:`seg.models.fuse_for_inference`: the same function, no 4C-channel
concatenation, onnxruntime's fast layouts); :func:`check_onnx` compares the graph with the model as
trained.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

from seg.models import SegModel, fuse_for_inference

#: bumped when the exported graph changes, so cached exports are redone
GRAPH_VERSION = "6"


class _WithLabels(torch.nn.Module):
    """The exported function: logits and their argmax labels."""

    def __init__(self, model: torch.nn.Module):
        super().__init__()
        self.model = model

    def forward(self, images: torch.Tensor):
        logits = self.model(images)
        return logits, logits.argmax(1).to(torch.uint8)


def _cpu_copy(model: SegModel) -> SegModel:
    """``model`` in eval mode on the CPU, as a copy when it is elsewhere or training (``.cpu()`` and
    ``.eval()`` work in place: an export would leave a caller's CUDA model on the CPU)."""
    import copy

    if model.device.type == "cpu" and not model.training:
        return model
    return copy.deepcopy(model).cpu().eval()


def export_onnx(model: SegModel, path: str | os.PathLike, height: int, width: int, opset: int = 17) -> Path:
    """Write ``model`` as ONNX to ``path`` (atomically) for inputs of ``height x width``."""
    import onnx

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    m = fuse_for_inference(_cpu_copy(model))  # the caller's model stays on its device and in its mode
    dummy = torch.rand(2, 3, height, width) * 255
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                # the wrapper in eval mode: the exporter restores the wrapper's mode afterwards, recursively, and
                # a fresh wrapper's is training, which set the caller's model to training (BatchNorm on batch stats)
                _WithLabels(m).eval(), (dummy,), tmp, dynamo=False, input_names=["images"], output_names=["logits", "labels"],
                dynamic_axes={"images": {0: "batch"}, "logits": {0: "batch"}, "labels": {0: "batch"}}, opset_version=opset,
                do_constant_folding=True,
            )
        proto = onnx.load(tmp)
        # the declared shapes, as the graph computes them (the tracer's symbolic inference names some
        # spatial sizes 'batch' or leaves them symbolic; tools that trust the declaration would misread them)
        shapes = {"images": ("batch", 3, height, width), "logits": ("batch", len(model.classes), height, width),
                  "labels": ("batch", height, width)}
        for vi in list(proto.graph.input) + list(proto.graph.output):
            if vi.name in shapes:
                dims = vi.type.tensor_type.shape.dim
                del dims[:]
                for d in shapes[vi.name]:
                    dim = dims.add()
                    if isinstance(d, str):
                        dim.dim_param = d
                    else:
                        dim.dim_value = d
        meta = {"classes": json.dumps(list(model.classes)), "height": str(height), "width": str(width),
                "model": model.name, "input": "RGB float32 0-255, (B, 3, H, W)", "input_scale": repr(model.input_scale),
                "downscale": model.downscale,
                "graph_version": GRAPH_VERSION}
        for k, v in meta.items():
            entry = proto.metadata_props.add()
            entry.key, entry.value = k, v
        onnx.checker.check_model(proto)
        onnx.save(proto, tmp)
        from localize.formats import _umask

        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; other tools and users read the graph
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def onnx_session(path: str | os.PathLike, threads: int | None = None, providers: list[str] | None = None):
    """An onnxruntime ``InferenceSession`` on ``providers`` (default: CUDA first when available)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    if threads:
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
    if providers is None:
        avail = ort.get_available_providers()
        providers = [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in avail]
    return ort.InferenceSession(str(path), sess_options=opts, providers=providers)


def check_onnx(model: SegModel, path: str | os.PathLike, height: int, width: int, batch: int = 2,
               seed: int = 0, atol: float = 1e-3, providers: list[str] | None = None) -> dict:
    """Run random images through PyTorch and onnxruntime (on ``providers``: those the graph will run
    on, so a ``--device cpu`` export is not checked on a GPU); raise if the logits or labels disagree.

    Returns ``{"max_abs_diff", "label_agreement"}``.
    """
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 256, (batch, 3, height, width)).astype(np.float32)
    with torch.inference_mode():
        ref = _cpu_copy(model)(torch.from_numpy(x)).numpy()
    out, labels = onnx_session(path, providers=providers).run(["logits", "labels"], {"images": x})
    if labels.dtype != np.uint8 or not np.array_equal(labels, out.argmax(1)):
        raise ValueError(f"{path}: the graph's labels are not the argmax of its logits")
    if out.shape != ref.shape:
        raise ValueError(f"{path}: ONNX logits have shape {out.shape}, expected {ref.shape} as PyTorch")
    diff = float(np.abs(out - ref).max())
    # relative to the logits' own scale (an untrained model's are ~1e-3: an absolute 1e-3 would pass anything)
    allowed = atol * max(float(np.abs(ref).max()), 1e-6)
    agree = float((out.argmax(1) == ref.argmax(1)).mean())
    if diff > allowed:
        raise ValueError(f"{path}: ONNX logits differ from PyTorch by {diff:.3g} (allowed {allowed:.3g}: "
                         f"{atol:g} of the largest logit)")
    # the labels may differ only where two logits are within that tolerance of each other
    top2 = np.sort(ref, axis=1)[:, -2:]
    near = (top2[:, 1] - top2[:, 0]) <= 2 * allowed
    flips = (out.argmax(1) != ref.argmax(1)) & ~near
    if flips.any():
        raise ValueError(f"{path}: ONNX labels differ from PyTorch's at {int(flips.sum())} pixel(s) where the logits "
                         f"are not tied (label agreement {agree:.4%})")
    return {"max_abs_diff": diff, "label_agreement": agree}
