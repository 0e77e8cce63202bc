"""Training: the loss goes down, a tiny model overfits, stop-and-resume equals an uninterrupted run."""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from seg.config import load_seg_config
from seg.toydata import write_toy_dataset
from seg.training import train

ROOT = Path(__file__).resolve().parents[1]
UNET = ROOT / "configs/seg/unet_tiny_toy3-64.yaml"
SEGFORMER = ROOT / "configs/seg/segformer_tiny_toy3-64.yaml"


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    root = tmp_path_factory.mktemp("toy")
    write_toy_dataset(root / "train", 4, 64, 3, seed=0)
    return root


def test_training_steps_lower_the_loss(toy):
    from seg.data import build_datasets
    from seg.lightning_module import SegLightning
    from seg.models import build_model

    torch.manual_seed(0)
    cfg = load_seg_config(UNET, [f"data.root={toy}"])
    ds, _ = build_datasets(cfg)
    module = SegLightning(build_model(cfg.model, cfg.classes), cfg, len(ds))
    images = torch.stack([ds[i][0] for i in range(4)])
    masks = torch.stack([ds[i][1] for i in range(4)])
    opt = torch.optim.AdamW(module.parameters(), lr=3e-3)
    losses = []
    for _ in range(5):
        loss = module.loss(module.model(images), masks)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.8 * losses[0], losses


def test_a_batch_of_only_zero_weight_classes_gives_a_zero_loss_not_nan(toy):
    """class_weights 0 for a class: a crop holding only that class (and ignore) must not divide 0 by 0."""
    from seg.data import build_datasets
    from seg.lightning_module import SegLightning
    from seg.models import build_model

    torch.manual_seed(0)
    cfg = load_seg_config(UNET, [f"data.root={toy}", "loss.class_weights=[0, 1, 1]", "loss.dice_weight=0"])
    ds, _ = build_datasets(cfg)
    module = SegLightning(build_model(cfg.model, cfg.classes), cfg, len(ds))
    images = torch.stack([ds[i][0] for i in range(2)])
    masks = torch.zeros((2,) + images.shape[2:], dtype=torch.long)
    masks[:, :4] = 255
    loss = module.loss(module.model(images), masks)
    assert torch.isfinite(loss) and float(loss) == 0.0
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in module.parameters() if p.grad is not None)
    masks[0, 10, 10] = 1  # one pixel of a weighted class: the usual loss
    assert float(module.loss(module.model(images), masks)) > 0.0


def test_strided_loss_training_lowers_the_full_resolution_loss(toy):
    """loss.stride 4 (the demo's): steps on the 1/4 grid lower the loss measured at full resolution."""
    from seg.data import build_datasets
    from seg.lightning_module import SegLightning
    from seg.models import build_model

    torch.manual_seed(0)
    cfg = load_seg_config(SEGFORMER, [f"data.root={toy}", "loss.stride=4"])
    ds, _ = build_datasets(cfg)
    module = SegLightning(build_model(cfg.model, cfg.classes), cfg, len(ds))
    images = torch.stack([ds[i][0] for i in range(4)])
    masks = torch.stack([ds[i][1] for i in range(4)])
    opt = torch.optim.AdamW(module.parameters(), lr=3e-3)
    with torch.no_grad():
        before = float(module.loss(module.model(images), masks))
    for _ in range(8):
        loss = module.train_loss(images, masks)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(module.loss(module.model(images), masks))
    assert after < 0.8 * before, (before, after)


@pytest.mark.slow
def test_tiny_model_overfits_four_images(toy, tmp_path):
    cfg = load_seg_config(SEGFORMER, [f"data.root={toy}", f"out_dir={tmp_path}", "stages.0.epochs=5",
                                      "stages.1.epochs=95", "stages.1.batch_size=4", "trainer.val_every_n_epochs=50"])
    m = train(cfg, progress=False)
    assert m["val"]["mIoU"] >= 0.9, m["val"]
    run = tmp_path / cfg.run
    for f in ("model.safetensors", "config.yaml", "classes.json", "metrics.json", "confusion.csv", "confusion.png"):
        assert (run / f).is_file(), f
    assert (run / "logs" / "csv" / "metrics.csv").is_file() and (run / "lightning" / "last.ckpt").is_file()
    header = (run / "confusion.csv").read_text().splitlines()[0]
    assert header == "truth\\pred,background,a,b"


@contextlib.contextmanager
def _counting_steps():
    """Counts the training steps run inside the block (a resume that retrained from scratch with the same
    seed would end with the same weights: the count tells them apart)."""
    from seg.lightning_module import SegLightning

    ran: list[int] = []
    original = SegLightning.train_loss

    def counting(self, images, masks):
        ran.append(1)
        return original(self, images, masks)

    SegLightning.train_loss = counting
    try:
        yield ran
    finally:
        SegLightning.train_loss = original


