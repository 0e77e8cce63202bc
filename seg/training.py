"""``train(cfg) -> metrics``: one run on the Lightning Trainer, written to ``<out_dir>/<run>/``.

The run folder gets the resolved ``config.yaml`` first, then Lightning's resumable checkpoints
(``lightning/last.ckpt``, ``lightning/best.ckpt``), CSV and TensorBoard logs under ``logs/``, and at
the end ``model.safetensors``, ``classes.json``, ``metrics.json``, ``confusion.csv``/``.png``.
``resume=True`` continues from ``lightning/last.ckpt`` (loaded with ``weights_only=True``).
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import time
import warnings
from pathlib import Path
from typing import Optional

import torch

from localize.schema import dump_config
from seg.checkpoint import resolve_device, save_run
from seg.config import SegConfig
from seg.data import build_datasets
from seg.evaluation import confusion_on
from seg.metrics import summarize, write_confusion
from seg.models import build_model

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")


def _epoch_logger():
    import lightning as L

    class EpochLog(L.Callback):
        """One plain line per epoch (readable in a log file, unlike a progress bar)."""

        def __init__(self):
            self.t0 = time.time()

        def on_train_epoch_end(self, trainer, module):
            m = trainer.callback_metrics
            loss = m.get("train/loss_epoch")
            val = module.last_val if module.last_val and module.last_val.get("epoch") == trainer.current_epoch else None
            msg = f"[seg] epoch {trainer.current_epoch + 1}/{trainer.max_epochs} step {trainer.global_step}"
            if loss is not None:
                msg += f" train_loss {float(loss):.4f}"
            if val:
                msg += f" val_mIoU {val['mIoU']:.4f} val_acc {val['pixel_accuracy']:.4f}"
            msg += f" elapsed {time.time() - self.t0:.0f}s"
            print(msg, flush=True)

    return EpochLog()


class _DropTip:
    """Drops Lightning's advertisement for its cloud logger (``💡 Tip: ... litlogger``): noise in an offline tool."""

    def filter(self, record) -> bool:
        return not str(record.getMessage()).startswith("\U0001f4a1 Tip")


