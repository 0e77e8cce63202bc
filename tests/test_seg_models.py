"""Models: padding to 32, logits at the input size, predict, save/load identical logits."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from localize.schema import ConfigError
from pipelines.testing import TINY_SEGFORMER, TINY_UNET
from pipelines.testing import tiny_seg_config as cfg_for
from seg.checkpoint import load_model, save_run
from seg.models import build_model, fuse_for_inference


@pytest.mark.parametrize("model", [TINY_SEGFORMER, TINY_UNET, dict(TINY_UNET, input_scale=0.5)], ids=["segformer", "unet", "unet-half"])
def test_logits_at_input_size_for_odd_sizes(model):
    torch.manual_seed(0)
    m = build_model(cfg_for(model).model, ["a", "b", "c"]).eval()
    for h, w in [(37, 50), (64, 64), (33, 95)]:
        x = torch.rand(2, 3, h, w) * 255
        with torch.no_grad():
            y = m(x)
        assert y.shape == (2, 3, h, w)
        assert torch.isfinite(y).all()


@pytest.mark.parametrize("downscale", ["bilinear", "area"])
@pytest.mark.parametrize("h, w, scale", [(33, 47, 0.5), (40, 200, 0.7), (33, 95, 0.6), (64, 64, 0.25)])
def test_logits_stay_on_their_pixels_at_any_input_scale(h, w, scale, downscale):
    """A ramp (pixel value = column) through a core that averages 4 x 4 cells (a net's stride-4 grid) comes
    back as the same ramp: no stretch of the logits against the pixels when the scaled, padded grid is not
    a whole number of input pixels (it was up to 0.35 px off at the far edge)."""
    import torch.nn.functional as F

    from seg.models import SegModel

    class Pool(torch.nn.Module):
        def forward(self, x):
            return F.avg_pool2d(x[:, :1], 4)

    m = SegModel("t", Pool(), ["a"], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], {}, 32, scale, downscale=downscale)
    x = torch.arange(w, dtype=torch.float32).view(1, 1, 1, w).expand(1, 3, h, w).contiguous()
    with torch.no_grad():
        y = m(x)[0, 0, h // 2]
    assert y.shape == (w,)
    # away from the left border and the zero padding beyond the right one (area's pre-resize, 0.6: 95 -> 114
    # columns, clamps the ramp at the border a little further in)
    inner = slice(8 if downscale == "bilinear" else 12, w - 12)
    assert float((y[inner] - torch.arange(w, dtype=torch.float32)[inner]).abs().max()) < 1e-3
    if scale >= 0.5:  # the training loss's strided logits: logit i on pixel 3 i + 1 (a crop of 60 is padded)
        crop = 60
        x = torch.arange(crop, dtype=torch.float32).view(1, 1, 1, crop).expand(1, 3, crop, crop).contiguous()
        with torch.no_grad():
            ys = m(x, stride=3)[0, 0, crop // 6]
        assert ys.shape == (20,)
        assert float((ys[3:-4] - (3 * torch.arange(20, dtype=torch.float32)[3:-4] + 1)).abs().max()) < 1e-3


@pytest.mark.parametrize("h, w", [(64, 96), (66, 90)])
def test_area_downscale_sees_every_pixel(h, w):
    """At input_scale 0.25, ``area`` feeds the net each 4 x 4 block's mean (after a mild resize when the
    size is no multiple of 4); ``bilinear`` reads only the 2 x 2 pixels at each block's centre, so stripes
    that fill rows 1 and 2 of every 4 reach the net as 1 (they alias) instead of as their mean, 0.5."""
    from seg.models import SegModel

    class Keep(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.seen = None

        def forward(self, x):
            self.seen = x
            return torch.nn.functional.avg_pool2d(x[:, :1], 4)

    yy, xx = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    board = ((yy % 4 == 1) | (yy % 4 == 2)).float().expand(1, 3, h, w).contiguous()
    seen = {}
    for mode in ("bilinear", "area"):
        core = Keep()
        m = SegModel("t", core, ["a"], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], {}, 32, 0.25, downscale=mode)
        with torch.no_grad():
            m(board)
        hs, ws = round(h / 4), round(w / 4)
        seen[mode] = core.seen[0, 0, :hs, :ws]  # the net's input without its zero padding
    assert float((seen["area"] - 0.5).abs().max()) < 0.1, seen["area"][:, 0]
    assert float((seen["bilinear"] - 0.5).abs().max()) > 0.3
    if h % 4 == 0 and w % 4 == 0:  # exactly the block means
        assert torch.allclose(seen["area"], torch.nn.functional.avg_pool2d(board[:, :1], 4)[0, 0])


def test_downscale_is_validated():
    from seg.models import SegModel

    with pytest.raises(ValueError, match="downscale: 'nearest', expected 'area' or 'bilinear'"):
        SegModel("t", torch.nn.Identity(), ["a"], [0.0] * 3, [1.0] * 3, {}, 32, 0.5, downscale="nearest")
    with pytest.raises(ConfigError, match=r"model.downscale: got 'nearest', expected one of 'area', 'bilinear'"):
        cfg_for(dict(TINY_UNET, downscale="nearest"))


def test_strided_logits_for_the_training_loss():
    """stride s: logits on the 1/s grid; for SegFormer at s = 4 exactly the net's own H/4 logits."""
    torch.manual_seed(0)
    m = build_model(cfg_for(TINY_SEGFORMER).model, ["a", "b", "c"]).eval()
    x = torch.rand(2, 3, 64, 96) * 255
    with torch.no_grad():
        y4 = m(x, stride=4)
        native = m.core((x - m.mean) / m.std)
        y2 = m(x, stride=2)
    assert y4.shape == (2, 3, 16, 24) and y2.shape == (2, 3, 32, 48)
    assert torch.equal(y4, native)
    with pytest.raises(ValueError, match="multiple of stride 4"):
        m(torch.rand(1, 3, 62, 64), stride=4)