@pytest.mark.slow
def test_stop_and_resume_equals_uninterrupted(toy, tmp_path):
    base = [f"data.root={toy}", "data.samples_per_epoch=8", "stages.0.epochs=3", "stages.0.batch_size=4",
            "stages.0.warmup_epochs=1", "augment.affine_p=0.5", "augment.rotate_deg=30"]
    full = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'full'}"])
    train(full, progress=False)
    stopped = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'part'}", "trainer.max_steps=4"])
    m1 = train(stopped, progress=False)
    assert m1["steps"] == 4
    mid = load_file(str(tmp_path / "part" / full.run / "model.safetensors"))
    with pytest.raises(ValueError, match="--resume"):
        train(stopped, progress=False)
    # a changed setting that shapes the weights is refused, and the run's config stays as it was
    stored = (tmp_path / "part" / full.run / "config.yaml").read_text()
    changed = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'part'}", "loss.dice_weight=0.5"])
    with pytest.raises(ValueError, match=r"--resume with a changed config: loss.dice_weight: 0.0 -> 0.5"):
        train(changed, resume=True, progress=False)
    longer = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'part'}", "stages.0.epochs=5"])
    with pytest.raises(ValueError, match=r"changed config: stages.0.epochs: 3 -> 5\. Resume"):  # the key, not the list
        train(longer, resume=True, progress=False)
    assert (tmp_path / "part" / full.run / "config.yaml").read_text() == stored
    resumed = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'part'}"])  # max_steps may change
    with _counting_steps() as ran:
        m2 = train(resumed, resume=True, progress=False)
    assert m2["steps"] == 6 and ran == [1, 1]  # it continued from step 4: two steps run, not six from scratch
    a = load_file(str(tmp_path / "full" / full.run / "model.safetensors"))
    b = load_file(str(tmp_path / "part" / full.run / "model.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-6, msg=k)
    # the stopped run's weights really differ from the end state (the comparison can fail)
    assert any(not torch.equal(mid[k], a[k]) for k in a if a[k].is_floating_point())

    # the best validation score so far travels in last.ckpt up to its own epoch: the resumed run keeps the
    # best weights the uninterrupted one keeps (it was one epoch behind, so it could keep worse ones)
    def best_scores(run_dir):
        ck = torch.load(run_dir / "lightning" / "last.ckpt", weights_only=True)
        return [(v["best_model_score"], v["best_model_path"].rsplit("/", 1)[-1]) for k, v in ck["callbacks"].items()
                if k.startswith("ModelCheckpoint")]

    assert best_scores(tmp_path / "full" / full.run) == best_scores(tmp_path / "part" / full.run)
    assert best_scores(tmp_path / "full" / full.run)[0][0] is not None


@pytest.mark.slow
def test_a_run_stopped_mid_epoch_resumes_at_the_epoch_start_and_ends_the_same(toy, tmp_path):
    """With validation on (so last.ckpt is not tied to validation) and a stop inside the second epoch."""
    import torch as T

    base = [f"data.root={toy}", "data.val=[train]", "data.samples_per_epoch=8", "stages.0.epochs=3",
            "stages.0.batch_size=4", "augment.affine_p=0.5", "augment.rotate_deg=30", "trainer.val_every_n_epochs=2"]
    full = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'full'}"])
    train(full, progress=False)
    stopped = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'part'}", "trainer.max_steps=3"])
    assert train(stopped, progress=False)["steps"] == 3
    last = tmp_path / "part" / full.run / "lightning" / "last.ckpt"
    assert T.load(last, map_location="cpu", weights_only=True)["global_step"] == 2  # the end of epoch 1
    resumed = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'part'}"])
    with _counting_steps() as ran:
        assert train(resumed, resume=True, progress=False)["steps"] == 6
    assert len(ran) == 4  # from the end of epoch 1 (step 2): steps 3-6 run
    a = load_file(str(tmp_path / "full" / full.run / "model.safetensors"))
    b = load_file(str(tmp_path / "part" / full.run / "model.safetensors"))
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-6, msg=k)


def test_segformer_with_dropout_resumes_to_the_same_weights(toy, tmp_path):
    """SegFormer's dropout and drop-path (on by default) draw from torch's global generator: seeded per
    batch, a resumed run (stopped inside the fine-tuning stage) ends with the uninterrupted run's weights."""
    base = [f"data.root={toy}", "data.samples_per_epoch=8", "data.val=[]", "stages.1.batch_size=4",
            "trainer.precision=32-true"]
    cfg = load_seg_config(SEGFORMER, base + [f"out_dir={tmp_path / 'full'}"])
    assert cfg.model.segformer.drop_path_rate > 0 and cfg.model.segformer.classifier_dropout_prob > 0
    # the toy config freezes a randomly initialized backbone in stage 0: said, not silent
    with pytest.warns(UserWarning, match=r"stages \[0\] freeze the backbone, but it is randomly initialized"):
        train(cfg, progress=False)
    assert train(load_seg_config(SEGFORMER, base + [f"out_dir={tmp_path / 'part'}", "trainer.max_steps=4"]),
                 progress=False)["steps"] == 4
    with _counting_steps() as ran:
        assert train(load_seg_config(SEGFORMER, base + [f"out_dir={tmp_path / 'part'}"]), resume=True,
                     progress=False)["steps"] == 6
    assert len(ran) == 2  # continued from step 4
    # without validation, no checkpoint but our last.ckpt: Lightning's default one wrote a full one per epoch
    for d in ("full", "part"):
        ckpts = sorted(p.relative_to(tmp_path / d / cfg.run) for p in (tmp_path / d / cfg.run).rglob("*.ckpt"))
        assert ckpts == [Path("lightning") / "last.ckpt"], ckpts
    a = load_file(str(tmp_path / "full" / cfg.run / "model.safetensors"))
    b = load_file(str(tmp_path / "part" / cfg.run / "model.safetensors"))
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-6, msg=k)


def test_a_finished_run_folder_is_not_overwritten_by_a_fresh_run(toy, tmp_path):
    cfg = load_seg_config(UNET, [f"data.root={toy}", f"out_dir={tmp_path}"])
    (tmp_path / cfg.run).mkdir()
    (tmp_path / cfg.run / "model.safetensors").write_bytes(b"weights")
    with pytest.raises(ValueError, match="holds a finished run's weights"):
        train(cfg, progress=False)
    assert not (tmp_path / cfg.run / "config.yaml").exists()


def test_resume_without_checkpoint_is_an_error(toy, tmp_path):
    cfg = load_seg_config(UNET, [f"data.root={toy}", f"out_dir={tmp_path}"])
    with pytest.raises(FileNotFoundError, match="no checkpoint to resume from"):
        train(cfg, resume=True, progress=False)


