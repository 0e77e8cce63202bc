"""Model registry, ``build_model`` and the self-describing :class:`SegModel` wrapper.

``MODELS`` is a plain dict ``name -> builder``; a builder takes ``(ModelConfig, num_labels, classes,
arch)`` and returns ``(net, arch)``, where ``arch`` is a JSON-able description sufficient to rebuild the
net without any file (stored in the checkpoint). Nothing is downloaded: smp encoders are built with
``encoder_weights=None`` (weights from a local file only) and SegFormer from a ``SegformerConfig``
(or a local folder).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from localize.schema import ConfigError
from seg.config import ModelConfig

os.environ.setdefault("HF_HUB_OFFLINE", "1")


# --------------------------------------------------------------------------- weights files
def load_state_file(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """A state dict from ``.safetensors`` or a torch file, loaded with ``weights_only=True``."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: weights file not found")
    if p.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(p))
    try:
        state = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # a pickle with code objects, or not a torch file
        raise ValueError(f"{p}: cannot load as a weights-only torch state dict ({e})") from None
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise ValueError(f"{p}: expected a state dict (name -> tensor), got {type(state).__name__}")
    return state


# --------------------------------------------------------------------------- builders
class _UnetCore(nn.Module):
    """smp's U-Net, fed channels-last input: oneDNN then runs every convolution in that layout, its fast
    one on CPU (as cuDNN's is with fp16 on CUDA). The parameters keep the default layout, so state dicts
    save as they are.

    Faster on CPU in training and inference than contiguous input (``benchmarks/results/seg_throughput.md``,
    which times both); the same logits up to float rounding.
    """

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net
        self.channels_last = True  # False: contiguous input (benchmarks/seg_throughput.py's baseline)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.contiguous(memory_format=torch.channels_last) if self.channels_last else x.contiguous())

    def backbone(self) -> nn.Module:
        return self.net.encoder


class _SegformerCore(nn.Module):
    def __init__(self, net: nn.Module):
        super().__init__()
        if hasattr(net.decode_head, "linear_fuse") and not isinstance(net.decode_head, FactoredSegformerHead):
            net.decode_head = FactoredSegformerHead(net.decode_head)
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(pixel_values=x).logits  # (B, C, H/4, W/4)

    def backbone(self) -> nn.Module:
        return self.net.segformer


def _build_unet(cfg: ModelConfig, num_labels: int, classes: Sequence[str], arch: Optional[dict]):
    import segmentation_models_pytorch as smp

    arch = dict(arch) if arch else {
        "encoder_name": cfg.encoder,
        "encoder_depth": cfg.encoder_depth,
        "decoder_channels": list(cfg.decoder_channels),
    }
    from_checkpoint = bool(arch.pop("_from_checkpoint", False))
    if arch["encoder_name"] not in smp.encoders.get_encoder_names():
        raise ConfigError(f"model.encoder: got {arch['encoder_name']!r}, expected a segmentation-models-pytorch encoder "
                          "(e.g. vgg16, vgg16_bn, resnet34; smp.encoders.get_encoder_names() lists them)")
    net = smp.Unet(encoder_weights=None, in_channels=3, classes=num_labels, **arch)
    if cfg.encoder_weights and not from_checkpoint:
        state = load_state_file(cfg.encoder_weights)
        try:
            net.encoder.load_state_dict(state)
        except RuntimeError as e:
            raise ValueError(f"{cfg.encoder_weights}: does not fit encoder {cfg.encoder!r} (model.encoder_weights): {e}") from None
    return _UnetCore(net), arch


def _build_unet_vgg16(cfg: ModelConfig, num_labels: int, classes: Sequence[str], arch: Optional[dict]):
    name = (arch or {}).get("encoder_name", cfg.encoder)
    if name not in ("vgg16", "vgg16_bn"):
        raise ValueError(f"model.encoder: {name!r}, expected 'vgg16' or 'vgg16_bn' for unet_vgg16")
    return _build_unet(cfg, num_labels, classes, arch)