def test_predict_uint8_labels():
    m = build_model(cfg_for(TINY_SEGFORMER).model, ["a", "b", "c"]).eval()
    imgs = np.random.default_rng(0).integers(0, 256, (3, 40, 44, 3)).astype(np.uint8)
    lab = m.predict(imgs)
    assert lab.shape == (3, 40, 44) and lab.dtype == np.uint8 and lab.max() < 3
    assert m.predict(imgs[0]).shape == (40, 44)
    with pytest.raises(ValueError, match=r"images of shape \(3, 40, 44\), expected \(B, H, W, 3\)"):
        m.predict(imgs[..., 0])  # the shape as given, not as batched
    assert m.predict(imgs[:0]).shape == (0, 40, 44)  # an empty batch: no ids, no error from the net
    with pytest.raises(ValueError, match=r"a list of images of different sizes"):
        m.predict([imgs[0], imgs[1, :20]])


def test_normalization_is_part_of_the_model():
    m = build_model(cfg_for(dict(TINY_UNET, mean=[10, 20, 30], std=[2, 3, 4])).model, ["a", "b", "c"])
    assert m.mean.flatten().tolist() == [10, 20, 30] and m.std.flatten().tolist() == [2, 3, 4]
    assert "mean" in m.state_dict() and "std" in m.state_dict()


def test_per_image_normalization_ignores_scene_brightness_and_survives_save_load(tmp_path):
    """normalize: image standardizes each image by its own channel statistics: a frame and the same
    frame darker and lower in contrast (another tile's radiometry) give the same logits; the mode is
    stored with the checkpoint."""
    torch.manual_seed(0)
    cfg = cfg_for(dict(TINY_SEGFORMER, normalize="image"))
    m = build_model(cfg.model, cfg.classes).eval()
    ref = build_model(cfg_for(TINY_SEGFORMER).model, cfg.classes).eval()
    ref.load_state_dict(m.state_dict())
    x = torch.rand(2, 3, 64, 64) * 200 + 40
    dim = x * 0.6 - 20  # another scene's gain and offset, per image the same on every channel
    with torch.no_grad():
        y, y_dim = m(x), m(dim)
        r, r_dim = ref(x), ref(dim)
    # the +1 in the denominator leaves a trace of the contrast: tiny next to the dataset normalization's change
    assert (y - y_dim).abs().max() < 0.02 * (r - r_dim).abs().max()
    save_run(m, cfg, tmp_path / "run", {})
    loaded = load_model(tmp_path / "run", device="cpu")
    assert loaded.normalize == "image"
    with torch.no_grad():
        assert torch.equal(loaded(x), y)
        flat = loaded(torch.full((1, 3, 32, 32), 90.0))  # a flat image stays finite
    assert torch.isfinite(flat).all()