def test_ctrl_c_in_training_is_an_interrupt_that_says_how_to_resume(toy, tmp_path, monkeypatch, capsys):
    """Lightning turns Ctrl-C into sys.exit(1) and ignores SIGINT from then on: swapf train exited 1 with no
    word of --resume. It is a KeyboardInterrupt again (the CLI: exit 130), SIGINT handled as before."""
    import signal

    from pipelines.cli import main
    from seg.lightning_module import SegLightning

    real = SegLightning.training_step

    def step(self, batch, batch_idx):
        if self.current_epoch >= 1:
            raise KeyboardInterrupt
        return real(self, batch, batch_idx)

    monkeypatch.setattr(SegLightning, "training_step", step)
    cfg = load_seg_config(UNET, [f"data.root={toy}", f"out_dir={tmp_path}", "stages.0.epochs=3"])
    with pytest.raises(KeyboardInterrupt, match="--resume"):
        train(cfg, progress=False)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    rc = main(["train", "--config", str(UNET), f"data.root={toy}", f"out_dir={tmp_path / 'cli'}", "stages.0.epochs=3",
               "--no-progress"])
    assert rc == 130
    assert "swapf train: interrupted; `swapf train --config ... --resume` continues" in capsys.readouterr().err
    # the resumed run's train_seconds counts the part before the interrupt too (kept in the checkpoint)
    before = torch.load(cfg.run_dir / "lightning" / "last.ckpt", map_location="cpu", weights_only=True)
    first = next(v["seconds"] for k, v in before["callbacks"].items() if "TrainClock" in k)
    assert first > 0
    monkeypatch.setattr(SegLightning, "training_step", real)
    # the resumed part's clock stands still, so the run's train_seconds is exactly the part before
    import types

    import seg.training

    monkeypatch.setattr(seg.training, "time", types.SimpleNamespace(time=lambda: 1000.0))
    m = train(cfg, resume=True, progress=False)
    assert m["steps"] > 0 and m["train_seconds"] == round(first, 1)


def test_a_second_run_into_the_same_folder_is_refused_while_one_trains(toy, tmp_path):
    import fcntl

    cfg = load_seg_config(UNET, [f"data.root={toy}", f"out_dir={tmp_path}"])
    lock = tmp_path / f".{cfg.run}.train-lock"
    with open(lock, "a") as fh:  # what a running swapf train holds
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(ValueError, match="another swapf train is writing this run folder now"):
            train(cfg, progress=False)
    assert not cfg.run_dir.exists()
    train(cfg, progress=False)  # once it is free
    assert (cfg.run_dir / "model.safetensors").is_file() and not lock.exists()


def test_frozen_backbone_stage_keeps_encoder_fixed(toy, tmp_path):
    from seg.models import build_model

    cfg = load_seg_config(SEGFORMER, [f"data.root={toy}", f"out_dir={tmp_path}", "stages.1.epochs=1",
                                      "trainer.max_steps=1"])
    torch.manual_seed(cfg.seed)
    import lightning as L

    L.seed_everything(cfg.seed, verbose=False)
    ref = build_model(cfg.model, cfg.classes)
    train(cfg, progress=False)
    got = load_file(str(tmp_path / cfg.run / "model.safetensors"))
    enc = [k for k in got if k.startswith("core.net.segformer.")]
    head = [k for k in got if k.startswith("core.net.decode_head.") and k.endswith("weight")]
    ref_state = ref.state_dict()
    assert enc and all(torch.equal(got[k], ref_state[k]) for k in enc)
    assert any(not torch.equal(got[k], ref_state[k]) for k in head)


def test_public_api_names_are_functions():
    import seg.training  # noqa: F401  (importing the module must not shadow seg.train)
    import seg

    assert callable(seg.train) and seg.train.__module__ == "seg.training"
    assert callable(seg.load_model) and callable(seg.build_model) and callable(seg.evaluate)


def test_stage_schedule_warmup_cosine_and_stages(tmp_path):
    from seg.lightning_module import Stages

    cfg = load_seg_config(SEGFORMER, ["stages.0.epochs=2", "stages.0.batch_size=4", "stages.0.lr=0.01",
                                      "stages.0.warmup_epochs=1", "stages.1.epochs=3", "stages.1.batch_size=2",
                                      "stages.1.lr=0.001", "optim.min_lr_ratio=0.1"])
    s = Stages(cfg, n_train=8)
    assert s.steps == [4, 12] and s.total_epochs == 5
    assert [s.at_epoch(e).lr for e in range(5)] == [0.01, 0.01, 0.001, 0.001, 0.001]
    assert s.at_epoch(0).freeze_backbone and not s.at_epoch(2).freeze_backbone
    lrs = [s.lr_at(t) for t in range(16)]
    assert lrs[0] == pytest.approx(0.005) and lrs[1] == pytest.approx(0.01)  # warm-up over 2 steps
    assert lrs[2] == pytest.approx(lrs[1])  # cosine in stage 1 after the warm-up, from the peak
    assert lrs[3] == pytest.approx(0.01 * 0.1)  # ... to the floor on the stage's last step (it stopped short)
    assert lrs[4] == pytest.approx(0.001)  # stage 2 restarts at its own lr
    import math

    assert lrs[10] == pytest.approx(0.001 * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 6 / 11))))
    assert lrs[15] == pytest.approx(0.0001) and min(lrs[4:]) >= 0.0001 - 1e-12


