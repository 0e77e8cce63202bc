"""The LightningModule and DataModule of a run: loss, stages, AdamW + warm-up/cosine, validation metrics."""

from __future__ import annotations

import math
import sys
from typing import Callable, Optional

import lightning as L
import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

from localize.taxonomy import IGNORE
from seg.config import SegConfig, StageConfig
from seg.data import EpochSampler, TileDataset, TrainDataset, steps_per_epoch
from seg.metrics import confusion_metric, summarize
from seg.models import SegModel



def batch_seed(seed: int, epoch: int, batch_idx: int, rank: int) -> int:
    """The seed of torch's generator for one training batch (dropout, drop-path masks): a function of the
    run's seed, the epoch, the batch and the process, so masks differ from batch to batch and epoch to
    epoch, and a resumed run draws those of the uninterrupted one."""
    return int(np.random.SeedSequence([seed, epoch, batch_idx, rank]).generate_state(1, np.uint64)[0])

class Stages:
    """The schedule: stage of an epoch, and the learning rate at a global optimizer step."""

    def __init__(self, cfg: SegConfig, n_train: int, world_size: int = 1):
        self.stages = list(cfg.stages)
        self.min_ratio = cfg.optim.min_lr_ratio
        acc = cfg.trainer.accumulate_grad_batches
        self.steps = [s.epochs * steps_per_epoch(n_train, s.batch_size, world_size, acc) for s in self.stages]
        self.warmup = [s.warmup_epochs * steps_per_epoch(n_train, s.batch_size, world_size, acc) for s in self.stages]

    @property
    def total_epochs(self) -> int:
        return sum(s.epochs for s in self.stages)

    def at_epoch(self, epoch: int) -> StageConfig:
        e = 0
        for s in self.stages:
            e += s.epochs
            if epoch < e:
                return s
        return self.stages[-1]

    def lr_at(self, step: int) -> float:
        """Linear warm-up then cosine annealing to ``min_lr_ratio * lr``, restarted in each stage."""
        for s, n, warm in zip(self.stages, self.steps, self.warmup):
            if step < n or s is self.stages[-1]:
                t = min(step, n - 1)
                if warm > 0 and t < warm:  # (a fractional warm-up ends at the peak, never above it)
                    return s.lr * min(1.0, (t + 1) / warm)
                frac = (t - warm) / max(1.0, n - 1 - warm)  # the stage's last step at the floor
                cos = 0.5 * (1.0 + math.cos(math.pi * min(1.0, frac)))
                return s.lr * (self.min_ratio + (1.0 - self.min_ratio) * cos)
            step -= n
        return self.stages[-1].lr * self.min_ratio


