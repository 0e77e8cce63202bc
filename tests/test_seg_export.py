"""ONNX export matches PyTorch (onnxruntime), and the CLI commands train / evaluate / export-onnx."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from pipelines.cli import main as swapf
from pipelines.testing import TINY_SEGFORMER, TINY_UNET
from pipelines.testing import tiny_seg_config as cfg_for
from seg.checkpoint import load_model
from seg.export import check_onnx, export_onnx, onnx_session
from seg.models import ChannelsLastSegformer, FusedSegformerHead, build_model, fuse_for_inference
from seg.toydata import write_toy_dataset

ROOT = Path(__file__).resolve().parents[1]


def test_the_onnx_check_fails_a_graph_of_other_weights(tmp_path):
    """Tolerance relative to the logits' scale: a tiny untrained SegFormer's logits are ~1e-3, so logits
    10 % off differ by ~1e-4, which an absolute 1e-3 would let through."""
    import copy

    torch.manual_seed(0)
    m = build_model(cfg_for(TINY_SEGFORMER).model, ["a", "b", "c"]).eval()
    path = export_onnx(m, tmp_path / "m.onnx", 48, 80)
    other = copy.deepcopy(m)
    with torch.no_grad():
        for p in other.parameters():
            p.mul_(1.1)
    with pytest.raises(ValueError, match="ONNX logits differ from PyTorch by"):
        check_onnx(other, path, 48, 80)
    assert check_onnx(m, path, 48, 80)["label_agreement"] > 0.999


@pytest.mark.parametrize("model", [TINY_SEGFORMER, TINY_UNET, dict(TINY_UNET, input_scale=0.5),
                                   dict(TINY_SEGFORMER, normalize="image"),
                                   dict(TINY_SEGFORMER, input_scale=0.25, downscale="area"),
                                   dict(TINY_UNET, input_scale=0.3, downscale="area"),
                                   dict(TINY_SEGFORMER, input_scale=0.7)],
                         ids=["segformer", "unet", "unet-half", "segformer-image-norm", "segformer-quarter-area",
                              "unet-area-resized", "segformer-0.7"])
def test_onnx_matches_pytorch(tmp_path, model):
    torch.manual_seed(0)
    m = build_model(cfg_for(model).model, ["a", "b", "c"]).eval()
    path = export_onnx(m, tmp_path / "m.onnx", 48, 80)
    check = check_onnx(m, path, 48, 80, batch=3)
    assert check["max_abs_diff"] < 1e-3 and check["label_agreement"] > 0.999
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert meta["classes"] == '["a", "b", "c"]' and meta["height"] == "48"
    assert float(meta["input_scale"]) == model.get("input_scale", 1.0)  # sizes the backend's CPU runs
    # the declared shapes are the computed ones: a dynamic batch, the fixed size, the classes
    proto = onnx.load(str(path))

    def declared(vi):
        return [d.dim_param or d.dim_value for d in vi.type.tensor_type.shape.dim]

    assert {vi.name: declared(vi) for vi in list(proto.graph.input) + list(proto.graph.output)} == {
        "images": ["batch", 3, 48, 80], "logits": ["batch", 3, 48, 80], "labels": ["batch", 48, 80]}
    # dynamic batch
    x = np.random.default_rng(0).integers(0, 256, (1, 3, 48, 80)).astype(np.float32)
    out, labels = onnx_session(path).run(["logits", "labels"], {"images": x})
    assert out.shape == (1, 3, 48, 80) and labels.shape == (1, 48, 80) and labels.dtype == np.uint8
    with torch.inference_mode():
        ref_logits = m(torch.from_numpy(x)).numpy()
    ref = ref_logits.argmax(1)
    # relative to the logits' scale (a tiny untrained model's are about 1e-3: an absolute 1e-3 would pass zeros)
    np.testing.assert_allclose(out, ref_logits, rtol=0, atol=1e-3 * np.abs(ref_logits).max())
    assert (labels == ref).mean() > 0.999 and np.array_equal(labels, out.argmax(1))  # the graph's own argmax


def _trained_like_segformer(model: dict = TINY_SEGFORMER):
    """A tiny SegFormer whose decode-head batch norm is not the identity (as after training)."""
    torch.manual_seed(1)
    m = build_model(cfg_for(model).model, ["a", "b", "c"]).eval()
    bn = m.core.net.decode_head.batch_norm
    with torch.no_grad():
        bn.running_mean.uniform_(-0.5, 0.5)
        bn.running_var.uniform_(0.2, 3.0)
        bn.weight.uniform_(0.5, 2.0)
        bn.bias.uniform_(-0.3, 0.3)
    return m


TWO_HEADS = dict(TINY_SEGFORMER, segformer=dict(TINY_SEGFORMER["segformer"], num_attention_heads=[1, 2, 2, 2]))


@pytest.mark.parametrize("model", [TINY_SEGFORMER, TWO_HEADS], ids=["one-head", "two-heads"])
def test_fused_segformer_head_gives_the_same_logits(tmp_path, model):
    m = _trained_like_segformer(model)
    f = fuse_for_inference(m)
    assert isinstance(f.core, ChannelsLastSegformer) and isinstance(f.core.head, FusedSegformerHead)
    assert not isinstance(m.core.net.decode_head, FusedSegformerHead)  # the original is left untouched
    assert type(m.core.net.segformer.stages[0].blocks[0].mlp.dwconv).__name__ == "SegformerDepthWiseConv"
    x = torch.rand(2, 3, 96, 64) * 255
    with torch.inference_mode():
        a, b = m(x), f(x)
    assert torch.allclose(a, b, atol=1e-5 * max(1.0, float(a.abs().max())))
    with torch.inference_mode():  # the fused head alone, on the encoder's NCHW maps, equals the trained head
        maps = m.core.net.segformer(torch.rand(2, 3, 96, 64), output_hidden_states=True).hidden_states
        ref, got = m.core.net.decode_head(maps), f.core.head(maps)
    assert torch.allclose(ref, got, atol=1e-5 * max(1.0, float(ref.abs().max())))
    # the export uses the fused head and is checked against the model as trained
    path = export_onnx(m, tmp_path / "m.onnx", 96, 64)
    assert check_onnx(m, path, 96, 64)["max_abs_diff"] < 1e-4
    names = [n.name for n in onnx.load(str(path)).graph.node]
    assert not any("linear_fuse" in n for n in names)
    # channels-last graph: no 3-D transposes around the convs, onnxruntime's fast NHWC Resize
    graph = onnx.load(str(path)).graph
    assert not any(n.op_type == "Transpose" and list(n.attribute[0].ints) == [0, 2, 1] for n in graph.node)
    # no Shape read off a conv's output: onnxruntime would reorder that blocked-layout tensor to NCHW
    # for nothing but its shape (18 such full-tensor reorders at 512 px)
    conv_out = {o for n in graph.node if n.op_type == "Conv" for o in n.output}
    assert conv_out and not [n.name for n in graph.node if n.op_type == "Shape" and n.input[0] in conv_out]
    unet = build_model(cfg_for(TINY_UNET).model, ["a", "b", "c"])
    assert fuse_for_inference(unet) is unet  # nothing to fuse


@pytest.mark.slow
def test_cli_train_evaluate_export(tmp_path, capsys, monkeypatch):
    write_toy_dataset(tmp_path / "data" / "train", 4, 64, 3)
    cfg = str(ROOT / "configs/seg/unet_tiny_toy3-64.yaml")
    rc = swapf(["train", "--config", cfg, f"data.root={tmp_path / 'data'}", f"out_dir={tmp_path / 'ck'}", "--no-progress"])
    assert rc == 0
    run = tmp_path / "ck" / "unet_tiny_toy3-64"
    assert "mIoU" in capsys.readouterr().out
    rc = swapf(["evaluate", "--checkpoint", str(run), "--data", str(tmp_path / "data" / "train"), "--no-progress"])
    assert rc == 0
    assert "pixel accuracy" in capsys.readouterr().out
    assert (run / "eval-train" / "confusion.csv").is_file()
    import shutil

    shutil.copytree(tmp_path / "data" / "train", tmp_path / "data" / "more")
    before = (run / "eval-train" / "metrics.json").read_bytes()
    assert swapf(["evaluate", "--checkpoint", str(run), "--data", str(tmp_path / "data" / "train"),
                  str(tmp_path / "data" / "more"), "--no-progress"]) == 0
    assert (run / "eval-train+more" / "metrics.json").is_file()  # its own folder: the single run's is kept
    assert (run / "eval-train" / "metrics.json").read_bytes() == before
    # masks with nothing to score (all 255): an error, not a metrics.json of zeros
    import shutil

    from PIL import Image

    shutil.copytree(tmp_path / "data" / "train", tmp_path / "data" / "blank")
    for m in (tmp_path / "data" / "blank" / "masks").glob("*.png"):
        Image.fromarray(np.full((64, 64), 255, np.uint8)).save(m)
    assert swapf(["evaluate", "--checkpoint", str(run), "--data", str(tmp_path / "data" / "blank"), "--no-progress"]) == 2
    assert "no labelled pixel to score" in capsys.readouterr().err
    assert not (run / "eval-blank" / "metrics.json").exists()
    with pytest.raises(SystemExit):  # --tile must be a positive integer
        swapf(["evaluate", "--checkpoint", str(run), "--data", str(tmp_path / "data" / "train"), "--tile", "0"])
    assert "expected a positive integer" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # as data.val_tile: at least 8 (a 2 px tile padded to 32 scored nothing)
        swapf(["evaluate", "--checkpoint", str(run), "--data", str(tmp_path / "data" / "train"), "--tile", "4"])
    assert "expected at least 8 pixels" in capsys.readouterr().err
    # --out the checkpoint folder: training's metrics.json and confusion.csv (the localizer's reliability) kept
    train_metrics = (run / "metrics.json").read_bytes()
    assert swapf(["evaluate", "--checkpoint", str(run), "--data", str(tmp_path / "data" / "train"), "--out", str(run),
                  "--no-progress"]) == 2
    assert "a checkpoint folder; its metrics.json and confusion.csv are its training's" in capsys.readouterr().err
    assert (run / "metrics.json").read_bytes() == train_metrics
    # another data folder of the same name: the default output folder would be the first one's
    shutil.copytree(tmp_path / "data" / "train", tmp_path / "elsewhere" / "train")
    assert swapf(["evaluate", "--checkpoint", str(run), "--data", str(tmp_path / "elsewhere" / "train"),
                  "--no-progress"]) == 2
    assert "eval-train: holds the evaluation of" in capsys.readouterr().err
    assert (run / "eval-train" / "metrics.json").read_bytes() == before
    rc = swapf(["export-onnx", "--checkpoint", str(run), "--size", "64x32"])
    assert rc == 0 and (run / "model-64x32.onnx").is_file()
    assert "label agreement" in capsys.readouterr().out
    import os
    import stat

    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE((run / "model-64x32.onnx").stat().st_mode) == 0o666 & ~umask  # not mkstemp's 0600
    weights = (run / "model.safetensors").read_bytes()
    assert swapf(["export-onnx", "--checkpoint", str(run), "--size", "64x32", "--out", str(run / "model.safetensors")]) == 2
    assert "--out must end in .onnx" in capsys.readouterr().err
    assert (run / "model.safetensors").read_bytes() == weights  # the weights were not overwritten
    assert load_model(run).predict(np.zeros((1, 32, 64, 3), np.uint8)).shape == (1, 32, 64)
    # a graph that fails the onnxruntime check is not left at the path (nor beside it)
    import seg.export

    def failing(*a, **k):
        raise ValueError("ONNX logits differ from PyTorch by 1 (allowed 0.001)")

    monkeypatch.setattr(seg.export, "check_onnx", failing)
    assert swapf(["export-onnx", "--checkpoint", str(run), "--size", "32x32"]) == 2
    assert "differ from PyTorch" in capsys.readouterr().err
    assert not list(run.glob("*32x32*")) and not list(run.glob(".model-32x32*"))


def test_cli_bad_config_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("run: r\nclasses: [a, b]\nmodel: {num_labels: 3}\n")
    assert swapf(["train", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "model.num_labels" in err
    assert swapf(["evaluate", "--checkpoint", str(tmp_path / "none"), "--data", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--checkpoint: checkpoint folder not found" in err and str(tmp_path / "none") in err
    # evaluate overrides only the data config: a model key would be silently ignored, so it is refused
    assert swapf(["evaluate", "--checkpoint", str(tmp_path / "none"), "--data", str(tmp_path),
                  "--set", "model.input_scale=0.5"]) == 2
    assert "--set model.input_scale=0.5: evaluate overrides only data.* keys" in capsys.readouterr().err


def test_cli_resume_continues_a_stopped_run(tmp_path, capsys):
    write_toy_dataset(tmp_path / "data" / "train", 4, 64, 3)
    cfg = str(ROOT / "configs/seg/unet_tiny_toy3-64.yaml")
    common = ["train", "--config", cfg, f"data.root={tmp_path / 'data'}", f"out_dir={tmp_path / 'ck'}"]
    assert swapf(common + ["trainer.max_steps=1", "--no-progress"]) == 0
    assert swapf(common + ["--no-progress"]) == 2  # refuses to overwrite the stopped run without --resume
    assert "--resume" in capsys.readouterr().err
    assert swapf(common + ["--no-progress", "--resume"]) == 0
    assert re.search(r"\b2 steps\b", capsys.readouterr().out)


def test_export_and_check_leave_the_callers_model_as_it_was(tmp_path):
    """The exporter restores its wrapper's mode afterwards, recursively; a fresh wrapper's is training, so an
    export switched the caller's model to training (hidden by check_onnx's own .eval()), and the next
    forward used BatchNorm's batch statistics. A model in training mode is exported from an eval copy and
    stays in training mode."""
    torch.manual_seed(0)
    m = build_model(cfg_for(TINY_UNET).model, ["a", "b", "c"]).eval()
    x = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (1, 3, 48, 80)).astype(np.float32))
    with torch.inference_mode():
        before = m(x).numpy()
    path = export_onnx(m, tmp_path / "m.onnx", 48, 80)
    assert not m.training
    check_onnx(m, path, 48, 80)
    with torch.inference_mode():
        np.testing.assert_array_equal(m(x).numpy(), before)
    m.train()
    export_onnx(m, tmp_path / "t.onnx", 48, 80)
    check_onnx(m, tmp_path / "t.onnx", 48, 80)
    assert m.training