def test_precision_policy_cpu_bf16_only_where_native(monkeypatch):
    import seg.training as T

    cfg = load_seg_config(UNET)
    monkeypatch.setattr(T.torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(T, "cpu_has_fast_bf16", lambda: True)
    assert T.resolve_precision(cfg) == "bf16-mixed"
    monkeypatch.setattr(T, "cpu_has_fast_bf16", lambda: False)
    assert T.resolve_precision(cfg) == "32-true"
    monkeypatch.setattr(T.torch.cuda, "is_available", lambda: True)
    assert T.resolve_precision(cfg) == "16-mixed"
    cfg = load_seg_config(UNET, ["trainer.precision=32-true"])
    assert T.resolve_precision(cfg) == "32-true"  # the config's choice always wins


def _one_second_per_step(monkeypatch) -> None:
    """Lightning's Timer reads a fake clock that shows one second per optimizer step (set at the start of
    training and after each batch), so the steps at which a time cap bites are exact."""
    import types

    import lightning.pytorch.callbacks.timer as timer_mod

    clock = {"t": 0.0}
    monkeypatch.setattr(timer_mod, "time", types.SimpleNamespace(monotonic=lambda: clock["t"]))
    Timer = timer_mod.Timer
    for hook in ("on_train_start", "on_train_batch_end"):
        def wrapped(self, trainer, *a, _orig=getattr(Timer, hook), **k):
            clock["t"] = float(trainer.global_step)
            return _orig(self, trainer, *a, **k)
        monkeypatch.setattr(Timer, hook, wrapped)


@pytest.mark.slow
def test_a_run_cut_by_max_time_says_so(toy, tmp_path, capsys, monkeypatch):
    """trainer.max_time stops a run, says so, and counts the whole run's time across resumes.

    Lightning's Timer reads a fake clock that shows one second per optimizer step, so the steps at which
    the caps bite are exact: no wall-clock timing in a unit test.
    """
    import json

    _one_second_per_step(monkeypatch)

    def capped(seconds: int):
        return load_seg_config(UNET, [f"data.root={toy}", f"out_dir={tmp_path}", "data.samples_per_epoch=4",
                                      "stages.0.epochs=5000", "stages.0.batch_size=2",
                                      f'trainer.max_time="00:00:00:{seconds:02d}"', "trainer.val_every_n_epochs=100000"])

    cfg = capped(5)
    m = train(cfg, progress=False)
    assert (m["planned_steps"], m["steps"]) == (10000, 5)  # 5 "seconds": 5 steps, inside epoch 3
    assert m["stopped_early"] == "after 5 of 10000 planned steps (trainer.max_time 00:00:00:05)"
    assert json.loads((tmp_path / cfg.run / "metrics.json").read_text())["stopped_early"] == m["stopped_early"]
    out = capsys.readouterr().out
    assert "the learning-rate schedule did not finish" in out and "resumed run" not in out
    # resuming with the same cap restarts at the last complete epoch (step 4, 4 s used) and stops at 5 again
    again = train(cfg, resume=True, progress=False)
    assert again["steps"] == 5
    out = capsys.readouterr().out
    assert "this resumed run stopped at trainer.max_time (00:00:00:05) again" in out
    assert "(1 step(s) added from the checkpoint)" in out
    more = train(capped(9), resume=True, progress=False)  # a later cap: the run goes on, from step 4 to 9
    assert more["steps"] == 9
    assert "the learning-rate schedule did not finish" in capsys.readouterr().out
    full = load_seg_config(UNET, [f"data.root={toy}", f"out_dir={tmp_path / 'full'}", "data.samples_per_epoch=4",
                                  "stages.0.epochs=1", "stages.0.batch_size=2"])
    m = train(full, progress=False)
    assert m["planned_steps"] == 2 and m["steps"] == 2 and "stopped_early" not in m


def test_anneal_to_max_time_compresses_the_schedule_to_the_cap(toy, tmp_path, monkeypatch):
    """trainer.anneal_to_max_time: the learning rate follows the time left (the remaining steps spread over
    it, less a 2 % slack), so a run the cap stops ends at the schedule's final rate. Fake clock (one second
    per step), as above."""
    from seg.lightning_module import SegLightning, Stages

    _one_second_per_step(monkeypatch)
    lrs: list[float] = []
    original = SegLightning.train_loss

    def recording(self, images, masks):
        lrs.append(self.trainer.optimizers[0].param_groups[0]["lr"])
        return original(self, images, masks)

    monkeypatch.setattr(SegLightning, "train_loss", recording)
    over = [f"data.root={toy}", f"out_dir={tmp_path}", "data.samples_per_epoch=4", "stages.0.epochs=50",
            "stages.0.batch_size=2", "stages.0.warmup_epochs=0", 'trainer.max_time="00:00:00:05"',
            "trainer.val_every_n_epochs=100000", "trainer.anneal_to_max_time=true"]
    cfg = load_seg_config(UNET, over)
    m = train(cfg, progress=False)
    s = Stages(cfg, n_train=4)
    assert (m["planned_steps"], m["steps"]) == (100, 5)
    assert "annealed to the cap" in m["stopped_early"]
    # the scheduler steps before the clock ticks: from step 1 at 0 s, step k (at k - 1 s) runs at the
    # schedule's step max(k, 1 + 99 (k - 1) / 5 - 2)
    assert lrs == pytest.approx([s.lr_at(0)] + [s.lr_at(max(k, int(1 + 99 * (k - 1) / 5 - 2))) for k in range(1, 5)])
    assert lrs[4] < 0.5 * s.lr_at(4)  # far below where the step count alone would be


def test_anneal_to_max_time_needs_a_cap_and_a_single_stage():
    from localize.schema import ConfigError
    from seg.lightning_module import Stages, lr_factor

    with pytest.raises(ConfigError, match="anneal_to_max_time: true needs trainer.max_time"):
        load_seg_config(UNET, ["trainer.anneal_to_max_time=true"])
    with pytest.raises(ConfigError, match="anneal_to_max_time: true needs a single stage, got 2"):
        load_seg_config(SEGFORMER, ["trainer.anneal_to_max_time=true", 'trainer.max_time="00:00:10:00"'])
    cfg = load_seg_config(UNET, ["stages.0.epochs=50", "stages.0.batch_size=2", "stages.0.warmup_epochs=0"])
    s = Stages(cfg, n_train=4)  # 100 steps
    base = cfg.stages[0].lr
    clock = [0.0]
    f = lr_factor(s, base, lambda: clock[0], "00:00:01:00")
    assert f(1) == pytest.approx(s.lr_at(1) / base)  # step 1 at 0 s: the origin
    clock[0] = 30.0  # half the minute gone at step 3: 1 + 99 / 2 - 2 slack = step 48
    assert f(3) == pytest.approx(s.lr_at(48) / base) and f(60) == pytest.approx(s.lr_at(60) / base)
    assert lr_factor(s, base)(3) == pytest.approx(s.lr_at(3) / base)  # no clock: the step schedule


def test_anneal_to_max_time_leaves_a_run_that_fits_its_cap_on_the_step_schedule():
    """The start-up before the first step (data workers, first batches) and timing jitter within the
    slack do not move the learning rate of a run that fits its cap: the same seed trains the same
    weights however long the start took (before, 10 s of start-up moved step 1 to step 16)."""
    from seg.lightning_module import Stages, lr_factor

    cfg = load_seg_config(UNET, ["stages.0.epochs=50", "stages.0.batch_size=2", "stages.0.warmup_epochs=5"])
    s = Stages(cfg, n_train=4)  # 100 steps
    base = cfg.stages[0].lr
    for startup in (0.0, 10.0, 40.0):
        for jitter in (0.0, 0.3):
            clock = [startup]
            f = lr_factor(s, base, lambda: clock[0], "00:00:01:00")
            got = []
            for k in range(1, 101):  # 0.19 s a step, jittered: 100 steps in 19 s of the 60 left after start-up
                got.append(f(k))
                clock[0] += 0.19 * (1 + jitter * (-1) ** k)
            assert got == [s.lr_at(k) / base for k in range(1, 101)], (startup, jitter)


def test_a_data_error_leaves_no_run_folder_behind(tmp_path):
    cfg = load_seg_config(UNET, [f"data.root={tmp_path / 'nowhere'}", f"out_dir={tmp_path / 'runs'}"])
    with pytest.raises((ValueError, FileNotFoundError), match="nowhere"):
        train(cfg, progress=False)
    assert not (tmp_path / "runs").exists()  # nothing at all: no run folder, no logs


def test_backbone_trains_again_after_its_frozen_stage(toy, tmp_path, monkeypatch):
    """Frozen: eval mode and no gradients; the next stage: training mode again, validation between them."""
    from seg.lightning_module import SegLightning

    seen: list[tuple[int, bool, bool, bool]] = []
    original = SegLightning.train_loss

    def recording(self, images, masks):
        b = self.model.backbone()
        seen.append((self.current_epoch, b.training, all(m.training for m in b.modules()),
                     all(p.requires_grad for p in b.parameters())))
        return original(self, images, masks)

    monkeypatch.setattr(SegLightning, "train_loss", recording)
    cfg = load_seg_config(SEGFORMER, [f"data.root={toy}", f"out_dir={tmp_path}", "data.val=[train]",
                                      "data.samples_per_epoch=4", "stages.0.epochs=1", "stages.0.batch_size=2",
                                      "stages.1.epochs=2", "stages.1.batch_size=2", "trainer.val_every_n_epochs=1"])
    assert cfg.stages[0].freeze_backbone and not cfg.stages[1].freeze_backbone
    train(cfg, progress=False)
    assert {e for e, *_ in seen} == {0, 1, 2}
    assert all(tuple(flags) == (False, False, False) for e, *flags in seen if e == 0)
    assert all(tuple(flags) == (True, True, True) for e, *flags in seen if e > 0)


def test_fractional_warmup_peaks_at_the_stage_lr():
    from seg.lightning_module import Stages

    cfg = load_seg_config(UNET, ["stages.0.epochs=4", "stages.0.batch_size=8", "stages.0.lr=0.01",
                                 "stages.0.warmup_epochs=0.5"])
    s = Stages(cfg, n_train=40)  # 5 steps an epoch: a warm-up of 2.5 steps
    lrs = [s.lr_at(t) for t in range(20)]
    assert lrs[:3] == pytest.approx([0.004, 0.008, 0.01])
    assert max(lrs) == pytest.approx(0.01) and lrs[3] <= 0.01


def test_ddp_looks_for_unused_parameters_only_when_a_stage_freezes_the_backbone(monkeypatch):
    import seg.training as T

    frozen = load_seg_config(SEGFORMER)
    assert frozen.stages[0].freeze_backbone
    monkeypatch.setattr(T.torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(T.torch.cuda, "device_count", lambda: 4)
    assert T.resolve_strategy(frozen) == "ddp_find_unused_parameters_true"  # auto on 4 GPUs is DDP
    assert T.resolve_strategy(load_seg_config(SEGFORMER, ["trainer.strategy=ddp", "trainer.devices=2"])) == "ddp_find_unused_parameters_true"
    assert T.resolve_strategy(load_seg_config(SEGFORMER, ["trainer.devices=1"])) == "auto"
    assert T.resolve_strategy(load_seg_config(SEGFORMER, ["trainer.strategy=fsdp"])) == "fsdp"  # the user's choice stands
    assert T.resolve_strategy(load_seg_config(UNET)) == "auto"  # no frozen stage: plain DDP, no search
    monkeypatch.setattr(T.torch.cuda, "is_available", lambda: False)
    assert T.resolve_strategy(frozen) == "auto"  # one CPU process


def test_a_setting_added_after_a_run_counts_as_its_default(tmp_path):
    """A run's stored config.yaml lacks options added to the schema later: it had their defaults, so the
    checkpoint stays current (no retraining) unless the config sets such an option to something else."""
    import yaml

    from localize.schema import to_dict
    from seg.training import config_changes

    cfg = load_seg_config(SEGFORMER)
    stored = to_dict(cfg)
    del stored["model"]["normalize"]  # as written before the option existed
    for stage in stored["stages"]:  # also inside list items
        del stage["warmup_epochs"]
    stored["loss"]["dice_weight"] = cfg.loss.dice_weight + 0.25
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(stored))
    assert config_changes(cfg, path) == [f"loss.dice_weight: {cfg.loss.dice_weight + 0.25!r} -> {cfg.loss.dice_weight!r}"]
    other = load_seg_config(SEGFORMER, ["model.normalize=image"])
    assert "model.normalize: 'dataset' -> 'image'" in config_changes(other, path)
    stored["model"]["renamed_since"] = 1  # a stored key the schema no longer has: compared as stored
    path.write_text(yaml.safe_dump(stored))
    assert "model.renamed_since: 1 -> None" in config_changes(cfg, path)


def test_zero_weight_class_contributes_nothing(tmp_path):
    import torch
    import torch.nn.functional as F
    from seg.config import load_seg_config
    from seg.data import build_datasets
    from seg.lightning_module import SegLightning
    from seg.models import build_model
    from seg.toydata import write_toy_dataset
    write_toy_dataset(tmp_path / "train", 4, 64, 3, seed=0)
    torch.manual_seed(0)
    cfg = load_seg_config(Path(__file__).resolve().parents[1] / "configs/seg/unet_tiny_toy3-64.yaml",
                          [f"data.root={tmp_path}", "loss.class_weights=[0, 1, 1]", "loss.dice_weight=0"])
    ds, _ = build_datasets(cfg)
    module = SegLightning(build_model(cfg.model, cfg.classes), cfg, len(ds))
    images = torch.stack([ds[i][0] for i in range(2)])
    masks = torch.zeros((2,) + images.shape[2:], dtype=torch.long)
    masks[0, 10, 10] = 1
    with torch.no_grad():
        logits = module.model(images)
        got = module.loss(logits, masks)
        want = F.cross_entropy(logits[0:1, :, 10:11, 10:11].float(), masks[0:1, 10:11, 10:11])
    assert float(got) == pytest.approx(float(want), rel=1e-5)


def test_bad_resume_files_and_unknown_encoders_are_clear_errors_before_the_run_folder(toy, tmp_path):
    """--resume-from a file that is not a Lightning checkpoint, or one of another model, and an unknown
    encoder: one clear error naming the file or key, raised before the run folder is written."""
    from localize.schema import ConfigError

    base = [f"data.root={toy}", "data.samples_per_epoch=4", "stages.0.epochs=1", "stages.0.batch_size=2"]
    cfg = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'runs'}"])
    run = tmp_path / "runs" / cfg.run
    not_ckpt = tmp_path / "map.png"
    not_ckpt.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)
    with pytest.raises(ValueError, match=r"map\.png: cannot read it as a Lightning checkpoint"):
        train(cfg, resume=str(not_ckpt), progress=False)
    other = tmp_path / "other.ckpt"
    torch.save({"state_dict": {"net.weight": torch.zeros(3)}, "global_step": 5}, other)
    with pytest.raises(ValueError, match=r"other\.ckpt: a checkpoint of another model"):
        train(cfg, resume=str(other), progress=False)
    # the same model, saved without the weights' average, resumed with it: said so, not "another model"
    from seg.lightning_module import SegLightning
    from seg.models import build_model

    plain = tmp_path / "plain.ckpt"
    torch.save({"state_dict": SegLightning(build_model(cfg.model, cfg.classes), cfg, 4).state_dict(), "global_step": 1},
               plain)
    with_ema = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'runs'}", "optim.ema_decay=0.9"])
    with pytest.raises(ValueError, match=r"plain\.ckpt: a checkpoint of a run without the weights' moving average, "
                                         r"resumed with it; expected the run's own optim.ema_decay \(0\)"):
        train(with_ema, resume=str(plain), progress=False)
    bad = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'runs'}", "model.name=unet", "model.encoder=foo"])
    with pytest.raises(ConfigError, match=r"model\.encoder: got 'foo'"):
        train(bad, progress=False)
    assert not run.exists()  # nothing half-written


