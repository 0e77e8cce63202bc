"""Run folders: ``<out_dir>/<run>/`` with ``model.safetensors``, ``config.yaml``, ``classes.json``,
``metrics.json`` (plus ``confusion.csv``/``.png``, ``logs/`` and Lightning's resumable ``lightning/*.ckpt``).

Loading never unpickles: weights come from safetensors; the architecture from the safetensors metadata
and the resolved ``config.yaml`` (``yaml.safe_load``).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Optional

import torch

from localize.formats import atomic_write_bytes, atomic_write_text
from localize.schema import dump_config, load_config
from localize.taxonomy import IGNORE
from seg.config import SegConfig
from seg.models import SegModel, build_model

WEIGHTS = "model.safetensors"
CONFIG = "config.yaml"
CLASSES = "classes.json"
METRICS = "metrics.json"


def save_weights(model: SegModel, path: str | os.PathLike) -> None:
    """Write the model's state dict and its description (name, classes, arch) as safetensors, atomically."""
    from safetensors.torch import save

    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    meta = {
        "format": "swapf-seg/1",
        "model": model.name,
        "classes": json.dumps(list(model.classes)),
        "arch": json.dumps(model.arch),
        "pad_multiple": str(model.pad_multiple),
        "sha256": tensors_sha256(state),  # safetensors checks only its header: this catches damaged data
    }
    atomic_write_bytes(path, save(state, metadata=meta))


def tensors_sha256(state: dict) -> str:
    """SHA-256 of a state dict's tensor bytes, in key order (the dtype and shape are the header's)."""
    import hashlib

    h = hashlib.sha256()
    for k in sorted(state):
        t = state[k].detach().cpu().contiguous()
        h.update(k.encode())
        if t.numel():
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def save_run(model: SegModel, cfg: SegConfig, run_dir: str | os.PathLike, metrics: Optional[dict] = None) -> Path:
    """Write the run folder's four files; returns the folder. The weights go last: a folder with
    ``model.safetensors`` is a finished run (the demo reuses it), so the other files must be there by then."""
    d = Path(run_dir)
    d.mkdir(parents=True, exist_ok=True)
    dump_config(cfg, d / CONFIG)
    atomic_write_text(d / CLASSES, json.dumps({"classes": list(model.classes), "ignore": IGNORE}, indent=2) + "\n")
    if metrics is not None:
        atomic_write_text(d / METRICS, json.dumps(metrics, indent=2) + "\n")
    save_weights(model, d / WEIGHTS)
    return d


def read_classes(run_dir: str | os.PathLike) -> list[str]:
    p = Path(run_dir) / CLASSES
    if not p.is_file():
        raise FileNotFoundError(f"{p}: classes.json missing from the checkpoint folder")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
        classes = data["classes"]
    except (json.JSONDecodeError, KeyError, TypeError, UnicodeDecodeError) as e:
        raise ValueError(f"{p}: expected {{\"classes\": [names...]}} ({e})") from None
    if not isinstance(classes, list) or not all(isinstance(c, str) for c in classes):
        raise ValueError(f"{p}: 'classes' is {classes!r}, expected a list of names")
    return classes


def checkpoint_header(run_dir: Path, wfile: Path):
    """``(config, classes, metadata, arch)`` of a checkpoint, checked for agreement without loading the
    weights: ``classes.json``, ``config.yaml`` and the weights file's own metadata must name the same classes
    (the onnx backend, which never loads the weights when its exported graph is current, relies on it)."""
    from safetensors import safe_open

    if not wfile.is_file():
        raise FileNotFoundError(f"{wfile}: weights missing (expected {wfile.name} in the checkpoint folder)")
    cfg = load_config(SegConfig, run_dir / CONFIG)
    classes = read_classes(run_dir)
    if classes != list(cfg.classes):
        raise ValueError(f"{run_dir / CLASSES}: classes {classes} differ from {run_dir / CONFIG} classes {list(cfg.classes)}")
    try:
        with safe_open(str(wfile), framework="pt") as fh:
            meta = fh.metadata() or {}
    except Exception as e:
        raise ValueError(f"{wfile}: not a valid safetensors file ({e})") from None
    if meta.get("format", "").split("/")[0] != "swapf-seg":
        raise ValueError(f"{wfile}: metadata 'format' is {meta.get('format')!r}, expected a swapf-seg checkpoint")
    if meta.get("model") != cfg.model.name:
        raise ValueError(f"{wfile}: model {meta.get('model')!r} differs from config model.name {cfg.model.name!r}")
    try:
        meta_classes, arch = json.loads(meta.get("classes", "[]")), json.loads(meta["arch"])
    except (KeyError, json.JSONDecodeError) as e:
        raise ValueError(f"{wfile}: metadata 'classes' / 'arch' missing or not JSON ({e!r}), expected the "
                         "swapf-seg checkpoint's JSON entries") from None
    if meta_classes != classes:
        raise ValueError(f"{wfile}: classes {meta.get('classes')} differ from {run_dir / CLASSES} {classes}")
    return cfg, classes, meta, arch