def _build_segformer(cfg: ModelConfig, num_labels: int, classes: Sequence[str], arch: Optional[dict]):
    from transformers import SegformerConfig, SegformerForSemanticSegmentation

    id2label = {i: c for i, c in enumerate(classes)}
    label2id = {c: i for i, c in enumerate(classes)}
    if arch is not None:
        hf = SegformerConfig(**arch)
        net = SegformerForSemanticSegmentation(hf)
    elif cfg.pretrained:
        folder = Path(cfg.pretrained)
        if not (folder / "config.json").is_file():
            raise FileNotFoundError(f"{folder}: model.pretrained must be a local folder with config.json and weights")
        net = SegformerForSemanticSegmentation.from_pretrained(
            str(folder), num_labels=num_labels, id2label=id2label, label2id=label2id,
            ignore_mismatched_sizes=True, local_files_only=True,
        )
    else:
        a = cfg.segformer
        hf = SegformerConfig(
            num_labels=num_labels, id2label=id2label, label2id=label2id,
            hidden_sizes=list(a.hidden_sizes), depths=list(a.depths), num_attention_heads=list(a.num_attention_heads),
            sr_ratios=list(a.sr_ratios), decoder_hidden_size=a.decoder_hidden_size,
            drop_path_rate=a.drop_path_rate, classifier_dropout_prob=a.classifier_dropout_prob,
            semantic_loss_ignore_index=255,
        )
        net = SegformerForSemanticSegmentation(hf)
    keys = ("num_labels", "id2label", "label2id", "hidden_sizes", "depths", "num_attention_heads", "sr_ratios",
            "patch_sizes", "strides", "mlp_ratios", "decoder_hidden_size", "drop_path_rate",
            "classifier_dropout_prob", "hidden_act", "layer_norm_eps", "num_channels", "num_encoder_blocks",
            "semantic_loss_ignore_index", "reshape_last_stage")
    d = net.config.to_dict()
    out = {k: d[k] for k in keys if k in d}
    out["id2label"] = {str(k): v for k, v in out.get("id2label", {}).items()}
    return _SegformerCore(net), out


class FactoredSegformerHead(nn.Module):
    """The SegFormer all-MLP decode head, computed in an order that costs a fraction of the original's.

    The original projects each stage to ``C`` channels, upsamples the four maps to 1/4 resolution,
    concatenates them (4C channels) and mixes them with a 1x1 conv (4C -> C) at 1/4 resolution: most
    of a small SegFormer's step. Projection and the fuse conv's slice of a stage are linear, and
    bilinear upsampling is linear per channel and keeps constants, so this head composes the two
    into one 1x1 conv per stage (``fuse slice @ projection``, recomposed from the same parameters at
    every forward, so it trains), applies it at the stage's own resolution, then upsamples and sums.
    Batch norm, ReLU, dropout and the classifier follow as in the original. The submodules keep the
    original's names, so state dicts, checkpoints and pretrained weights load unchanged; the output
    equals the original's up to float rounding, in training and in eval mode (tests compare logits
    and gradients). Training and eager inference speed against the original:
    ``benchmarks/results/seg_throughput.md``. For inference, :class:`FusedSegformerHead` also folds
    the batch norm.
    """

    def __init__(self, head: nn.Module):
        super().__init__()
        self.config = head.config
        self.linear_projections = head.linear_projections
        self.linear_fuse = head.linear_fuse
        self.batch_norm = head.batch_norm
        self.activation = head.activation
        self.dropout = head.dropout
        self.classifier = head.classifier

    def forward(self, encoder_hidden_states, **kwargs) -> torch.Tensor:
        n, c = len(self.linear_projections), self.config.decoder_hidden_size
        wf = self.linear_fuse.weight[:, :, 0, 0]  # (C, n C), stages concatenated in reverse order

        def project(i: int, x: torch.Tensor) -> torch.Tensor:
            wfi, mlp = wf[:, (n - 1 - i) * c : (n - i) * c], self.linear_projections[i]
            return F.conv2d(x, (wfi @ mlp.proj.weight)[:, :, None, None], wfi @ mlp.proj.bias)

        acc = _sum_of_upsampled(encoder_hidden_states, project, self.config.reshape_last_stage)
        return self.classifier(self.dropout(self.activation(self.batch_norm(acc.contiguous()))))