def test_ema_update_follows_its_formula_and_ramps_up():
    """ema <- d ema + (1 - d) w, d = min(decay, (1 + n) / (10 + n)); integer buffers copied."""
    from seg.lightning_module import ema_update

    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.BatchNorm1d(2))
    import copy

    ema = copy.deepcopy(model).requires_grad_(False)
    start = {k: v.clone() for k, v in ema.state_dict().items()}
    with torch.no_grad():
        for p in model.parameters():
            p.add_(1.0)
        model[1].num_batches_tracked += 5
    d = ema_update(ema, model, 0.999, 0)
    assert d == pytest.approx(0.1)  # the ramp: a first update moves the average most of the way
    for k, v in ema.state_dict().items():
        if v.is_floating_point():
            torch.testing.assert_close(v, 0.1 * start[k] + 0.9 * model.state_dict()[k])
    assert int(ema[1].num_batches_tracked) == 5
    assert ema_update(ema, model, 0.99, 10_000) == 0.99  # the ramp ends at the decay
    assert all(not p.requires_grad for p in ema.parameters())


@pytest.mark.slow
def test_training_with_ema_saves_the_average_and_resumes_to_it(toy, tmp_path):
    """optim.ema_decay: the run folder keeps the moving average (not the last step's weights), its
    validation scores it, and a stopped run resumed ends with the uninterrupted run's average."""
    from seg.checkpoint import load_model
    from seg.data import build_datasets
    from seg.lightning_module import SegLightning

    base = [f"data.root={toy}", "data.samples_per_epoch=8", "stages.0.epochs=3", "stages.0.batch_size=4",
            "optim.ema_decay=0.5"]
    full = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'full'}"])
    m = train(full, progress=False)
    assert "moving average of the weights (optim.ema_decay 0.5)" in m["selected"]
    ck = torch.load(tmp_path / "full" / full.run / "lightning" / "last.ckpt", map_location="cpu", weights_only=True)
    state = ck["state_dict"]
    assert int(state["ema_updates"]) == m["steps"] == 6
    saved = load_file(str(tmp_path / "full" / full.run / "model.safetensors"))
    ema = {k[len("ema."):]: v for k, v in state.items() if k.startswith("ema.")}
    last = {k[len("model."):]: v for k, v in state.items() if k.startswith("model.")}
    floats = [k for k in saved if saved[k].is_floating_point()]
    for k in floats:
        torch.testing.assert_close(saved[k], ema[k], rtol=0, atol=0, msg=k)
    assert any(not torch.equal(saved[k], last[k]) for k in floats)  # the average, not the last step
    # the saved average loads as the run's model
    ds, _ = build_datasets(full)
    assert isinstance(load_model(tmp_path / "full" / full.run, "cpu"), torch.nn.Module)
    module = SegLightning(load_model(tmp_path / "full" / full.run, "cpu"), full, len(ds))
    assert module.inference_model is module.ema
    # stop and resume: the same average
    assert train(load_seg_config(UNET, base + [f"out_dir={tmp_path / 'part'}", "trainer.max_steps=4"]),
                 progress=False)["steps"] == 4
    with pytest.raises(ValueError, match=r"--resume with a changed config: optim.ema_decay: 0.5 -> 0.9"):
        train(load_seg_config(UNET, base[:-1] + ["optim.ema_decay=0.9", f"out_dir={tmp_path / 'part'}"]), resume=True,
              progress=False)
    assert train(load_seg_config(UNET, base + [f"out_dir={tmp_path / 'part'}"]), resume=True, progress=False)["steps"] == 6
    b = load_file(str(tmp_path / "part" / full.run / "model.safetensors"))
    for k in saved:
        torch.testing.assert_close(saved[k], b[k], rtol=0, atol=1e-6, msg=k)
    from localize.schema import ConfigError

    with pytest.raises(ConfigError, match=r"optim.ema_decay: 1.0, expected 0 \(off\) or a decay in \(0, 1\)"):
        load_seg_config(UNET, [f"data.root={toy}", "optim.ema_decay=1.0"])
    # half-precision weights (Lightning casts the average too): a 0.001 step is below bf16's resolution
    with pytest.raises(ConfigError, match=r"optim.ema_decay: 0.5 with trainer.precision 'bf16-true'"):
        load_seg_config(UNET, base + ["trainer.precision=bf16-true"])
    assert load_seg_config(UNET, base + ["trainer.precision=bf16-mixed"]).optim.ema_decay == 0.5
    # validation during training scores the average: its last epoch's mIoU is that of the saved weights
    # (in fp32: a CPU with native bf16 would validate under bf16 autocast, the final scoring in fp32)
    import csv

    val = load_seg_config(UNET, base + ["data.val=[train]", "trainer.select=last", "trainer.precision=32-true",
                                        f"out_dir={tmp_path / 'val'}"])
    mv = train(val, progress=False)
    rows = [r for r in csv.DictReader(open(tmp_path / "val" / val.run / "logs" / "csv" / "metrics.csv"))
            if r.get("val/mIoU")]
    assert float(rows[-1]["val/mIoU"]) == pytest.approx(mv["val"]["mIoU"], abs=1e-6)