@pytest.mark.parametrize("model", [TINY_SEGFORMER, TINY_UNET], ids=["segformer", "unet"])
def test_save_load_identical_logits(tmp_path, model):
    torch.manual_seed(1)
    cfg = cfg_for(model)
    m = build_model(cfg.model, cfg.classes).eval()
    with torch.no_grad():  # perturb BN statistics so that buffers matter too
        for mod in m.modules():
            if isinstance(mod, torch.nn.BatchNorm2d):
                mod.running_mean.uniform_(-0.1, 0.1)
    save_run(m, cfg, tmp_path / "run", {"note": 1})
    for f in ("model.safetensors", "config.yaml", "classes.json", "metrics.json"):
        assert (tmp_path / "run" / f).is_file()
    assert json.loads((tmp_path / "run" / "classes.json").read_text())["classes"] == ["a", "b", "c"]
    loaded = load_model(tmp_path / "run", device="cpu")
    assert not loaded.training and loaded.classes == ("a", "b", "c")
    x = torch.rand(2, 3, 48, 40) * 255
    with torch.no_grad():
        assert torch.equal(m(x), loaded(x))


def test_load_model_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nope: checkpoint folder not found"):
        load_model(tmp_path / "nope")
    cfg = cfg_for(TINY_UNET)
    save_run(build_model(cfg.model, cfg.classes), cfg, tmp_path / "run")
    with pytest.raises(ValueError, match=r"config\.yaml: the path given to load_model is a file, expected the "
                                         r"checkpoint folder"):
        load_model(tmp_path / "run" / "config.yaml")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match=r"device 'cuda': CUDA requested but not available here"):
            load_model(tmp_path / "run", device="cuda")
    (tmp_path / "run" / "classes.json").write_text('{"classes": ["a", "b"]}')
    with pytest.raises(ValueError, match=r"classes\.json: classes \['a', 'b'\] differ from .*config\.yaml"):
        load_model(tmp_path / "run")
    # weights whose metadata lacks the architecture entry: a clear error naming the file
    from safetensors.torch import load_file, save_file
    from safetensors import safe_open

    (tmp_path / "run" / "classes.json").write_text('{"classes": ["a", "b", "c"]}')
    w = tmp_path / "run" / "model.safetensors"
    with safe_open(str(w), framework="pt") as fh:
        meta = dict(fh.metadata())
    meta.pop("arch")
    save_file(load_file(str(w)), str(w), metadata=meta)
    with pytest.raises(ValueError, match=r"model\.safetensors: metadata 'classes' / 'arch' missing or not JSON"):
        load_model(tmp_path / "run")


def test_unknown_model_lists_names():
    from seg.config import ModelConfig

    cfg = ModelConfig()
    cfg.name = "pspnet"
    with pytest.raises(ValueError, match="segformer_b0"):
        build_model(cfg, ["a"])


def test_local_encoder_weights_file(tmp_path):
    from safetensors.torch import save_file

    cfg = cfg_for(TINY_UNET)
    ref = build_model(cfg.model, cfg.classes)
    state = {k: v.clone() + 1.0 for k, v in ref.core.net.encoder.state_dict().items() if v.is_floating_point()}
    save_file(state, str(tmp_path / "enc.safetensors"))
    m = build_model(cfg_for(dict(TINY_UNET, encoder_weights=str(tmp_path / "enc.safetensors"))).model, cfg.classes)
    k = next(iter(state))
    assert torch.equal(m.core.net.encoder.state_dict()[k], state[k])
    with pytest.raises(FileNotFoundError, match="weights file not found"):
        build_model(cfg_for(dict(TINY_UNET, encoder_weights=str(tmp_path / "missing.pth"))).model, cfg.classes)