def _sum_of_upsampled(encoder_hidden_states, project: Callable, reshape_last_stage) -> torch.Tensor:
    """sum_i upsample(project(i, stage_i)) at stage 0's resolution (bilinear, as the original head)."""
    size = encoder_hidden_states[0].shape[2:]
    acc = None
    for i, x in enumerate(encoder_hidden_states):
        if reshape_last_stage is False and x.ndim == 3:  # as the original head
            side = int(x.shape[1] ** 0.5)
            x = x.reshape(x.shape[0], side, side, -1).permute(0, 3, 1, 2).contiguous()
        y = project(i, x)
        if y.shape[2:] != size:
            y = F.interpolate(y, size=size, mode="bilinear", align_corners=False)
        acc = y if acc is None else acc + y
    return acc


class FusedSegformerHead(nn.Module):
    """Inference-only SegFormer all-MLP decode head: the same output with less work.

    The original head projects each stage to ``C`` channels (linear), upsamples to 1/4 resolution,
    concatenates the four maps (4C channels), mixes them with a 1x1 conv (4C -> C), then batch norm
    (eval: per-channel affine), ReLU and the classifier. Projection, the fuse conv's slice of each
    stage and the batch norm are all linear, and bilinear upsampling is linear per channel and
    keeps constants, so the composition is one 1x1 conv per stage *at the stage's own resolution*,
    upsampled and summed, plus one bias: no 4C-channel concatenation, no 4C -> C conv at 1/4
    resolution. Equal to the original up to float rounding (tests compare the logits).
    """

    def __init__(self, head: nn.Module):
        super().__init__()
        cfg = head.config
        n, c = len(head.linear_projections), cfg.decoder_hidden_size
        with torch.no_grad():
            wf = head.linear_fuse.weight[:, :, 0, 0].float()  # (C, n C), stages concatenated in reverse
            bn = head.batch_norm
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            bias = bn.bias - scale * bn.running_mean
            self.proj = nn.ModuleList()
            for i, mlp in enumerate(head.linear_projections):
                j = n - 1 - i
                wfi = wf[:, j * c : (j + 1) * c]
                conv = nn.Conv2d(mlp.proj.in_features, c, kernel_size=1, bias=False)
                conv.weight.copy_((scale[:, None] * (wfi @ mlp.proj.weight))[:, :, None, None])
                bias = bias + scale * (wfi @ mlp.proj.bias)
                self.proj.append(conv)
        self.register_buffer("bias", bias.detach().view(1, c, 1, 1))
        self.classifier = head.classifier
        self.reshape_last_stage = cfg.reshape_last_stage

    def forward(self, encoder_hidden_states, **kwargs) -> torch.Tensor:
        acc = _sum_of_upsampled(encoder_hidden_states, lambda i, x: self.proj[i](x), self.reshape_last_stage)
        return self.classifier(torch.relu(acc + self.bias))