def resolve_device(device: Optional[str | torch.device] = None) -> torch.device:
    """``None``/``"auto"`` -> CUDA when present, else CPU."""
    if device is None or device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {str(device)!r}: CUDA requested but not available here (no GPU or no driver); "
                         "expected 'cpu', or 'auto' (CUDA when present)")
    return dev


def checkpoint_dir(path: str | os.PathLike, option: str = "--checkpoint") -> Path:
    """The checkpoint folder that ``path`` names: the folder itself, or the folder of its
    ``model.safetensors`` when the weights file is given. Anything else is a clear error."""
    from localize.formats import FormatError

    p = Path(path)
    if p.is_dir():
        return p
    if p.is_file():
        if p.name == WEIGHTS and (p.parent / CONFIG).is_file():
            return p.parent
        raise FormatError(f"{p}: {option} is a file, expected the checkpoint folder that holds {WEIGHTS}, {CONFIG} "
                          f"and {CLASSES} (e.g. {p.parent})")
    raise FileNotFoundError(f"{p}: {option}: checkpoint folder not found (expected a folder with {WEIGHTS}, {CONFIG}, "
                            f"{CLASSES}, as swapf train writes)")


def _check_shapes(cfg, classes, arch, wfile: Path) -> None:
    """The model the metadata describes, built on the meta device (no memory), against the weights file's
    tensor shapes, before the real model is allocated: a 1 KB file's metadata could ask for a model of
    100 GB (hidden sizes of 32,768: security review)."""
    from safetensors import safe_open

    with safe_open(str(wfile), framework="pt") as f:
        stored = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}
    # the meta device saves the tensors' memory, not the modules': a depth of 100,000 blocks would build (tens of GB
    # of Python objects) before any compare; a block holds at least one tensor of the file
    blocks = sum(v if isinstance(v, int) else sum(x for x in v if isinstance(x, int)) if isinstance(v, list) else 0
                 for k, v in (arch or {}).items() if any(w in k for w in ("depth", "layers", "blocks")))
    if blocks > len(stored):
        raise ValueError(f"{wfile}: its metadata describes {blocks:,} blocks or layers, more than the file's "
                         f"{len(stored):,} tensors; expected the weights of the model its metadata describes")
    with torch.device("meta"):
        shapes = {k: tuple(v.shape) for k, v in build_model(cfg.model, classes, arch=arch).state_dict().items()}
    n = sum(math.prod(s) for s in shapes.values())
    if stored != shapes:
        bad = [k for k in shapes if stored.get(k) != shapes[k]][:3] or [k for k in stored if k not in shapes][:3]
        raise ValueError(f"{wfile}: its metadata describes a model ({n:,} parameters) whose tensors differ from the "
                         f"file's (e.g. {', '.join(f'{k} {shapes.get(k)} against {stored.get(k)}' for k in bad)}); "
                         "expected the weights of the model its metadata describes")


def load_model(path: str | os.PathLike, device: Optional[str | torch.device] = None) -> SegModel:
    """Load a checkpoint folder (or its ``model.safetensors``) for inference.

    Returns a :class:`SegModel` in eval mode on ``device`` (default: CUDA when present), with
    ``.classes``, its normalization and ``predict(images uint8 (B, H, W, 3)) -> (B, H, W) uint8``.
    """
    from safetensors.torch import load_file

    p = Path(path)
    run_dir = p.parent if p.suffix == ".safetensors" else p
    wfile = p if p.suffix == ".safetensors" else run_dir / WEIGHTS  # a weights file named: that one
    if p.is_file() and p.suffix != ".safetensors":  # e.g. its config.yaml: the folder is what to give
        checkpoint_dir(p, "the path given to load_model")
    if not run_dir.is_dir():
        raise FileNotFoundError(f"{run_dir}: checkpoint folder not found")
    if not wfile.is_file():
        raise FileNotFoundError(f"{wfile}: weights missing (expected {wfile.name} in the checkpoint folder)")
    cfg, classes, meta, arch = checkpoint_header(run_dir, wfile)
    _check_shapes(cfg, classes, arch, wfile)
    model = build_model(cfg.model, classes, arch=arch)
    state = load_file(str(wfile))
    if "sha256" in meta and tensors_sha256(state) != meta["sha256"]:  # checkpoints saved before it have none
        raise ValueError(f"{wfile}: the tensor data does not match the checksum in its metadata (a damaged or "
                         "partly overwritten file); expected the weights as saved")
    try:
        missing, unexpected = model.load_state_dict(state, strict=False)
    except RuntimeError as e:  # tensors of the wrong shape
        detail = " ".join(str(e).split())[:400]
        raise ValueError(f"{wfile}: weights do not fit the model described by its metadata ({detail})") from None
    if missing or unexpected:
        raise ValueError(f"{wfile}: weights do not fit the model (missing {missing[:5]}, unexpected {unexpected[:5]})")
    return model.eval().to(resolve_device(device))
