"""The typed schema of a segmentation run (``configs/seg/*.yaml``).

One flat YAML file per run, loaded with :func:`load_seg_config`, which rejects unknown keys, checks
types and runs the cross-field checks below (num_labels against the class list, a stage without
epochs, palette colours, class-weight length, ...). Every error names the file, the key and what was
expected. Relative paths (``data.root``, ``out_dir``, weights files) are relative to the current
working directory (the project root for the shipped configs).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Literal, Optional, Union

from localize.schema import ConfigError, load_config

_HEX = re.compile(r"^#[0-9a-fA-F]{6}$")
IMAGENET_MEAN = [123.675, 116.28, 103.53]
IMAGENET_STD = [58.395, 57.12, 57.375]


@dataclass
class SegformerArch:
    """MiT encoder sizes (defaults: MiT-b0). Ignored when ``model.pretrained`` gives a folder."""

    hidden_sizes: list[int] = field(default_factory=lambda: [32, 64, 160, 256])  # channels of the 4 encoder stages
    depths: list[int] = field(default_factory=lambda: [2, 2, 2, 2])  # transformer blocks per stage
    num_attention_heads: list[int] = field(default_factory=lambda: [1, 2, 5, 8])  # per stage
    sr_ratios: list[int] = field(default_factory=lambda: [8, 4, 2, 1])  # attention's spatial reduction per stage
    decoder_hidden_size: int = 256  # the all-MLP decode head's channels
    drop_path_rate: float = 0.1  # stochastic depth (training)
    classifier_dropout_prob: float = 0.1  # dropout before the classifier (training)

    def validate(self) -> None:
        n = len(self.hidden_sizes)
        for name in ("depths", "num_attention_heads", "sr_ratios"):
            if len(getattr(self, name)) != n:
                raise ConfigError(f"{name}: {len(getattr(self, name))} values, expected {n} (one per entry of hidden_sizes)")
        if n == 0:
            raise ConfigError("hidden_sizes: empty, expected one size per encoder stage (MiT-b0: [32, 64, 160, 256])")
        for name in ("hidden_sizes", "depths", "sr_ratios"):
            if any(v < 1 for v in getattr(self, name)):
                raise ConfigError(f"{name}: {getattr(self, name)}, expected positive integers")
        if self.decoder_hidden_size < 1:
            raise ConfigError(f"decoder_hidden_size: {self.decoder_hidden_size}, expected a positive integer")
        for h, a in zip(self.hidden_sizes, self.num_attention_heads):
            if a <= 0 or h % a:
                raise ConfigError(f"num_attention_heads: hidden size {h} is not divisible by {a} heads")
        # a drop-path rate of 1 drops every residual branch: NaN in training (0 / 0 in its rescaling)
        if not 0.0 <= self.drop_path_rate < 1.0:
            raise ConfigError(f"drop_path_rate: {self.drop_path_rate}, expected a probability in [0, 1)")
        if not 0.0 <= self.classifier_dropout_prob < 1.0:
            raise ConfigError(f"classifier_dropout_prob: {self.classifier_dropout_prob}, expected a probability in [0, 1)")


@dataclass
class ModelConfig:
    """Which network, and how it is built. See :data:`seg.models.MODELS` for the names."""

    name: str = "unet_vgg16"  # unet_vgg16, unet or segformer_b0
    #: smp encoder (``unet_vgg16``: vgg16 or vgg16_bn; ``unet``: any smp encoder name)
    encoder: str = "vgg16"
    #: local file with encoder weights (.safetensors or a torch state dict), or null (random init)
    encoder_weights: Optional[str] = None
    encoder_depth: int = 5  # U-Net: encoder stages used (smp)
    decoder_channels: list[int] = field(default_factory=lambda: [256, 128, 64, 32, 16])  # U-Net: one per stage
    #: local folder of a pretrained SegFormer (config.json + weights); null builds from ``segformer``
    pretrained: Optional[str] = None
    segformer: SegformerArch = field(default_factory=SegformerArch)
    #: number of output classes; null = len(classes). If given it must equal len(classes).
    num_labels: Optional[int] = None
    #: input normalization in pixel units (0-255), stored with the model
    mean: list[float] = field(default_factory=lambda: list(IMAGENET_MEAN))
    std: list[float] = field(default_factory=lambda: list(IMAGENET_STD))  # (pixel units, per channel)
    #: ``dataset``: (x - mean) / std with the values above; ``image``: each image standardized by its own
    #: per-channel mean and std (mean/std unused), which removes the brightness and colour differences
    #: between scenes (the Dubai tiles' means range from 76 to 162 of 255) at the cost of the absolute
    #: brightness a class may have
    normalize: Literal["dataset", "image"] = "dataset"
    pad_multiple: int = 32  # the input is padded to a multiple of this (the nets halve it 5 times)
    #: the net runs on the input resized by this factor (e.g. 0.5 for 1 m/px tiles seen at 2 m/px);
    #: logits are resized once, bilinearly, back to the input size
    input_scale: float = 1.0
    #: how an ``input_scale`` < 1 shrinks the input: ``area`` averages each k x k block (k = round(1 /
    #: input_scale); an antialiased shrink that every pixel feeds), ``bilinear`` samples it (each output pixel
    #: reads the 2 x 2 input pixels nearest its centre, so at 0.25 two of every four rows and columns
    #: are never seen and fine texture aliases). A checkpoint whose config.yaml has no such key predates
    #: it and loads as ``bilinear``, the way it was trained
    downscale: Literal["area", "bilinear"] = "bilinear"

    def validate(self) -> None:
        from seg.models import MODELS

        if not 0 < self.input_scale <= 4:
            raise ConfigError(f"input_scale: {self.input_scale}, expected a factor in (0, 4]")
        if self.name not in MODELS:
            raise ConfigError(f"name: unknown model {self.name!r}, expected one of {sorted(MODELS)}")
        if len(self.mean) != 3 or len(self.std) != 3:
            raise ConfigError(f"mean/std: got {len(self.mean)} and {len(self.std)} values, expected 3 each (RGB)")
        if any(s <= 0 for s in self.std):
            raise ConfigError(f"std: {self.std}, expected positive values")
        if self.pad_multiple < 1 or self.pad_multiple % 32:
            raise ConfigError(f"pad_multiple: {self.pad_multiple}, expected a positive multiple of 32 (the nets halve "
                              "the input five times; another padding would stretch their logits against the pixels)")
        if self.name.startswith("unet") and len(self.decoder_channels) != self.encoder_depth:
            raise ConfigError(
                f"decoder_channels: {len(self.decoder_channels)} values, expected encoder_depth={self.encoder_depth}"
            )
        # each family reads one of the two weights keys: the other one would be ignored without a word
        if self.name.startswith("segformer") and self.encoder_weights is not None:
            raise ConfigError(f"encoder_weights: {self.encoder_weights!r} is a U-Net key (smp encoder weights), "
                              f"ignored by {self.name}; a pretrained SegFormer is a local folder in model.pretrained")
        if self.name.startswith("unet") and self.pretrained is not None:
            raise ConfigError(f"pretrained: {self.pretrained!r} is a SegFormer key (a Hugging Face folder), ignored by "
                              f"{self.name}; a U-Net's pretrained encoder is a local file in model.encoder_weights")
        if self.name == "unet_vgg16" and self.encoder not in ("vgg16", "vgg16_bn"):
            raise ConfigError(f"encoder: {self.encoder!r}, expected 'vgg16' or 'vgg16_bn' for unet_vgg16 (use name: unet for others)")


@dataclass
class DataConfig:
    """Folder pairs ``<root>/<split entry>/<image_dir>`` + ``<mask_dir>``, files paired by stem."""

    root: str = "."  # the folder the split entries are in (e.g. ../shared/data/dubai-mbrsc)
    train: list[str] = field(default_factory=list)  # entries (folders under root) for training, e.g. [tile1, tile2]
    val: list[str] = field(default_factory=list)  # ... and for validation
    image_dir: str = "images"  # each entry's image folder
    mask_dir: str = "masks"  # ... and mask folder (masks paired with images by file stem)
    #: ``index``: single-channel class-id PNGs; ``rgb``: colour masks decoded with ``palette``
    mask_format: Literal["index", "rgb"] = "index"
    #: "#RRGGBB" -> source class name, or null for ignore (255); required for rgb masks
    palette: dict[str, Optional[str]] = field(default_factory=dict)
    #: names of the class ids (index masks) or palette classes (rgb); default: the run's ``classes``
    source_classes: list[str] = field(default_factory=list)
    #: source class name -> run class name, or null (ignore); unlisted names map to themselves
    remap: dict[str, Optional[str]] = field(default_factory=dict)
    #: training crop side (pixels); smaller images are padded with ignore
    crop_size: int = 512
    #: random crops per epoch; null = one per training image
    samples_per_epoch: Optional[int] = None
    #: ``image``: every image equally often (each image weighs the same, whatever its size);
    #: ``area``: images drawn in proportion to their pixel count (a large image gets more crops)
    sample_by: Literal["image", "area"] = "image"
    #: side of the tiles validation images are cut into (each pixel counted once: the last tile of a row or
    #: column is flush with the border, its overlap with its neighbour ignored)
    val_tile: int = 512
    #: DataLoader worker processes (0: load in the main process). They start anew each epoch (the loader is
    #: rebuilt with the epoch's stage batch size): forked on Linux, a fraction of a second; where processes are
    #: spawned (macOS, Windows) each worker imports torch again, seconds an epoch
    num_workers: int = 0
    #: keep decoded images and masks in memory (fast for a few large tiles, e.g. Dubai)
    cache: bool = False

    def validate(self) -> None:
        seen: dict[str, str] = {}
        for c in self.palette:
            if not _HEX.match(c):
                raise ConfigError(f"palette: key {c!r}, expected a colour '#RRGGBB'")
            if c.upper() in seen:  # one colour in two spellings: the last would silently win
                raise ConfigError(f"palette: colour {c!r} given twice (also as {seen[c.upper()]!r}; hex digits are "
                                  "case-insensitive), expected each colour once")
            seen[c.upper()] = c
        if self.mask_format == "rgb" and not self.palette:
            raise ConfigError("palette: empty, expected '#RRGGBB': class entries for mask_format: rgb")
        if self.crop_size < 8 or self.val_tile < 8:
            raise ConfigError(f"crop_size/val_tile: {self.crop_size}/{self.val_tile}, expected at least 8 pixels")
        if self.samples_per_epoch is not None and self.samples_per_epoch < 1:
            raise ConfigError(f"samples_per_epoch: {self.samples_per_epoch}, expected a positive integer or null")
        if self.num_workers < 0:
            raise ConfigError(f"data.num_workers: {self.num_workers}, expected 0 (load in the main process) or more")

    def resolve_root(self) -> Path:
        return Path(self.root).expanduser()


@dataclass
class AugmentConfig:
    """Training augmentation (albumentations). Probabilities in [0, 1]; 0 disables a transform."""

    scale: tuple[float, float] = (1.0, 1.0)  # affine: zoom range [min, max] (one scale for both axes)
    rotate_deg: float = 0.0  # affine: rotations of up to +- this many degrees
    affine_p: float = 0.0  # probability of the affine warp (scale and rotation)
    hflip: float = 0.0  # probability of a horizontal flip
    vflip: float = 0.0  # ... of a vertical flip
    rot90: float = 0.0  # ... of a rotation by a multiple of 90 degrees
    blur: float = 0.0  # ... of a Gaussian blur (kernel 3-5 px)
    noise: float = 0.0  # ... of Gaussian noise (its std: noise_std)
    noise_std: tuple[float, float] = (0.01, 0.05)  # the noise's std range (fraction of the pixel range)
    brightness_contrast: float = 0.0  # probability of a brightness and contrast change (limits below)
    brightness_limit: float = 0.2  # up to +- this brightness change (fraction)
    contrast_limit: float = 0.2  # up to +- this contrast change (fraction)

    def validate(self) -> None:
        lo, hi = self.scale
        if not 0 < lo <= hi:
            raise ConfigError(f"scale: {list(self.scale)}, expected 0 < min <= max")
        for name in ("affine_p", "hflip", "vflip", "rot90", "blur", "noise", "brightness_contrast"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"{name}: {v}, expected a probability in [0, 1]")
        if not 0.0 <= self.rotate_deg <= 180.0:
            raise ConfigError(f"rotate_deg: {self.rotate_deg}, expected 0 to 180 (rotations of up to +- this many degrees)")
        lo, hi = self.noise_std
        if not 0.0 <= lo <= hi:
            raise ConfigError(f"noise_std: {list(self.noise_std)}, expected 0 <= min <= max (fractions of the pixel range)")
        for name in ("brightness_limit", "contrast_limit"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name}: {getattr(self, name)}, expected 0 to 1")
        # a transform's settings without its probability: the run would train without it, without a word
        default = AugmentConfig()

        def value(cfg, n):
            v = getattr(cfg, n)
            return tuple(v) if isinstance(v, (list, tuple)) else (v,)

        for p, names in (("affine_p", ("scale", "rotate_deg")), ("noise", ("noise_std",)),
                         ("brightness_contrast", ("brightness_limit", "contrast_limit"))):
            changed = [n for n in names if value(self, n) != value(default, n)]
            if changed and getattr(self, p) == 0:
                raise ConfigError(f"{', '.join(changed)} set but {p} is 0, so the transform never runs; expected "
                                  f"{p} > 0 (the probability of applying it)")


@dataclass
class LossConfig:
    """Cross-entropy (class weights, ignore 255) plus ``dice_weight`` x multiclass Dice."""

    class_weights: Optional[list[float]] = None  # cross-entropy weight per class (one per class), or null (equal)
    dice_weight: float = 0.0  # weight of the multiclass Dice term (0 = cross-entropy only)
    label_smoothing: float = 0.0  # cross-entropy label smoothing, in [0, 1]
    #: training loss on a stride x stride grid (logits resized once to that grid, each cell labelled by the
    #: majority of its labelled pixels: seg.lightning_module.cell_majority): 1 / stride^2 of the
    #: full-resolution loss's cost; 1 / model.input_scale matches the net's own input grid, so little is
    #: lost. Validation metrics are always at full resolution.
    stride: int = 1

    def validate(self) -> None:
        if not self.dice_weight >= 0:
            raise ConfigError(f"loss.dice_weight: {self.dice_weight}, expected >= 0 (0 = cross-entropy only)")
        if not 0 <= self.label_smoothing <= 1:
            raise ConfigError(f"loss.label_smoothing: {self.label_smoothing}, expected a value in [0, 1]")


@dataclass
class StageConfig:
    """One training stage: its epochs, batch size and learning rate; optionally a frozen backbone."""

    epochs: int  # passes over the training set in this stage
    batch_size: int = 8  # images per batch (per device); an optimizer step takes trainer.accumulate_grad_batches batches
    lr: float = 1e-4  # AdamW's peak learning rate (cosine-annealed within the stage)
    freeze_backbone: bool = False  # train the decoder only (the encoder's weights fixed)
    #: linear warm-up, in epochs of this stage (fractions allowed)
    warmup_epochs: float = 0.0

    def validate(self) -> None:
        if self.epochs < 1:
            raise ConfigError(f"epochs: {self.epochs}, expected a positive number of epochs")
        if self.batch_size < 1:
            raise ConfigError(f"batch_size: {self.batch_size}, expected a positive integer")
        if not self.lr > 0:
            raise ConfigError(f"lr: {self.lr}, expected a positive learning rate")
        if not 0 <= self.warmup_epochs <= self.epochs:
            raise ConfigError(f"warmup_epochs: {self.warmup_epochs}, expected 0..epochs ({self.epochs})")


@dataclass
class OptimConfig:
    """AdamW; per stage a linear warm-up then cosine annealing to ``min_lr_ratio`` x lr."""

    weight_decay: float = 0.01  # AdamW's decoupled weight decay
    betas: tuple[float, float] = (0.9, 0.999)  # AdamW's moment decays
    min_lr_ratio: float = 0.0  # the cosine's floor, as a fraction of the stage's lr
    #: > 0: keep an exponential moving average of the weights (decay d per optimizer step, ramped up as
    #: min(d, (1 + n) / (10 + n)) over the first n steps) and validate and save it instead of the last
    #: step's weights; 0 = off. Averaging the end of a run smooths the noise of its last steps. Not with
    #: half-precision weights (16-true, bf16-true: refused). A strategy that accumulates gradients itself
    #: (DeepSpeed) calls the optimizer step per micro-batch, so the average then decays per micro-batch
    ema_decay: float = 0.0

    def validate(self) -> None:
        if not self.weight_decay >= 0:
            raise ConfigError(f"optim.weight_decay: {self.weight_decay}, expected >= 0")
        if not all(0 <= b < 1 for b in self.betas):
            raise ConfigError(f"optim.betas: {list(self.betas)}, expected two values in [0, 1)")
        if not 0 <= self.min_lr_ratio <= 1:
            raise ConfigError(f"optim.min_lr_ratio: {self.min_lr_ratio}, expected a fraction of the stage's lr in [0, 1]")
        if not 0 <= self.ema_decay < 1:
            raise ConfigError(f"optim.ema_decay: {self.ema_decay}, expected 0 (off) or a decay in (0, 1), e.g. 0.999")


@dataclass
class TrainerConfig:
    """Lightning Trainer settings. ``precision: null`` = 16-mixed on CUDA, bf16-mixed on a CPU with native
    bf16 (AMX / AVX512-BF16), 32-true on other CPUs; or any Lightning precision string."""

    accelerator: str = "auto"  # Lightning's: auto (CUDA when present), cpu, gpu
    devices: Union[int, str] = "auto"  # Lightning's: how many devices (or which), e.g. 4 GPUs
    num_nodes: int = 1  # machines (DDP across nodes, through Lightning)
    strategy: str = "auto"  # Lightning's: auto, ddp, ...
    precision: Optional[str] = None  # see the section's text
    #: which weights the run folder keeps: the best validation mIoU or the last
    select: Literal["best", "last"] = "best"
    #: wall-clock limit "DD:HH:MM:SS" (the run stops cleanly and saves), or null
    max_time: Optional[str] = None
    #: with max_time: once the run falls behind (the remaining steps spread over the remaining time lead
    #: the step count by more than 2 % of the plan) the learning-rate schedule follows the time, so a run
    #: the cap stops still ends annealed (its schedule compressed to the time it had) instead of being cut
    #: at a high rate; where the schedule fits in the cap it follows the steps alone (reproducible). A cut
    #: run's weights depend on the machine's speed (as with any cap). One stage only (stages switch by
    #: epoch). See :func:`seg.lightning_module.lr_factor`
    anneal_to_max_time: bool = False
    max_steps: int = -1  # stop after this many optimizer steps (-1: the stages' epochs decide)
    accumulate_grad_batches: int = 1  # optimizer step every this many batches
    gradient_clip_val: Optional[float] = None  # clip the gradient norm to this, or null
    log_every_n_steps: int = 10  # CSV / TensorBoard logging interval
    val_every_n_epochs: int = 1  # validate every this many epochs
    #: torch CPU threads (torch.set_num_threads); null = torch's default
    num_threads: Optional[int] = None
    progress_bar: bool = True  # a progress bar per epoch (swapf train --no-progress turns it off)
    deterministic: bool = False  # torch's deterministic algorithms only (slower; matters on CUDA, whose fast kernels vary run to run)

    def validate(self) -> None:
        if self.max_time is not None and not re.match(r"^\d+:\d\d:\d\d:\d\d$", self.max_time):
            raise ConfigError(f"max_time: {self.max_time!r}, expected 'DD:HH:MM:SS' or null")
        if self.anneal_to_max_time and self.max_time is None:
            raise ConfigError("trainer.anneal_to_max_time: true needs trainer.max_time (the time to anneal to), got null")
        if self.num_threads is not None and self.num_threads < 1:
            raise ConfigError(f"num_threads: {self.num_threads}, expected a positive integer or null")
        for name in ("accumulate_grad_batches", "log_every_n_steps", "val_every_n_epochs", "num_nodes"):
            if getattr(self, name) < 1:
                raise ConfigError(f"trainer.{name}: {getattr(self, name)}, expected a positive integer")
        if self.max_steps < -1 or self.max_steps == 0:
            raise ConfigError(f"trainer.max_steps: {self.max_steps}, expected a positive step count or -1 (no limit)")
        # Lightning's forms: 'auto', -1 (all), a count, or device ids as a list string ('0,1'); checked here,
        # not after the datasets are built
        d = self.devices
        if isinstance(d, bool):
            ok = False
        elif isinstance(d, int):
            ok = d == -1 or d >= 1
        else:
            t = str(d).strip()
            ok = t in ("auto", "-1") or (re.fullmatch(r"\d+(\s*,\s*\d+)*\s*,?", t) is not None and t != "0")
        if not ok:
            raise ConfigError(f"trainer.devices: {d!r}, expected 'auto', -1 (all), a positive count or device ids "
                              "such as '0,1'")
        if self.gradient_clip_val is not None and not self.gradient_clip_val > 0:
            raise ConfigError(f"trainer.gradient_clip_val: {self.gradient_clip_val}, expected a positive norm or null")
        # Lightning's names, checked here rather than when the Trainer starts (after the run folder is written)
        if self.precision is not None and str(self.precision) not in PRECISIONS:
            raise ConfigError(f"trainer.precision: {self.precision!r}, expected null (chosen for the device) or one of "
                              f"{list(PRECISIONS)}")
        if str(self.accelerator) not in ACCELERATORS:
            raise ConfigError(f"trainer.accelerator: {self.accelerator!r}, expected one of {list(ACCELERATORS)}")


#: Lightning's precision names (lightning.fabric.connector._PRECISION_INPUT_STR and its aliases)
PRECISIONS = ("32-true", "16-mixed", "bf16-mixed", "64-true", "16-true", "bf16-true", "transformer-engine",
              "transformer-engine-float16", "32", "16", "bf16", "64")
#: Lightning's built-in accelerators
ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps", "tpu", "hpu")

#: Lightning precisions that keep the weights themselves in half precision
HALF_WEIGHTS = ("16-true", "bf16-true", "transformer-engine", "transformer-engine-float16")


@dataclass
class SegConfig:
    """A training run: writes ``<out_dir>/<run>/``."""

    run: str  # the run's name: it writes <out_dir>/<run>/
    classes: list[str]  # the classes the model predicts, in id order
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    stages: list[StageConfig] = field(default_factory=lambda: [StageConfig(epochs=1)])  # run one after the other
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    out_dir: str = "checkpoints"  # the folder of run folders
    seed: int = 0  # the run's seed (weights, crops, augmentation)

    def validate(self) -> None:
        if not 0 <= self.seed < 2**32:
            raise ConfigError(f"seed: got {self.seed}, expected an integer in [0, 2^32)")
        # a name, not a path: '..' (or '.') made out_dir's parent (or out_dir) the run folder, whose config.yaml
        # and metrics.json were overwritten; $ alone would also pass a trailing newline
        if not re.fullmatch(r"[A-Za-z0-9_.\-]+", self.run) or not self.run.strip("."):
            raise ConfigError(f"run: {self.run!r}, expected a folder name (letters, digits, _ . -; not only dots)")
        if not self.classes or len(set(self.classes)) != len(self.classes):
            raise ConfigError(f"classes: {self.classes}, expected a non-empty list of distinct class names")
        if len(self.classes) > 254:
            raise ConfigError(f"classes: {len(self.classes)} names, at most 254 allowed (255 = ignore)")
        if self.model.num_labels is not None and self.model.num_labels != len(self.classes):
            raise ConfigError(
                f"model.num_labels: {self.model.num_labels}, expected {len(self.classes)} = len(classes) {self.classes}"
            )
        if not self.stages:
            raise ConfigError("stages: empty, expected a list of stages with epochs")
        if self.trainer.anneal_to_max_time and len(self.stages) > 1:
            raise ConfigError(f"trainer.anneal_to_max_time: true needs a single stage, got {len(self.stages)} "
                              "(stages switch by epoch, a compressed schedule would not)")
        if self.optim.ema_decay > 0 and str(self.trainer.precision or "") in HALF_WEIGHTS:
            # Lightning casts the whole module, the average too: a (1 - d) step of 0.001 is below bf16's
            # resolution, so the average would stay near the early weights
            raise ConfigError(f"optim.ema_decay: {self.optim.ema_decay} with trainer.precision {self.trainer.precision!r} "
                              "(half-precision weights): the average cannot move in half precision; expected a mixed "
                              "or 32-bit precision (e.g. bf16-mixed), or ema_decay 0")
        if self.loss.stride < 1:
            raise ConfigError(f"loss.stride: {self.loss.stride}, expected an integer >= 1")
        if self.loss.stride > 1 and self.data.crop_size % self.loss.stride:
            raise ConfigError(f"loss.stride: {self.loss.stride}, expected a divisor of data.crop_size ({self.data.crop_size})")
        w = self.loss.class_weights
        if w is not None and (len(w) != len(self.classes) or any(v < 0 for v in w) or not any(v > 0 for v in w)):
            raise ConfigError(f"loss.class_weights: {w}, expected {len(self.classes)} non-negative values, not all 0 "
                              f"(one per class {self.classes})")
        src = self.source_classes
        for colour, name in self.data.palette.items():
            if name is not None and name not in src:
                raise ConfigError(f"data.palette.{colour}: class {name!r}, expected one of {src} or null (ignore)")
        for k, v in self.data.remap.items():
            if k not in src:
                raise ConfigError(f"data.remap.{k}: unknown source class, expected one of {src}")
            if v is not None and v not in self.classes:
                raise ConfigError(f"data.remap.{k}: {v!r}, expected one of {self.classes} or null (ignore)")
        unmapped = [c for c in src if c not in self.data.remap and c not in self.classes]
        if unmapped:
            raise ConfigError(f"data.remap: no entry for source class(es) {unmapped}, expected a class of {self.classes} or null")

    @property
    def source_classes(self) -> list[str]:
        return list(self.data.source_classes) or list(self.classes)

    @property
    def run_dir(self) -> Path:
        return Path(self.out_dir) / self.run


def load_seg_config(path: Optional[str] = None, overrides: Iterable[str] = ()) -> SegConfig:
    """Load and validate a run config (see module docstring); raises ConfigError naming file and key."""
    return load_config(SegConfig, path, overrides)