def _conv_out_size(conv: nn.Conv2d, x: torch.Tensor) -> tuple:
    """The spatial size of ``conv(x)``, from ``x``'s size and the conv's geometry (PyTorch's formula)."""
    return tuple((x.shape[2 + i] + 2 * conv.padding[i] - conv.dilation[i] * (conv.kernel_size[i] - 1) - 1)
                 // conv.stride[i] + 1 for i in range(2))


class _SequenceConvNHWC(nn.Module):
    """A SegFormer conv that reads and writes token sequences ``(B, H W, C)`` (the Mix-FFN's depthwise
    conv, attention's sequence reduction) through 4-D channels-last permutes instead of the original's
    3-D ``transpose(1, 2)`` + reshape: the same values, but onnxruntime folds 4-D NHWC <-> NCHW
    permutes next to a conv into its blocked-layout reorders, so the transposes cost nothing."""

    def __init__(self, conv: nn.Conv2d, norm: Optional[nn.Module] = None):
        super().__init__()
        self.conv, self.norm = conv, norm

    def forward(self, x: torch.Tensor, height: int, width: int) -> torch.Tensor:
        b, _, c = x.shape
        y = self.conv(x.reshape(b, height, width, c).permute(0, 3, 1, 2))
        # the channels from the conv, not from y's shape: in the ONNX graph a Shape of the conv's output
        # made onnxruntime reorder the whole blocked-layout tensor back to NCHW only to read its shape
        y = y.permute(0, 2, 3, 1).reshape(b, -1, self.conv.out_channels)
        return self.norm(y) if self.norm is not None else y


class ChannelsLastSegformer(nn.Module):
    """Inference-only SegFormer core (``x (B, 3, H, W)`` -> logits ``(B, C, H/4, W/4)``) that keeps the
    activations channels-last from end to end; the fused decode head (:class:`FusedSegformerHead`)
    runs as per-pixel matrix products on ``(B, h, w, C)`` maps.

    Same parameters and logits as the trained net up to float rounding (tests compare them); only the
    memory layout differs. Both inference backends run it. In the ONNX export, onnxruntime's bilinear
    Resize is several times faster on channels-last maps than on NCHW ones (the decode head's three
    upsamplings to 1/4 resolution were a fifth of the graph's time) and the conv-side transposes fold
    into its layout reorders; PyTorch eager gains too. ``benchmarks/results/pipeline_segment_video.md``
    times it against the model as trained.
    """

    def __init__(self, net: nn.Module, head: "FusedSegformerHead"):
        super().__init__()
        self.stages = net.segformer.stages
        for stage in self.stages:
            for block in stage.blocks:
                att, mlp = block.attention, block.mlp
                if hasattr(att, "sequence_reduction"):
                    sr = att.sequence_reduction
                    att.sequence_reduction = _SequenceConvNHWC(sr.sequence_reduction, sr.layer_norm)
                mlp.dwconv = _SequenceConvNHWC(mlp.dwconv.dwconv)
        self.head = head

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        maps = []
        for stage in self.stages:
            proj = stage.patch_embeddings.proj
            e = proj(x)
            b, c, h, w = x.shape[0], proj.out_channels, *_conv_out_size(proj, x)  # not e.shape: see _SequenceConvNHWC
            s = stage.patch_embeddings.layer_norm(e.permute(0, 2, 3, 1).reshape(b, h * w, c))
            for block in stage.blocks:
                s = block(s, h, w)
            s = stage.layer_norm(s).reshape(b, h, w, c)
            maps.append(s)
            x = s.permute(0, 3, 1, 2)
        size = maps[0].shape[1:3]
        acc = None
        for m, proj in zip(maps, self.head.proj):
            y = F.linear(m, proj.weight[:, :, 0, 0])
            if y.shape[1:3] != size:
                y = F.interpolate(y.permute(0, 3, 1, 2), size=size, mode="bilinear", align_corners=False)
                y = y.permute(0, 2, 3, 1)
            acc = y if acc is None else acc + y
        cls = self.head.classifier
        z = F.linear(torch.relu(acc + self.head.bias.view(-1)), cls.weight[:, :, 0, 0], cls.bias)
        return z.permute(0, 3, 1, 2)

    def backbone(self) -> nn.Module:
        return self.stages


def fuse_for_inference(model: "SegModel") -> "SegModel":
    """``model`` prepared for inference and export, in eval mode: a SegFormer becomes a copy with the fused
    decode head (:class:`FusedSegformerHead`) in a channels-last core (:class:`ChannelsLastSegformer`),
    which cannot train; any other model is ``model`` itself, switched to eval mode (not a copy)."""
    net = getattr(model.core, "net", None)
    head = getattr(net, "decode_head", None)
    if head is None or not hasattr(head, "linear_fuse"):
        return model.eval()
    import copy

    fused = copy.deepcopy(model).eval()
    net = fused.core.net
    fused.core = ChannelsLastSegformer(net, FusedSegformerHead(net.decode_head)).to(model.device).eval()
    return fused


#: model name -> builder(cfg, num_labels, classes, arch) -> (core module, arch dict)
MODELS: dict[str, Callable] = {
    "unet_vgg16": _build_unet_vgg16,
    "unet": _build_unet,
    "segformer_b0": _build_segformer,
}


# --------------------------------------------------------------------------- wrapper
def _shrink(x: torch.Tensor, hs: int, ws: int, mode: str, scale: float) -> torch.Tensor:
    """``x`` resized to ``hs x ws`` for an ``input_scale`` of ``scale``. ``area`` (scale < 1): the mean of each
    k x k block, k = round(1 / scale), after a bilinear resize to ``k hs x k ws`` when the input is not
    that size already (a mild one, so it aliases little). Both keep pixel centres where bilinear puts
    them, and export to ONNX as Resize and AveragePool."""
    k = round(1 / scale) if mode == "area" and scale < 1 else 1
    if k < 2:
        return F.interpolate(x, size=(hs, ws), mode="bilinear", align_corners=False)
    if tuple(x.shape[-2:]) != (k * hs, k * ws):
        x = F.interpolate(x, size=(k * hs, k * ws), mode="bilinear", align_corners=False)
    return F.avg_pool2d(x, k)


class SegModel(nn.Module):
    """A segmentation network with its classes and normalization: a self-describing checkpoint.

    ``forward(images)``: images ``(B, 3, H, W)`` float pixel values 0-255 (RGB) -> logits
    ``(B, C, H, W)`` float. Normalizes with the stored mean/std (``normalize="image"``: by each image's
    own per-channel mean and std, plus 1 so that a flat image stays finite), pads bottom/right to a multiple of
    ``pad_multiple``, resizes the net's logits once (bilinear) to the padded size when they are
    smaller (SegFormer: H/4), and crops the padding away. With ``input_scale`` s != 1 the normalized
    input is first resized to ``round(s H) x round(s W)`` (``downscale``: ``area`` or ``bilinear``) and the
    single logits resize goes back to H x W.
    """

    def __init__(self, name: str, core: nn.Module, classes: Sequence[str], mean: Sequence[float],
                 std: Sequence[float], arch: dict, pad_multiple: int = 32, input_scale: float = 1.0,
                 normalize: str = "dataset", downscale: str = "bilinear"):
        super().__init__()
        self.name = name
        self.core = core
        self.classes = tuple(classes)
        self.arch = arch
        self.pad_multiple = int(pad_multiple)
        self.input_scale = float(input_scale)
        if normalize not in ("dataset", "image"):
            raise ValueError(f"normalize: {normalize!r}, expected 'dataset' or 'image'")
        self.normalize = normalize
        if downscale not in ("area", "bilinear"):
            raise ValueError(f"downscale: {downscale!r}, expected 'area' or 'bilinear'")
        self.downscale = downscale
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1))

    @property
    def num_classes(self) -> int:
        return len(self.classes)

    @property
    def device(self) -> torch.device:
        return self.mean.device

    def backbone(self) -> nn.Module:
        """The encoder (frozen in a ``freeze_backbone`` stage)."""
        return self.core.backbone()

    def forward(self, images: torch.Tensor, stride: int = 1) -> torch.Tensor:
        """Logits at the input size; with ``stride`` s > 1 (training loss) at 1/s of it: pixel (i, j)
        is the full-resolution pixel (s i + (s - 1) / 2, s j + (s - 1) / 2); H and W must divide by s."""
        x = images.to(self.mean.dtype)  # float32, or the weights' dtype under a *-true half / 64-bit precision
        if self.normalize == "image":
            m = x.mean(dim=(2, 3), keepdim=True)
            x = x - m
            x = x / ((x * x).mean(dim=(2, 3), keepdim=True).sqrt() + 1.0)
        else:
            x = (x - self.mean) / self.std
        h, w = int(x.shape[-2]), int(x.shape[-1])
        if stride > 1 and (h % stride or w % stride):
            raise ValueError(f"forward: input {h}x{w} is not a multiple of stride {stride}")
        hs, ws = h, w
        if self.input_scale != 1.0:
            hs, ws = max(1, round(h * self.input_scale)), max(1, round(w * self.input_scale))
            x = _shrink(x, hs, ws, self.downscale, self.input_scale)
        m = self.pad_multiple
        ph, pw = (-hs) % m, (-ws) % m
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph))
        logits = self.core(x)
        # one bilinear resize: padded net grid -> padded grid in input pixels (/ stride), then crop the padding
        eh, ew = (hs + ph) * h / hs / stride, (ws + pw) * w / ws / stride  # the padded grid's extent
        out = (round(eh), round(ew))
        if abs(eh - out[0]) > 1e-9 or abs(ew - out[1]) > 1e-9:
            # not whole pixels (input_scale != 1 at some sizes): resizing to a rounded size would stretch the grid
            # by up to a pixel at the far edge; the exact scale keeps every logit on its pixel
            lh, lw = int(logits.shape[-2]), int(logits.shape[-1])  # ints: the ONNX trace needs float factors
            # (+1e-6: the output is floor(l x scale) rows, which rounding must not cut below the extent)
            logits = F.interpolate(logits, scale_factor=((eh + 1e-6) / lh, (ew + 1e-6) / lw), mode="bilinear",
                                   align_corners=False, recompute_scale_factor=False)
            out = tuple(logits.shape[-2:])
        elif tuple(logits.shape[-2:]) != out:
            logits = F.interpolate(logits, size=out, mode="bilinear", align_corners=False)
        h, w = h // stride, w // stride
        if out != (h, w):
            logits = logits[..., :h, :w]
        return logits

    @torch.inference_mode()
    def predict_logits(self, images: np.ndarray) -> torch.Tensor:
        """``(B, H, W, 3)`` or ``(H, W, 3)`` uint8 RGB -> ``(B, C, H, W)`` float32 logits (on device). Runs in
        eval mode (a model from build_model is in training mode: BatchNorm would update its statistics from
        the batch and dropout draw), and leaves the model's mode as it was."""
        arr = image_batch(images)
        x = torch.from_numpy(np.ascontiguousarray(arr)).to(self.device).permute(0, 3, 1, 2)
        was = self.training
        self.eval()
        try:
            if self.device.type == "cuda":
                with torch.autocast("cuda", dtype=torch.float16):
                    return self(x).float()
            return self(x)
        finally:
            self.train(was)

    @torch.inference_mode()
    def predict(self, images: np.ndarray) -> np.ndarray:
        """``(B, H, W, 3)`` (or ``(H, W, 3)``) uint8 RGB -> ``(B, H, W)`` (or ``(H, W)``) uint8 class ids."""
        single = not isinstance(images, (list, tuple)) and np.ndim(images) == 3
        batch = image_batch(images)
        if batch.shape[0] == 0:  # an empty batch: no ids (the net cannot take B = 0)
            return np.zeros(batch.shape[:3], np.uint8)
        logits = self.predict_logits(batch)
        # argmax over C is several times faster with C innermost (channels-last); a no-op when it already is
        labels = logits.contiguous(memory_format=torch.channels_last).argmax(1).to(torch.uint8).cpu().numpy()
        return labels[0] if single else labels


