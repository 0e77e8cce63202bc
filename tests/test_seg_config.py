"""Every shipped seg config validates and builds offline; bad configs give errors naming file and key."""

from __future__ import annotations

from pathlib import Path

import pytest

from localize.schema import ConfigError
from seg.config import load_seg_config
from seg.models import MODELS, build_model

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "configs" / "seg").glob("*.yaml"))


def test_configs_exist():
    names = {p.name for p in CONFIGS}
    assert {"unet_vgg16_dubai-sat4_demo.yaml", "segformer_b0_dubai-uav7-256_demo.yaml"} <= names
    for required in ("unet_vgg16_sat4-512.yaml", "segformer_b0_uav7-512.yaml", "unet_vgg16_dubai-sat4.yaml"):
        assert required in names


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_shipped_config_validates_and_builds(path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    cfg = load_seg_config(path)
    assert cfg.model.name in MODELS
    model = build_model(cfg.model, cfg.classes)
    assert model.num_classes == len(cfg.classes)
    if cfg.model.name == "unet_vgg16":
        assert model.core.net.encoder.__class__.__name__.lower().startswith("vgg")


def test_dubai_config_writes_its_folder():
    cfg = load_seg_config(ROOT / "configs/seg/unet_vgg16_dubai-sat4.yaml")
    assert cfg.run_dir == Path("checkpoints/unet_vgg16_dubai-sat4")
    assert cfg.data.train == [f"tile{i}" for i in range(1, 8)] and cfg.data.val == ["tile8"]
    assert cfg.data.remap == {"water": None}


def test_paper_segformer_schedule():
    cfg = load_seg_config(ROOT / "configs/seg/segformer_b0_uav7-512.yaml")
    s1, s2 = cfg.stages
    assert (s1.epochs, s1.batch_size, s1.freeze_backbone) == (50, 32, True)
    assert (s2.epochs, s2.batch_size, s2.freeze_backbone) == (200, 8, False)


def _write(tmp_path, text):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    return p


BASE = "run: r\nclasses: [a, b, c]\n"


@pytest.mark.parametrize(
    "text, expect",
    [
        (BASE + "model: {name: unet_vgg16, num_labels: 4}\n", ["model.num_labels", "4", "expected 3"]),
        (BASE + "stages:\n  - {batch_size: 2}\n", ["stages[0].epochs", "missing"]),
        (BASE + "stages:\n  - {epochs: 0}\n", ["epochs", "positive"]),
        (BASE + "stages: []\n", ["stages", "empty"]),
        (BASE + "modle: {}\n", ["unknown key", "modle", "model"]),
        (BASE + "model: {name: deeplab}\n", ["deeplab", "segformer_b0", "unet_vgg16"]),
        (BASE + "model: {name: unet_vgg16, encoder: resnet18}\n", ["encoder", "vgg16_bn"]),
        (BASE + "loss: {class_weights: [1, 2]}\n", ["loss.class_weights", "3"]),
        (BASE + "loss: {stride: 0}\n", ["loss.stride", ">= 1"]),
        (BASE + "data: {crop_size: 64}\nloss: {stride: 3}\n", ["loss.stride", "divisor of data.crop_size (64)"]),
        (BASE + "loss: {class_weights: [0, 0, 0]}\n", ["loss.class_weights", "not all 0"]),
        (BASE + "model: {name: segformer_b0, pad_multiple: 30}\n", ["pad_multiple", "30", "multiple of 32"]),
        (BASE + "augment: {rotate_deg: -20}\n", ["rotate_deg", "-20", "0 to 180"]),
        (BASE + "augment: {noise_std: [0.05, 0.01]}\n", ["noise_std", "min <= max"]),
        (BASE + "data: {mask_format: rgb}\n", ["palette", "rgb"]),
        (BASE + "data: {mask_format: rgb, palette: {'#12345': a}}\n", ["palette", "#12345", "#RRGGBB"]),
        (BASE + "data: {palette: {'#123456': d}}\n", ["data.palette", "'d'"]),
        (BASE + "data: {source_classes: [a, b, c, water]}\n", ["data.remap", "water"]),
        (BASE + "trainer: {max_time: '5 minutes'}\n", ["max_time", "DD:HH:MM:SS"]),
        (BASE + "loss: {dice_weight: -1}\n", ["loss.dice_weight", "-1", ">= 0"]),
        (BASE + "loss: {label_smoothing: 3}\n", ["loss.label_smoothing", "[0, 1]"]),
        (BASE + "optim: {min_lr_ratio: 5}\n", ["optim.min_lr_ratio", "[0, 1]"]),
        (BASE + "optim: {betas: [0.9, 1.5]}\n", ["optim.betas", "[0, 1)"]),
        (BASE + "trainer: {accumulate_grad_batches: 0}\n", ["trainer.accumulate_grad_batches", "positive"]),
        (BASE + "trainer: {max_steps: 0}\n", ["trainer.max_steps", "-1"]),
        (BASE + "data: {num_workers: -2}\n", ["data.num_workers", "-2"]),
        (BASE + "seed: -1\n", ["seed", "-1", "[0, 2^32)"]),
        # a run name is a folder name: '..' made out_dir's parent the run folder (its files overwritten)
        ("run: '..'\nclasses: [a, b]\n", ["run", "'..'", "not only dots"]),
        ("run: '.'\nclasses: [a, b]\n", ["run", "'.'", "folder name"]),
        ("run: \"r\\n\"\nclasses: [a, b]\n", ["run", "folder name"]),
        ("run: a/b\nclasses: [a, b]\n", ["run", "'a/b'", "folder name"]),
        (BASE + "trainer: {devices: 0}\n", ["trainer.devices", "0", "positive count"]),
        (BASE + "trainer: {devices: abc}\n", ["trainer.devices", "'abc'", "'0,1'"]),
        (BASE + "trainer: {precision: fp8}\n", ["trainer.precision", "'fp8'", "bf16-mixed"]),
        (BASE + "trainer: {accelerator: tpux}\n", ["trainer.accelerator", "'tpux'", "'cpu'"]),
        (BASE + "model: {name: segformer_b0, segformer: {drop_path_rate: 1.0}}\n", ["drop_path_rate", "[0, 1)"]),
        (BASE + "model: {name: segformer_b0, segformer: {classifier_dropout_prob: -0.5}}\n",
         ["classifier_dropout_prob", "-0.5"]),
        (BASE + "model: {name: segformer_b0, segformer: {depths: [2, 0, 2, 2]}}\n", ["depths", "positive integers"]),
        # a key the model family ignores, a palette colour in two spellings, a transform's settings without its
        # probability: each used to be accepted and have no effect (or the wrong one) without a word
        (BASE + "model: {name: segformer_b0, encoder_weights: w.safetensors}\n",
         ["model: encoder_weights", "ignored by segformer_b0", "model.pretrained"]),
        (BASE + "model: {name: unet_vgg16, pretrained: hf_folder}\n",
         ["model: pretrained", "ignored by unet_vgg16", "model.encoder_weights"]),
        (BASE + "data: {mask_format: rgb, palette: {'#3C1098': a, '#3c1098': b}}\n",
         ["data: palette", "'#3c1098' given twice", "'#3C1098'"]),
        (BASE + "augment: {scale: [0.5, 2.0], rotate_deg: 90}\n", ["augment", "scale, rotate_deg set but affine_p is 0"]),
        (BASE + "augment: {noise_std: [0.02, 0.04]}\n", ["augment", "noise_std set but noise is 0"]),
        (BASE + "augment: {contrast_limit: 0.4}\n", ["augment", "contrast_limit set but brightness_contrast is 0"]),
    ],
)
def test_bad_config_errors_name_file_and_key(tmp_path, text, expect):
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_seg_config(p)
    msg = str(e.value)
    assert str(p) in msg
    for part in expect:
        assert part in msg, msg


def test_overrides_apply_and_are_checked(tmp_path):
    p = _write(tmp_path, BASE + "stages:\n  - {epochs: 1}\n")
    cfg = load_seg_config(p, ["stages.0.epochs=3", "data.crop_size=64"])
    assert cfg.stages[0].epochs == 3 and cfg.data.crop_size == 64
    with pytest.raises(ConfigError, match="data.crop_size"):
        load_seg_config(p, ["data.crop_size=big"])


def test_cli_overrides_may_sit_on_either_side_of_an_option(capsys, monkeypatch):
    """`swapf train --config C run=x --no-progress data.root=...`: both overrides reach the config."""
    import seg.config
    from pipelines.cli import main as cli_main

    cfg = str(ROOT / "configs/seg/unet_tiny_toy3-64.yaml")
    seen = []
    real = seg.config.load_seg_config
    monkeypatch.setattr(seg.config, "load_seg_config", lambda path, overrides=(): (seen.append(list(overrides)),
                                                                                   real(path, overrides))[1])
    assert cli_main(["train", "--config", cfg, "run=x", "--no-progress", "data.root=/nonexistent/toy"]) == 2
    assert seen == [["run=x", "data.root=/nonexistent/toy"]]
    assert "data.root: folder /nonexistent/toy not found" in capsys.readouterr().err