@pytest.mark.gpu
@pytest.mark.parametrize("model", [TINY_UNET, TINY_SEGFORMER], ids=["unet", "segformer"])
def test_cuda_predict_matches_cpu(model):
    """fp16 autocast on CUDA against fp32 on CPU, on the model the torch backend runs."""
    if not torch.cuda.is_available():
        pytest.skip("CUDA not available")
    cfg = cfg_for(model)
    m = fuse_for_inference(build_model(cfg.model, cfg.classes).eval())
    imgs = np.random.default_rng(0).integers(0, 256, (2, 64, 64, 3)).astype(np.uint8)
    cpu = m.predict_logits(imgs)
    gpu = m.to("cuda").predict_logits(imgs).cpu().float()
    # the logits, relative to their scale (an untrained model's top classes differ by rounding noise, so
    # their argmax would not tell fp16 from fp32)
    torch.testing.assert_close(gpu, cpu, rtol=0, atol=2e-2 * float(cpu.abs().max()))


def test_unet_channels_last_input_gives_the_same_logits():
    """The U-Net runs its convolutions on channels-last input (speed); the logits match contiguous input."""
    cfg = cfg_for(TINY_UNET)
    torch.manual_seed(0)
    m = build_model(cfg.model, cfg.classes).eval()
    x = torch.rand(2, 3, 64, 96) * 255
    with torch.no_grad():
        fast = m(x)
        m.core.channels_last = False
        plain = m(x)
    assert fast.shape == plain.shape == (2, 3, 64, 96)
    torch.testing.assert_close(fast, plain, rtol=1e-4, atol=1e-4)
    assert all(p.is_contiguous() for p in m.parameters())  # state dicts save as they are (safetensors)


def test_factored_segformer_head_trains_like_the_original():
    """The factored decode head (per-stage composed 1x1 convs, then upsample and sum) computes the
    original head's function: same logits in train and eval mode, same gradients, same state-dict keys."""
    from torch import nn
    from transformers import SegformerConfig, SegformerForSemanticSegmentation

    from seg.models import FactoredSegformerHead

    hf = SegformerConfig(num_labels=3, hidden_sizes=[8, 8, 16, 16], depths=[1, 1, 1, 1],
                         num_attention_heads=[1, 1, 1, 1], decoder_hidden_size=16, classifier_dropout_prob=0.0,
                         drop_path_rate=0.0)
    torch.manual_seed(0)
    ref = SegformerForSemanticSegmentation(hf)
    ours = SegformerForSemanticSegmentation(hf)
    ours.load_state_dict(ref.state_dict())
    ours.decode_head = FactoredSegformerHead(ours.decode_head)
    assert list(ours.state_dict()) == list(ref.state_dict())  # checkpoints and pretrained folders load as before
    with torch.no_grad():
        ref.decode_head.batch_norm.running_var.uniform_(0.5, 2.0)  # eval mode: a batch norm that is not the identity
        ours.decode_head.batch_norm.running_var.copy_(ref.decode_head.batch_norm.running_var)
    x = torch.randn(2, 3, 64, 96)
    for train in (True, False):
        ref.train(train), ours.train(train)
        a, b = ref(pixel_values=x).logits, ours(pixel_values=x).logits
        assert a.shape == b.shape == (2, 3, 16, 24)
        assert torch.allclose(a, b, atol=1e-5 * float(a.abs().max())), train
    ref.train(), ours.train()
    target = torch.randint(0, 3, (2, 16, 24))
    for net in (ref, ours):
        net.zero_grad()
        nn.functional.cross_entropy(net(pixel_values=x).logits, target).backward()
    scale = max(float(p.grad.abs().max()) for p in ref.parameters())
    for (name, p), q in zip(ref.named_parameters(), ours.parameters()):
        assert torch.allclose(p.grad, q.grad, atol=1e-4 * scale), name
    # build_model installs it (test_seg_export fuses such a model for inference and export)
    m = build_model(cfg_for(TINY_SEGFORMER).model, ["a", "b", "c"])
    assert isinstance(m.core.net.decode_head, FactoredSegformerHead)