def image_batch(images) -> np.ndarray:
    """``(B, H, W, 3)`` or one ``(H, W, 3)`` uint8 RGB image as a ``(B, H, W, 3)`` batch; anything else an
    error (every inference path takes its input through here)."""
    if isinstance(images, (list, tuple)) and len({np.shape(im) for im in images}) > 1:
        raise ValueError(f"predict: a list of images of different sizes {sorted({np.shape(im) for im in images})}; "
                         "expected one size per batch (call predict per image)")
    arr = np.asarray(images)
    given = arr.shape
    if arr.ndim == 3 and arr.shape[-1] == 3:
        arr = arr[None]
    if arr.ndim != 4 or arr.shape[-1] != 3:
        raise ValueError(f"predict: images of shape {given}, expected (B, H, W, 3) or (H, W, 3) uint8 RGB (a "
                         "grayscale image: np.repeat(img[..., None], 3, axis=-1))")
    if arr.dtype != np.uint8:  # the stored normalization is in 0..255: a 0..1 float image would be near black
        raise ValueError(f"predict: images of dtype {arr.dtype}, expected uint8 RGB in 0..255 (a float image "
                         "in 0..1: (image * 255).round().astype(np.uint8))")
    return arr


def build_model(cfg: ModelConfig, classes: Sequence[str], arch: Optional[dict] = None) -> SegModel:
    """Build the network named ``cfg.name`` for ``classes``; offline (local weights files only).

    ``arch`` (from a checkpoint) rebuilds exactly that architecture and skips pretrained weights.
    """
    if cfg.name not in MODELS:
        raise ValueError(f"model.name: unknown model {cfg.name!r}; available models are {sorted(MODELS)}")
    num_labels = len(classes)
    if cfg.num_labels is not None and cfg.num_labels != num_labels:
        raise ValueError(f"model.num_labels: {cfg.num_labels}, expected {num_labels} = len(classes) {list(classes)}")
    if arch is not None and cfg.name.startswith("unet"):
        arch = dict(arch, _from_checkpoint=True)
    core, arch_out = MODELS[cfg.name](cfg, num_labels, classes, arch)
    return SegModel(cfg.name, core, classes, cfg.mean, cfg.std, arch_out, cfg.pad_multiple, cfg.input_scale,
                    cfg.normalize, cfg.downscale)