def cell_majority(masks: torch.Tensor, s: int, num_classes: int) -> torch.Tensor:
    """``(B, H, W)`` class ids (255 ignored) -> ``(B, H // s, W // s)``: each s x s cell's most frequent
    labelled class (ties: the lowest id), 255 where the cell has no labelled pixel; a remainder of fewer
    than s rows or columns is left out. One ``bincount`` of (cell, class) pairs; a one-hot per pixel, pooled,
    gave the same labels and made the demo's training step 1.19x slower (benchmarks/results/seg_loss_stride.md)."""
    b, H, W = masks.shape
    h, w, k = H // s, W // s, num_classes + 1
    m = masks[:, :h * s, :w * s].long()
    m = torch.where((m >= 0) & (m < num_classes), m, torch.full_like(m, num_classes))  # ignore -> class k - 1
    dev = m.device
    cell = (torch.arange(b, device=dev).view(b, 1, 1) * (h * w) + (torch.arange(h * s, device=dev) // s).view(1, -1, 1) * w
            + (torch.arange(w * s, device=dev) // s).view(1, 1, -1))
    counts = torch.bincount((cell * k + m).flatten(), minlength=b * h * w * k).view(b, h, w, k)[..., :num_classes]
    best = counts.argmax(-1)  # the first maximum: the lowest id
    return torch.where(counts.sum(-1) > 0, best, torch.full_like(best, IGNORE))


class SegLightning(L.LightningModule):
    """Trains a :class:`SegModel`; logs ``train/loss``, ``val/mIoU``, ``val/pixel_accuracy``, ``val/iou_<class>``."""

    def __init__(self, model: SegModel, cfg: SegConfig, n_train: int):
        super().__init__()
        self.model = model
        self.cfg = cfg
        self.n_train = n_train
        w = cfg.loss.class_weights
        self.register_buffer("class_weights", torch.tensor(w, dtype=torch.float32) if w else None, persistent=False)
        self.dice = None
        if cfg.loss.dice_weight > 0:
            from segmentation_models_pytorch.losses import DiceLoss

            self.dice = DiceLoss(mode="multiclass", ignore_index=IGNORE, from_logits=True)
        self.val_cm = confusion_metric(len(cfg.classes))
        self.last_val: Optional[dict] = None
        self._frozen: Optional[bool] = None
        # the moving average of the weights (optim.ema_decay): a submodule, so Lightning's checkpoints hold it
        # and a resumed run continues it; never trained itself
        self.ema: Optional[SegModel] = None
        if cfg.optim.ema_decay > 0:
            import copy

            self.ema = copy.deepcopy(model).requires_grad_(False)
            self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))
        self._ema_n: Optional[int] = None  # ema_updates as a Python int, read from the buffer once per fit

    @property
    def inference_model(self) -> SegModel:
        """What validation scores and the run folder keeps: the weights' moving average when on."""
        return self.ema if self.ema is not None else self.model

    def optimizer_step(self, *args, **kwargs) -> None:
        super().optimizer_step(*args, **kwargs)
        if self.ema is not None:
            if self._ema_n is None:  # once per fit, after a resume restored the buffer (one device sync)
                self._ema_n = int(self.ema_updates)
            ema_update(self.ema, self.model, self.cfg.optim.ema_decay, self._ema_n)
            self._ema_n += 1
            self.ema_updates += 1  # the checkpoint's copy of the count, updated on the device

    # ------------------------------------------------------------------ schedule
    def schedule(self) -> Stages:
        world = self.trainer.world_size if self._trainer is not None else 1
        return Stages(self.cfg, self.n_train, world)

    def _apply_freeze(self) -> None:
        stage = self.schedule().at_epoch(self.current_epoch)
        if stage.freeze_backbone != self._frozen:
            for p in self.model.backbone().parameters():
                p.requires_grad_(not stage.freeze_backbone)
            self._frozen = stage.freeze_backbone
        # frozen = fixed normalization statistics and no dropout too; unfrozen = training mode again
        # (Lightning does not call train() at each epoch, and its validation loop restores each module's mode)
        self.model.backbone().train(self.training and not stage.freeze_backbone)

    def on_train_start(self) -> None:
        self._apply_freeze()  # also for a run resumed mid-epoch, where Lightning skips on_train_epoch_start

    def on_train_epoch_start(self) -> None:
        self._apply_freeze()

    def on_train_batch_start(self, batch, batch_idx: int) -> None:
        # dropout and drop-path (SegFormer) draw from torch's global generator, which a resumed run
        # would have spent differently (model building, data loader seeds): seeded per batch from the
        # run's seed, so a run resumed at any epoch draws the masks the uninterrupted run drew
        torch.manual_seed(batch_seed(self.cfg.seed, self.current_epoch, batch_idx, self.global_rank))

    # ------------------------------------------------------------------ steps
    def loss(self, logits: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
        """Cross-entropy (class weights, ignore 255, label smoothing) + dice_weight x Dice."""
        logits = logits.float()
        valid = masks != IGNORE
        # the weights in the logits' dtype: a *-true precision casts the buffer with the model (64-true: double)
        w = None if self.class_weights is None else self.class_weights.to(logits.dtype)
        # at least one labelled pixel of a class with weight > 0: else cross-entropy divides 0 by 0 (NaN)
        if valid.any() and (w is None or bool((w[masks[valid]] > 0).any())):
            loss = F.cross_entropy(logits, masks, weight=w, ignore_index=IGNORE,
                                   label_smoothing=self.cfg.loss.label_smoothing)
        else:  # a crop of only ignore pixels (or of zero-weight classes): zero loss that keeps the graph
            loss = logits.sum() * 0.0
        if self.dice is not None:
            loss = loss + self.cfg.loss.dice_weight * self.dice(logits, masks)
        return loss

    def train_loss(self, images: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
        """The training loss on the ``loss.stride`` grid: each s x s cell's label is the majority of its
        labelled pixels (255 when it has none), centred where ``SegModel.forward(images, stride)`` puts the
        cell's logit. (A subsampled pixel sits half a pixel off that centre for an even s: the net would
        learn the shift.)"""
        s = self.cfg.loss.stride
        if s > 1:
            masks = cell_majority(masks, s, self.model.num_classes)
        return self.loss(self.model(images, stride=s), masks)

    def training_step(self, batch, batch_idx: int) -> torch.Tensor:
        images, masks = batch
        backbone = self.model.backbone()
        if backbone.training == bool(self._frozen):
            backbone.train(not self._frozen)
        loss = self.train_loss(images, masks)
        self.log("train/loss", loss, on_step=True, on_epoch=True, prog_bar=True, batch_size=images.shape[0])
        return loss

    def validation_step(self, batch, batch_idx: int) -> None:
        images, masks = batch
        logits = self.inference_model(images)
        self.log("val/loss", self.loss(logits, masks), on_epoch=True, batch_size=images.shape[0], sync_dist=True)
        self.val_cm.update(logits.argmax(1), masks)

    def on_validation_epoch_end(self) -> None:
        cm = self.val_cm.compute()
        self.val_cm.reset()
        summary = summarize(cm, self.cfg.classes)
        self.last_val = {**summary, "epoch": int(self.current_epoch)}
        self.log("val/mIoU", summary["mIoU"], prog_bar=True)
        self.log("val/pixel_accuracy", summary["pixel_accuracy"])
        for name, v in summary["iou"].items():
            self.log(f"val/iou_{name}", float("nan") if v is None else v)

    # ------------------------------------------------------------------ optimizer
    def configure_optimizers(self):
        sched = self.schedule()
        base = self.cfg.stages[0].lr
        opt = adamw(self.model.parameters(), lr=base, weight_decay=self.cfg.optim.weight_decay,
                    betas=tuple(self.cfg.optim.betas))

        elapsed = None
        if self.cfg.trainer.anneal_to_max_time:
            from lightning.pytorch.callbacks import Timer

            timer = next(c for c in self.trainer.callbacks if isinstance(c, Timer))  # max_time's (validated)
            elapsed = lambda: timer.time_elapsed("train")  # noqa: E731 - restored with the checkpoint on resume
        lr = torch.optim.lr_scheduler.LambdaLR(opt, lr_factor(sched, base, elapsed, self.cfg.trainer.max_time))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": lr, "interval": "step", "frequency": 1}}


@torch.no_grad()
def ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float, n: int) -> float:
    """One step of the weights' moving average: ``ema <- d ema + (1 - d) model`` for the floating-point
    parameters and buffers, with ``d = min(decay, (1 + n) / (10 + n))`` after ``n`` earlier updates (so
    the randomly initialized start weighs little); other buffers (counters) are copied. Returns d."""
    d = min(decay, (1.0 + n) / (10.0 + n))
    src = model.state_dict(keep_vars=True)
    pairs = [(e, src[k]) for k, e in ema.state_dict(keep_vars=True).items()]
    floats = [(e, m) for e, m in pairs if e.is_floating_point()]
    if floats:
        torch._foreach_lerp_([e.data for e, _ in floats], [m.data.to(e.dtype) for e, m in floats], 1.0 - d)
    for e, m in pairs:
        if not e.is_floating_point():
            e.data.copy_(m.data)
    return d


def max_time_seconds(max_time: str) -> float:
    """'DD:HH:MM:SS' (as validated) in seconds."""
    d, h, m, sec = (int(x) for x in max_time.split(":"))
    return float(((d * 24 + h) * 60 + m) * 60 + sec)


#: anneal_to_max_time: the time-based schedule position must lead the step count by this share of the
#: planned steps before it takes over, so that timing jitter on a machine that finishes within the cap
#: never moves the learning rate (the run stays reproducible: same seed, same weights)
ANNEAL_SLACK = 0.02


def lr_factor(sched: Stages, base: float, elapsed: Optional[Callable[[], float]] = None,
              max_time: Optional[str] = None) -> Callable[[int], float]:
    """The LambdaLR factor of step: the schedule's rate over ``base``.

    With ``elapsed`` (training seconds so far, resumed parts included) the schedule is at
    max(step, s1 + (planned - s1) x (t - t1) / (max_time - t1) - slack) (``trainer.anneal_to_max_time``):
    from (s1, t1), the first step this process saw and the time after it (so the start-up before it,
    data workers and first batches, is not read as slowness), the remaining steps spread over the
    remaining time. ``slack`` (:data:`ANNEAL_SLACK` of the planned steps) keeps a run that fits its cap
    on the step schedule alone; a slower one still ends annealed at the cap (within the slack).
    """
    planned = sum(sched.steps)
    budget = max_time_seconds(max_time) if (elapsed is not None and max_time) else None
    slack = ANNEAL_SLACK * planned
    origin: list[tuple[int, float]] = []  # (s1, t1)

    def factor(step: int) -> float:
        if budget and step >= 1:
            if not origin:
                origin.append((step, float(elapsed())))
            s1, t1 = origin[0]
            frac = min(1.0, max(0.0, (float(elapsed()) - t1) / (budget - t1))) if budget > t1 else 1.0
            step = max(step, int(s1 + (planned - s1) * frac - slack))
        return sched.lr_at(step) / base

    return factor


def adamw(params, **kwargs) -> torch.optim.AdamW:
    """AdamW with its fused kernel (one pass over all parameters, CPU or CUDA) where this torch
    supports it for these parameters, else the multi-tensor one. The same update rule as torch's CPU
    default, the per-parameter loop, with less per-tensor overhead: it pays for a net of many small
    tensors such as the demo SegFormer (``benchmarks/results/seg_throughput.md``)."""
    params = [p for p in params]
    try:
        return torch.optim.AdamW(params, fused=True, **kwargs)
    except (RuntimeError, ValueError):  # e.g. a device or dtype without the fused kernel
        return torch.optim.AdamW(params, foreach=True, **kwargs)


class SegDataModule(L.LightningDataModule):
    """Train loader rebuilt every epoch with the batch size of that epoch's stage."""

    def __init__(self, cfg: SegConfig, train: TrainDataset, val: Optional[TileDataset]):
        super().__init__()
        self.cfg = cfg
        self.train_ds = train
        self.val_ds = val

    def _loader(self, ds, batch_size: int, sampler=None) -> DataLoader:
        nw = self.cfg.data.num_workers
        store = getattr(ds, "store", None)
        if nw > 0 and store is not None:
            store.fill()  # data.cache: decoded once here, before the workers fork (no-op without the cache)
        # forked on Linux whatever Python's default start method (forkserver from Python 3.14): the workers start
        # anew each epoch, and a spawned one imports torch and seg again (seconds, against 0.1 s forked)
        ctx = "fork" if nw > 0 and sys.platform.startswith("linux") else None
        return DataLoader(ds, batch_size=batch_size, sampler=sampler, shuffle=False, num_workers=nw,
                          pin_memory=torch.cuda.is_available(), persistent_workers=False, drop_last=False,
                          multiprocessing_context=ctx)

    def train_dataloader(self) -> DataLoader:
        epoch = self.trainer.current_epoch if self.trainer is not None else 0
        stage = Stages(self.cfg, len(self.train_ds)).at_epoch(epoch)
        return self._loader(self.train_ds, stage.batch_size, EpochSampler(len(self.train_ds), epoch))

    def val_dataloader(self):
        if self.val_ds is None:
            return []
        sampler = None
        trainer = self.trainer
        if trainer is not None and 1 < trainer.world_size <= len(self.val_ds):  # (fewer tiles: every rank needs one)
            # each rank its share of the tiles, none twice: Lightning's DistributedSampler would pad the
            # list by repeating tiles, which the synced confusion matrix (val/mIoU, select: best) would count
            from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSampler

            sampler = UnrepeatedDistributedSampler(self.val_ds, num_replicas=trainer.world_size,
                                                   rank=trainer.global_rank, shuffle=False)
        return self._loader(self.val_ds, max(1, min(s.batch_size for s in self.cfg.stages)), sampler)