def test_a_config_built_in_python_is_checked_before_training(tmp_path):
    """seg.train(cfg) checks a config edited in Python as a YAML file is checked (epochs 0 saved random
    weights as a finished run)."""
    from localize.schema import ConfigError

    cfg = load_seg_config(UNET, [f"out_dir={tmp_path}"])
    cfg.stages[0].epochs = 0
    with pytest.raises(ConfigError, match=r"seg.train: cfg: stages\[0\]: epochs: 0, expected a positive number"):
        train(cfg, progress=False)
    assert not any(tmp_path.iterdir())  # nothing written


def test_metrics_by_hand_and_the_confusion_csv_keeps_rows_as_truth(tmp_path):
    """IoU, mIoU and pixel accuracy against numbers worked out by hand; the CSV the localizer reads for
    class reliability keeps rows = truth (an asymmetric matrix: a transposed file would pass a symmetric
    one unseen, as every reliability test's fixture is)."""
    from localize.swapf.observation import read_confusion
    from seg.metrics import summarize, write_confusion

    cm = np.array([[8, 2, 0, 0], [0, 5, 5, 0], [1, 0, 9, 0], [0, 0, 0, 0]])  # class d: absent from truth and prediction
    m = summarize(cm, ["a", "b", "c", "d"])
    # a: 8 / (10 + 9 - 8) = 8/11; b: 5 / (10 + 7 - 5) = 5/12; c: 9 / (10 + 14 - 9) = 9/15; d: None
    assert m["iou"] == pytest.approx({"a": 8 / 11, "b": 5 / 12, "c": 0.6, "d": None})
    assert m["mIoU"] == pytest.approx((8 / 11 + 5 / 12 + 0.6) / 3)  # d left out, not counted as 0
    assert m["pixel_accuracy"] == pytest.approx(22 / 30) and m["pixels"] == 30  # not the mean class accuracy
    write_confusion(cm, ["a", "b", "c", "d"], tmp_path / "c.csv")
    names, got = read_confusion(tmp_path / "c.csv")
    assert names == ["a", "b", "c", "d"] and np.array_equal(got, cm)