@contextlib.contextmanager
def _quiet_lightning():
    """Training without two lines of Lightning noise that say nothing about the run: the cloud-logger tip and
    ``isinstance(treespec, LeafSpec) is deprecated`` (Lightning's own pytree call under this torch)."""
    import logging

    from lightning_utilities.core import rank_zero

    logs = {rank_zero.log, *(logging.getLogger(f"lightning.{m}.utilities.rank_zero") for m in ("pytorch", "fabric"))}
    tip = _DropTip()
    for log in logs:
        log.addFilter(tip)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\)` is deprecated")
            yield
    finally:
        for log in logs:
            log.removeFilter(tip)


def _train_clock():
    """The run's training time, resumed parts included: kept in the checkpoints (the time of one call alone
    recorded 2.6 s for a resumed run, 0.1 s for a --resume of a finished one)."""
    import lightning as L

    class TrainClock(L.Callback):
        def __init__(self):
            self.before, self.t0 = 0.0, None

        def on_fit_start(self, trainer, module):
            self.t0 = time.time()

        @property
        def seconds(self) -> float:
            return self.before + (time.time() - self.t0 if self.t0 is not None else 0.0)

        def state_dict(self):
            return {"seconds": self.seconds}

        def load_state_dict(self, state):
            self.before = float(state.get("seconds", 0.0))

    return TrainClock()


def _last_checkpoint(dirpath: Path):
    """Writes ``last.ckpt`` at the end of every complete epoch, and only there (temp file, then rename).

    So a resume (after ``trainer.max_time``, ``max_steps`` or a crash) restarts at an epoch boundary and
    sees every batch of the schedule exactly once: the sampler holds no state, so a mid-epoch
    checkpoint would replay the epoch's first batches (Lightning warns about it). Lightning also calls
    the epoch-end hooks when a run stops mid-epoch, hence the check. A stop loses at most one epoch.
    """
    import lightning as L

    class EpochEndLast(L.Callback):
        def on_train_epoch_end(self, trainer, module) -> None:
            done = trainer.fit_loop.epoch_loop.batch_progress.current.completed
            if trainer.sanity_checking or done < trainer.num_training_batches:
                return
            final, tmp = dirpath / "last.ckpt", dirpath / ".last.ckpt.tmp"
            trainer.save_checkpoint(tmp, weights_only=False)  # the full state, to resume; every rank takes part
            trainer.strategy.barrier("last.ckpt")
            if trainer.is_global_zero:
                os.replace(tmp, final)

    return EpochEndLast()


def _best_checkpoint(dirpath: Path):
    """Lightning's ``ModelCheckpoint`` for ``best.ckpt`` (validation mIoU), whose restored state follows the
    run folder. Lightning restores the best score only when the checkpoint's saved ``dirpath`` (an absolute
    path) equals this one's: a run folder moved to another disk or machine, or resumed under another
    ``run`` / ``out_dir``, lost it, and the first validation after the resume overwrote ``best.ckpt``
    however low its score."""
    from lightning.pytorch.callbacks import ModelCheckpoint

    class RunFolderBest(ModelCheckpoint):
        def _generate_state_key(self, **kwargs) -> str:
            return f"ModelCheckpoint{kwargs!r}"  # Lightning's own key: checkpoints of either class resume in the other

        def load_state_dict(self, state_dict: dict) -> None:
            old = state_dict.get("dirpath")
            if old is not None and old != self.dirpath:
                def here(p):
                    return str(Path(self.dirpath) / Path(p).name) if p else p

                state_dict = dict(state_dict, dirpath=self.dirpath)
                for key in ("best_model_path", "kth_best_model_path", "last_model_path"):
                    if key in state_dict:
                        state_dict[key] = here(state_dict[key])
                state_dict["best_k_models"] = {here(k): v for k, v in (state_dict.get("best_k_models") or {}).items()}
            super().load_state_dict(state_dict)

    return RunFolderBest(dirpath=dirpath, filename="best", monitor="val/mIoU", mode="max", save_top_k=1,
                         enable_version_counter=False, save_on_train_epoch_end=False)


def cpu_has_fast_bf16() -> bool:
    """True when this CPU runs bfloat16 matmuls/convolutions natively (AMX tiles or AVX512-BF16), so
    ``bf16-mixed`` trains faster than fp32 (measured in benchmarks/results/seg_throughput.md)."""
    try:
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()
                    and (torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()))
    except (AttributeError, RuntimeError):  # private probes missing in this torch build: play safe
        return False


def resolve_precision(cfg: SegConfig) -> str:
    """The Lightning precision of a run: the config's, else 16-mixed on CUDA, bf16-mixed on a CPU with
    native bf16, 32-true otherwise (weights and optimizer state stay fp32 in the mixed modes)."""
    if cfg.trainer.precision is not None:
        return cfg.trainer.precision
    cuda = torch.cuda.is_available() and cfg.trainer.accelerator in ("auto", "gpu", "cuda")
    if cuda:
        return "16-mixed"
    return "bf16-mixed" if cpu_has_fast_bf16() else "32-true"


def resolve_strategy(cfg: SegConfig) -> str:
    """The Lightning strategy: the config's, except that DDP looks for unused parameters when a stage
    freezes the backbone (its frozen parameters get no gradient, which plain DDP takes for an error at
    the second step)."""
    if not any(s.freeze_backbone for s in cfg.stages):
        return cfg.trainer.strategy
    t = cfg.trainer
    if t.strategy == "ddp":
        return "ddp_find_unused_parameters_true"
    if t.strategy == "auto":
        n = t.devices
        if n in ("auto", -1, "-1"):
            gpu = t.accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available()
            n = torch.cuda.device_count() if gpu else 1
        try:
            n = int(n)
        except (TypeError, ValueError):  # a device list such as "0,1"
            n = len([d for d in str(n).split(",") if d.strip()])
        if n > 1 or t.num_nodes > 1:
            return "ddp_find_unused_parameters_true"
    return t.strategy


#: config keys a resumed run may change: where and how fast it runs, when it stops, what it prints. Every
#: other key shapes the weights or the schedule (classes, model, data, augmentation, loss, stages, ...).
RESUME_MAY_CHANGE = frozenset({
    "run", "out_dir", "trainer.max_time", "trainer.max_steps", "trainer.num_threads", "trainer.progress_bar",
    "trainer.log_every_n_steps", "trainer.val_every_n_epochs", "trainer.accelerator", "trainer.precision",
    "data.num_workers", "data.cache",
})


def _flat(d, prefix: str = "") -> dict:
    """Nested settings as ``a.b.c`` keys; a list of sections (stages) by index, as overrides name them
    (``stages.0.epochs``)."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_flat(v, key + "."))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            out.update(_flat({str(i): x for i, x in enumerate(v)}, key + "."))
        else:
            out[key] = v
    return out


def config_changes(cfg: SegConfig, stored_path: Path) -> list[str]:
    """``"key: old -> new"`` for each setting of ``cfg`` that differs from the run config stored at
    ``stored_path`` (a run's ``config.yaml``), except those in :data:`RESUME_MAY_CHANGE`."""
    import yaml

    from localize.schema import ConfigError, from_dict, safe_load, to_dict

    try:
        stored = safe_load(stored_path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ValueError(f"{stored_path}: cannot read the run's config ({e})") from None
    if not isinstance(stored, dict):
        raise ValueError(f"{stored_path}: expected the run's config (a mapping), got {type(stored).__name__}")
    old, new = _flat(stored), _flat(to_dict(cfg))
    # a setting added to the schema after the run was made: the run had its default (a checkpoint
    # stays current when a release adds an option it does not use)
    try:
        implied = _flat(to_dict(from_dict(type(cfg), stored, str(stored_path))))
    except ConfigError:  # settings since removed or renamed: compare as stored
        implied = {}
    old.update(implied)  # also the options of list items (a stage stored without warmup_epochs: its default)
    changed = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k) and k not in RESUME_MAY_CHANGE)
    return [f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in changed]


def check_resume_config(cfg: SegConfig, stored_path: Path) -> None:
    """Refuse to resume a run under a config that differs from the one it was started with (its
    ``config.yaml``), except in :data:`RESUME_MAY_CHANGE`: the weights would no longer match the config
    saved beside them, or the learning-rate schedule would jump."""
    changed = config_changes(cfg, stored_path)
    if changed:
        more = f" (and {len(changed) - 8} more)" if len(changed) > 8 else ""
        raise ValueError(f"{stored_path}: --resume with a changed config: {'; '.join(changed[:8])}{more}. Resume with "
                         f"the run's own settings (only {', '.join(sorted(RESUME_MAY_CHANGE - {'run', 'out_dir'}))} may "
                         "change), or start a new run under another name")


def _resume_step(ckpt_path: str, module) -> int:
    """The global step of the Lightning checkpoint a run resumes from, once it is known to be one of this
    model (its parameters by name and shape): another file is a clear error, not a traceback in fit."""
    p = Path(ckpt_path)
    try:
        ck = torch.load(p, map_location="cpu", weights_only=True, mmap=True)
    except Exception as e:  # not a torch file, truncated, or objects weights_only refuses to unpickle
        raise ValueError(f"{p}: cannot read it as a Lightning checkpoint ({type(e).__name__}: {str(e)[:120]}); "
                         "expected a .ckpt written by swapf train") from None
    if not isinstance(ck, dict) or not isinstance(ck.get("state_dict"), dict) or "global_step" not in ck:
        raise ValueError(f"{p}: not a Lightning checkpoint (no state_dict and global_step); expected a .ckpt written "
                         "by swapf train")
    want, got = module.state_dict(), ck["state_dict"]
    odd = sorted(set(want) ^ set(got)) + sorted(k for k in set(want) & set(got) if tuple(want[k].shape) != tuple(got[k].shape))
    if odd:
        if all(k == "ema_updates" or k.startswith("ema.") for k in odd):  # the same model, the average on or off
            had = any(k.startswith("ema") for k in got)
            raise ValueError(f"{p}: a checkpoint of a run {'with' if had else 'without'} the weights' moving average, "
                             f"resumed {'without' if had else 'with'} it; expected the run's own optim.ema_decay "
                             f"({'> 0' if had else '0'})")
        raise ValueError(f"{p}: a checkpoint of another model ({len(odd)} parameters differ by name or shape, e.g. "
                         f"{odd[0]!r}); expected one of the model this config builds")
    return int(ck["global_step"])


def train(cfg: SegConfig, resume: bool | str = False, progress: Optional[bool] = None) -> dict:
    """Train the run described by ``cfg``; returns its metrics (also in ``metrics.json``). One run at a time
    per run folder: a second ``swapf train`` into the same one is an error.

    Parameters
    ----------
    cfg : the validated run config
    resume : True = continue from ``<run>/lightning/last.ckpt``; a path = continue from that .ckpt
    progress : show the progress bar (default: ``cfg.trainer.progress_bar``)
    """
    from localize.schema import from_dict, to_dict

    run_dir = from_dict(type(cfg), to_dict(cfg), "seg.train: cfg").run_dir
    with _run_lock(run_dir), _quiet_lightning():
        return _train(cfg, resume, progress)


@contextlib.contextmanager
def _run_lock(run_dir: Path):
    """Hold ``<out_dir>/.<run>.train-lock`` (flock) while a run trains: two runs into one folder both started,
    and the second died on the first's CSV log with a message that said nothing of it. Only the launching
    process locks (DDP's other ranks re-run the command: LOCAL_RANK, NODE_RANK, RANK or SLURM_PROCID > 0).
    The file is removed when the run ends; a run that locked a file removed meanwhile opens the new one."""
    if any(os.environ.get(k, "0") not in ("", "0") for k in ("LOCAL_RANK", "NODE_RANK", "RANK", "SLURM_PROCID")):
        yield
        return
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    from localize.formats import check_out_dir, remove_made_dir

    check_out_dir(run_dir, "out_dir / run")
    missing = [q for q in run_dir.parents if not q.exists()]
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    lock = run_dir.parent / f".{run_dir.name}.train-lock"
    try:
        while True:
            fh = open(lock, "a")
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                fh.close()
                if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EACCES):  # held by another process
                    raise ValueError(f"{run_dir}: another swapf train is writing this run folder now; wait for it to "
                                     "end, or use another run name / out_dir") from None
                # a file system without flock (Lustre without -o flock: ENOSYS; NFS without lockd: ENOLCK):
                # train, without the guard against a second run into this folder
                warnings.warn(f"{lock}: cannot lock ({e.strerror or e}); training without the check that no other "
                              "swapf train writes this run folder", stacklevel=3)
                lock.unlink(missing_ok=True)
                fh = None
                break
            try:
                same = os.stat(lock).st_ino == os.fstat(fh.fileno()).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            fh.close()  # the holder removed that file as it ended: lock the path's file, not a deleted one
        try:
            yield
        finally:
            if fh is not None:
                lock.unlink(missing_ok=True)
                fh.close()
    finally:
        remove_made_dir(missing[-1] if missing else None)  # a run that failed before writing leaves no folder


def _train(cfg: SegConfig, resume: bool | str = False, progress: Optional[bool] = None) -> dict:
    import lightning as L
    from lightning.pytorch.callbacks import LearningRateMonitor
    from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

    from localize.schema import from_dict, to_dict
    from seg.lightning_module import SegDataModule, SegLightning, Stages

    # a config built in Python is checked as a YAML file is (every section's types and ranges): epochs 0
    # trained nothing and saved random weights as a finished run
    cfg = from_dict(type(cfg), to_dict(cfg), "seg.train: cfg")
    if cfg.trainer.num_threads:
        torch.set_num_threads(cfg.trainer.num_threads)
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    run_dir = cfg.run_dir
    ckpt_dir = run_dir / "lightning"
    ckpt_path: Optional[str] = None
    elsewhere = False  # resuming another folder's checkpoint into this run folder (--resume-from)
    if resume:
        ckpt_path = str(ckpt_dir / "last.ckpt") if resume is True else str(resume)
        if not Path(ckpt_path).is_file():
            raise FileNotFoundError(f"{ckpt_path}: no checkpoint to resume from (one is written at the end of each complete "
                                    "epoch; train without --resume first)")
        own = Path(ckpt_path).resolve().parent.parent  # <run>/lightning/<name>.ckpt -> <run>
        elsewhere = resume is not True and own != run_dir.resolve()
        if resume is True and (run_dir / "config.yaml").is_file():
            check_resume_config(cfg, run_dir / "config.yaml")
    if not resume or elsewhere:
        if ckpt_dir.is_dir() and any(ckpt_dir.glob("*.ckpt")):
            raise ValueError(f"{run_dir}: holds an earlier run's checkpoints; use --resume to continue it, or another run "
                             "name / out_dir")
        if (run_dir / "model.safetensors").is_file():
            raise ValueError(f"{run_dir}: holds a finished run's weights (model.safetensors); use another run name / "
                             "out_dir, or delete the folder to train it again")
    train_ds, val_ds = build_datasets(cfg)  # data errors before anything is written into the run folder
    model = build_model(cfg.model, cfg.classes)  # model errors too (an unknown encoder)
    frozen = [i for i, s in enumerate(cfg.stages) if s.freeze_backbone]
    if frozen and cfg.model.pretrained is None and cfg.model.encoder_weights is None:
        import warnings

        warnings.warn(f"stages {frozen} freeze the backbone, but it is randomly initialized (model.pretrained and "
                      "model.encoder_weights are null): those stages train the head on fixed random features; give "
                      "pretrained weights (a local folder or file) or unfreeze", stacklevel=2)
    module = SegLightning(model, cfg, len(train_ds))
    # the step the run resumes from (fit overwrites last.ckpt): to tell a resume that added no step; and
    # a file that is not this model's checkpoint is an error here, before the run folder is touched
    start_step = _resume_step(ckpt_path, module) if ckpt_path else 0
    if resume and resume is not True:
        # --resume-from: checked against the config of the run that wrote the checkpoint, not this folder's
        # (a changed lr would be half applied: the restored scheduler keeps the old base rates)
        ref = Path(ckpt_path).resolve().parent.parent / "config.yaml"
        if not ref.is_file():
            raise ValueError(f"{ckpt_path}: no config.yaml in the run folder it belongs to ({ref.parent}); expected a "
                             "checkpoint in <run>/lightning/ beside its run's config.yaml, to check that this config "
                             "continues that run")
        check_resume_config(cfg, ref)
    from localize.formats import check_out_dir

    check_out_dir(run_dir, "out_dir / run")
    run_dir.mkdir(parents=True, exist_ok=True)
    if elsewhere or not (resume and (run_dir / "config.yaml").is_file()):
        dump_config(cfg, run_dir / "config.yaml")  # a resumed run's is rewritten by save_run when it ends
    dm = SegDataModule(cfg, train_ds, val_ds)
    has_val = val_ds is not None
    clock = _train_clock()
    callbacks = [_last_checkpoint(ckpt_dir), LearningRateMonitor(logging_interval="step"), _epoch_logger(), clock]
    best_checkpoint = None
    if has_val:
        # saved when validation ends, before the epoch-end last.ckpt: that checkpoint then holds this epoch's
        # best score, so a resumed run keeps the weights an uninterrupted one keeps (at the epoch end,
        # Lightning runs checkpoint callbacks last, and last.ckpt recorded the best one epoch behind)
        best_checkpoint = _best_checkpoint(ckpt_dir)
        callbacks.append(best_checkpoint)
    csv_version = "csv"
    k = 1
    while resume and (run_dir / "logs" / csv_version).exists():  # keep the interrupted run's CSV log
        k += 1
        csv_version = f"csv-{k}"
    loggers = [CSVLogger(run_dir, name="logs", version=csv_version), TensorBoardLogger(run_dir, name="logs", version="tb", default_hp_metric=False)]
    show = cfg.trainer.progress_bar if progress is None else progress
    trainer = L.Trainer(
        accelerator=cfg.trainer.accelerator, devices=cfg.trainer.devices, num_nodes=cfg.trainer.num_nodes,
        strategy=resolve_strategy(cfg), precision=resolve_precision(cfg), max_epochs=Stages(cfg, len(train_ds)).total_epochs,
        max_steps=cfg.trainer.max_steps, max_time=cfg.trainer.max_time, logger=loggers,
        callbacks=callbacks,
        log_every_n_steps=cfg.trainer.log_every_n_steps, check_val_every_n_epoch=cfg.trainer.val_every_n_epochs,
        num_sanity_val_steps=0, reload_dataloaders_every_n_epochs=1, enable_progress_bar=show,
        enable_model_summary=show, accumulate_grad_batches=cfg.trainer.accumulate_grad_batches,
        gradient_clip_val=cfg.trainer.gradient_clip_val, deterministic=cfg.trainer.deterministic,
        default_root_dir=str(run_dir),
        # without validation no ModelCheckpoint is ours, and Lightning would add its own: a second full
        # checkpoint per epoch under logs/ (last.ckpt, ours, is written by its callback all the same)
        enable_checkpointing=has_val,
    )
    try:
        trainer.fit(module, datamodule=dm, ckpt_path=ckpt_path, weights_only=True)
    except SystemExit:
        if not trainer.interrupted:
            raise
        # Lightning turns Ctrl-C into sys.exit(1) (and ignores SIGINT from then on): give it back as the
        # interrupt it was, which the CLI reports as one line with exit status 130
        signal.signal(signal.SIGINT, signal.default_int_handler)
        if (ckpt_dir / "last.ckpt").is_file():
            raise KeyboardInterrupt(f"`swapf train --config ... --resume` continues from {run_dir}'s last "
                                    "epoch checkpoint") from None
        raise KeyboardInterrupt("before the first epoch ended: no checkpoint to resume from; train again") from None
    train_s = clock.seconds  # the whole run's, resumed parts included
    if not trainer.is_global_zero:
        return {}

    selected = "last"
    best = best_checkpoint.best_model_path if best_checkpoint is not None else ""
    if cfg.trainer.select == "best" and best and Path(best).is_file():
        state = torch.load(best, map_location="cpu", weights_only=True)["state_dict"]
        module.load_state_dict(state)
        selected = f"best (epoch {int(torch.load(best, map_location='cpu', weights_only=True)['epoch']) + 1})"
    elif cfg.trainer.select == "best" and best:
        # resumed from another folder's checkpoint whose best epoch no later one beat: that best.ckpt is not here
        print(f"[seg] note: trainer.select is best, but {best} is missing (the best epoch's checkpoint stayed in the "
              "folder the run was resumed from); keeping the last weights", flush=True)
    model = module.inference_model.eval().to(resolve_device())
    if module.ema is not None:
        selected += f", the moving average of the weights (optim.ema_decay {cfg.optim.ema_decay:g})"
    metrics: dict = {"run": cfg.run, "selected": selected, "epochs": trainer.current_epoch,
                     "steps": trainer.global_step, "train_seconds": round(train_s, 1),
                     "precision": str(trainer.precision)}
    planned = sum(Stages(cfg, len(train_ds), trainer.world_size).steps)
    if cfg.trainer.max_steps > 0:
        planned = min(planned, cfg.trainer.max_steps)
    metrics["planned_steps"] = int(planned)
    if trainer.global_step < planned:
        # only trainer.max_time (or an interrupt) ends a run before its schedule: say so, the weights
        # are those of a schedule cut short (a machine slower than the config was sized for)
        annealed = cfg.trainer.anneal_to_max_time
        metrics["stopped_early"] = (f"after {trainer.global_step} of {planned} planned steps (trainer.max_time {cfg.trainer.max_time}"
                                    + ("; the learning rate annealed to the cap: trainer.anneal_to_max_time)" if annealed else ")"))
        print(f"[seg] note: {cfg.run} stopped {metrics['stopped_early']}: "
              + ("the schedule was compressed to the time cap; " if annealed else "the learning-rate schedule did not finish; ")
              + "on a faster machine, or with a later max_time, the same config trains further", flush=True)
        if ckpt_path:
            # Lightning restores the elapsed time with the checkpoint: max_time is the whole run's budget
            print(f"[seg] note: this resumed run stopped at trainer.max_time ({cfg.trainer.max_time}) again: the cap counts "
                  f"the whole run, resumed parts included ({trainer.global_step - start_step} step(s) added from the "
                  "checkpoint); resume with a larger one (e.g. trainer.max_time=00:01:00:00) to continue", flush=True)
    if has_val:
        cm = confusion_on(model, val_ds, batch_size=max(1, min(s.batch_size for s in cfg.stages)), progress=show, desc="validate")
        metrics["val"] = summarize(cm, cfg.classes)
        write_confusion(cm, cfg.classes, run_dir / "confusion.csv", run_dir / "confusion.png")
    save_run(model, cfg, run_dir, metrics)
    return metrics