def test_adamw_uses_the_fused_kernel_with_the_same_update():
    from seg.lightning_module import adamw

    torch.manual_seed(0)
    w0 = [torch.randn(5, 3), torch.randn(7)]
    grads = [[torch.randn_like(w) for w in w0] for _ in range(4)]
    out = []
    for make in (lambda p: adamw(p, lr=0.01, weight_decay=0.1), lambda p: torch.optim.AdamW(p, lr=0.01, weight_decay=0.1, foreach=False)):
        ps = [w.clone().requires_grad_() for w in w0]
        opt = make(ps)
        for g in grads:
            for p, gi in zip(ps, g):
                p.grad = gi.clone()
            opt.step()
        out.append((opt, ps))
    assert out[0][0].defaults["fused"] is True
    for p, q, w in zip(out[0][1], out[1][1], w0):
        assert torch.allclose(p, q, atol=1e-6)
        assert not torch.allclose(p, w, atol=1e-3)  # it did move


def test_predict_runs_in_eval_mode_and_leaves_the_mode_as_it_was():
    """A model from build_model is in training mode: predict updated BatchNorm's running statistics from
    the batch (and drew dropout), so an image's labels depended on the rest of the batch."""
    from pipelines.testing import TINY_UNET, tiny_seg_config

    torch.manual_seed(0)
    m = build_model(tiny_seg_config(TINY_UNET).model, ["a", "b", "c"])
    assert m.training
    before = {k: v.clone() for k, v in m.state_dict().items()}
    imgs = np.random.default_rng(0).integers(0, 256, (2, 32, 32, 3)).astype(np.uint8)
    one = m.predict(imgs[:1])
    both = m.predict(imgs)
    assert m.training  # the mode is the caller's
    assert all(torch.equal(before[k], v) for k, v in m.state_dict().items())  # no statistics updated
    np.testing.assert_array_equal(one[0], both[0])  # an image's labels do not depend on its batch


def test_a_checkpoint_whose_metadata_asks_for_a_huge_model_is_refused_before_allocating(tmp_path):
    """A 1 KB weights file whose metadata described hidden sizes of 32,768 made load_model allocate tens of
    GB before the tensors were compared (security review). The described model is built on the meta device
    and checked against the file's tensor shapes first."""
    import json
    import shutil

    from safetensors import safe_open
    from safetensors.torch import save_file

    from localize.taxonomy import UAV_CLASSES
    from pipelines.testing import tiny_checkpoint
    from seg import load_model

    ck = tmp_path / "ck"
    shutil.copytree(tiny_checkpoint(tmp_path / "orig", UAV_CLASSES, "segformer"), ck)
    w = ck / "model.safetensors"
    with safe_open(str(w), "pt") as f:
        meta = dict(f.metadata())
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    arch = json.loads(meta["arch"])
    arch["hidden_sizes"] = [2048] * 4  # about 1.6 GB of parameters (not the review's 32,768: a regression must not
    # take the test machine's memory)
    meta["arch"] = json.dumps(arch)
    save_file(tensors, str(w), metadata=meta)
    with pytest.raises(ValueError, match=r"its metadata describes a model \(.* parameters\) whose tensors differ"):
        load_model(ck, "cpu")  # (the message is the check's own: the model was compared before it was allocated)
    # and the meta device holds the modules themselves: 100,000 blocks a stage would take tens of GB to build
    arch["hidden_sizes"], arch["depths"] = [32, 64, 160, 256], [100_000] * 4
    meta["arch"] = json.dumps(arch)
    save_file(tensors, str(w), metadata=meta)
    with pytest.raises(ValueError, match=r"describes 400,004 blocks or layers, more than the file's \d+ tensors"):
        load_model(ck, "cpu")