def test_dropout_masks_are_seeded_per_epoch_batch_and_process():
    """The per-batch seed of dropout and drop-path: another epoch, batch, process or run seed gives other
    masks (a seed without the epoch would repeat every epoch's masks; the resume tests cannot see that)."""
    from seg.lightning_module import batch_seed

    base = batch_seed(0, 3, 5, 0)
    assert base == batch_seed(0, 3, 5, 0)
    others = [batch_seed(1, 3, 5, 0), batch_seed(0, 4, 5, 0), batch_seed(0, 3, 6, 0), batch_seed(0, 3, 5, 1),
              batch_seed(0, 5, 3, 0)]
    assert len(set(others + [base])) == 6


@pytest.mark.parametrize("precision", ["bf16-true", "64-true"])
def test_true_precisions_train_and_the_checkpoint_loads(toy, tmp_path, precision):
    """Lightning's *-true precisions cast the weights, not the uint8 batch: the model's forward made the
    batch float32 whatever the weights were, and the first convolution failed (review finding). The saved
    weights load as a float32 model for inference."""
    from seg.checkpoint import load_model

    cfg = load_seg_config(UNET, [f"data.root={toy}", f"out_dir={tmp_path}", "data.samples_per_epoch=4",
                                 "stages.0.epochs=1", f"trainer.precision={precision}",
                                 "loss.class_weights=[1.0, 2.0, 3.0]"])  # the weights buffer is cast too
    m = train(cfg, progress=False)
    assert m["steps"] == 1
    model = load_model(tmp_path / cfg.run, "cpu")
    assert model.mean.dtype == torch.float32
    labels = model.predict(np.zeros((64, 64, 3), np.uint8))
    assert labels.shape == (64, 64)


@pytest.mark.slow
def test_a_moved_run_folder_resumes_with_its_best_score_and_resume_from_checks_the_owners_config(toy, tmp_path):
    """Lightning restores the best validation score only when the checkpoint's absolute folder is the
    current one: a run folder moved before --resume lost it, and the next validation overwrote best.ckpt
    however low its score. --resume-from is checked against the config of the run that wrote the
    checkpoint (the new run folder's may not exist), refuses a checkpoint without one, and keeps the
    guards of a run folder other than the checkpoint's own."""
    import shutil

    base = [f"data.root={toy}", "data.val=[train]", "data.samples_per_epoch=8", "stages.0.epochs=3",
            "stages.0.batch_size=4", "trainer.val_every_n_epochs=1", "trainer.select=best"]
    stopped = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'a'}", "trainer.max_steps=4"])
    train(stopped, progress=False)
    last = tmp_path / "a" / stopped.run / "lightning" / "last.ckpt"

    def best_state(path):
        ck = torch.load(path, map_location="cpu", weights_only=True)
        (state,) = [v for k, v in ck["callbacks"].items() if k.startswith("ModelCheckpoint")]
        return state

    before = best_state(last)
    assert before["best_model_score"] is not None
    shutil.copytree(tmp_path / "a", tmp_path / "b")  # the folder moved: another absolute path
    moved = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'b'}"])
    with pytest.warns() as seen:
        train(moved, resume=True, progress=False)
    assert not [w for w in seen if "dirpath has changed" in str(w.message)]
    after = best_state(tmp_path / "b" / moved.run / "lightning" / "last.ckpt")
    assert float(after["best_model_score"]) >= float(before["best_model_score"])  # the score came along
    assert Path(after["best_model_path"]).parent == (tmp_path / "b" / moved.run / "lightning").resolve()

    # --resume-from into a new run: checked against the checkpoint's own run's config
    changed = load_seg_config(UNET, base + [f"out_dir={tmp_path / 'c'}", "stages.0.lr=0.01"])
    with pytest.raises(ValueError, match=r"a/unet_tiny_toy3-64/config.yaml: --resume with a changed config: "
                                         r"stages.0.lr: 0.003 -> 0.01"):
        train(changed, resume=str(last), progress=False)
    loose = tmp_path / "loose" / "x" / "last.ckpt"
    loose.parent.mkdir(parents=True)
    shutil.copy(last, loose)
    with pytest.raises(ValueError, match=r"last.ckpt: no config.yaml in the run folder it belongs to"):
        train(load_seg_config(UNET, base + [f"out_dir={tmp_path / 'c'}"]), resume=str(loose), progress=False)
    with pytest.raises(ValueError, match=r"b/unet_tiny_toy3-64: holds an earlier run's checkpoints"):
        train(load_seg_config(UNET, base + [f"out_dir={tmp_path / 'b'}"]), resume=str(last), progress=False)
    assert not (tmp_path / "c").exists()


def test_the_run_lock_is_taken_on_the_file_at_its_path(tmp_path, monkeypatch):
    """A run that opened the lock file just before its holder removed it locked a deleted file, and a third
    run could lock a new one beside it: two runs in one folder. The lock is retried on the path's file."""
    import fcntl

    from seg.training import _run_lock

    run_dir = tmp_path / "run"
    lock = tmp_path / ".run.train-lock"
    real, calls = fcntl.flock, []

    def flock(fh, op):
        calls.append(op)
        if len(calls) == 1:
            lock.unlink()  # the holder ends between this run's open and its lock
        return real(fh, op)

    monkeypatch.setattr(fcntl, "flock", flock)
    with _run_lock(run_dir):
        assert len(calls) == 2 and lock.exists()  # locked again, on the file now at the path
    assert not lock.exists()


def test_a_file_system_without_flock_trains_unguarded_with_a_warning(tmp_path, monkeypatch):
    """Lustre without -o flock (ENOSYS) or NFS without lockd (ENOLCK): every flock error was reported as
    another run holding the folder, so training there was impossible. Only EAGAIN / EACCES mean held."""
    import errno
    import fcntl

    from seg.training import _run_lock

    def no_flock(fh, op):
        raise OSError(errno.ENOSYS, "Function not implemented")

    monkeypatch.setattr(fcntl, "flock", no_flock)
    with pytest.warns(UserWarning, match="cannot lock .*Function not implemented.*training without the check"):
        with _run_lock(tmp_path / "run"):
            ran = True
    assert ran and not (tmp_path / ".run.train-lock").exists()

    def held(fh, op):
        raise BlockingIOError(errno.EAGAIN, "Resource temporarily unavailable")

    monkeypatch.setattr(fcntl, "flock", held)
    with pytest.raises(ValueError, match="another swapf train is writing this run folder now"):
        with _run_lock(tmp_path / "run"):
            pass


def test_training_output_leaves_out_lightnings_cloud_tip_and_its_own_deprecation(caplog):
    """Inside ``train`` Lightning's advertisement for its cloud logger and the LeafSpec deprecation of its
    own pytree code are dropped; other warnings and Lightning's other messages still show."""
    import logging
    import warnings

    from lightning.pytorch.utilities.rank_zero import rank_zero_info

    from seg.training import _quiet_lightning

    caplog.set_level(logging.INFO)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        with _quiet_lightning():
            rank_zero_info("\U0001f4a1 Tip: For seamless cloud logging and experiment tracking, try installing [litlogger]")
            rank_zero_info("GPU available: False, used: False")
            warnings.warn("`isinstance(treespec, LeafSpec)` is deprecated, use `isinstance(treespec, TreeSpec)`",
                          DeprecationWarning)
            warnings.warn("a warning of the run itself")
    messages = [r.getMessage() for r in caplog.records]
    assert "GPU available: False, used: False" in messages
    assert not any("litlogger" in m for m in messages)
    assert [str(w.message) for w in seen] == ["a warning of the run itself"]
    # outside the context nothing is filtered
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        warnings.warn("`isinstance(treespec, LeafSpec)` is deprecated", DeprecationWarning)
    assert len(seen) == 1
