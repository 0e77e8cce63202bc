"""swapf.seg: config-driven training, evaluation, export and inference of segmentation models.

Public API::

    from seg import load_model, build_model, train, load_seg_config
    model = load_model("checkpoints/unet_vgg16_dubai-sat4")   # eval mode, CUDA when present
    labels = model.predict(images)   # (B, H, W, 3) uint8 RGB -> (B, H, W) uint8 class ids

Imports are lazy so that ``import seg`` stays cheap.
"""

from __future__ import annotations

import os as _os

# no network at run time: albumentations checks PyPI for a newer version when it is imported (a caller importing
# seg.data directly had a connection to pypi.org opened; only seg.training set this). The Hugging Face hub is
# left to the caller's settings: swapf's own model loading reads local files only (local_files_only)
_os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")

__all__ = ["load_model", "build_model", "train", "evaluate", "load_seg_config", "SegModel", "SegConfig"]

_WHERE = {
    "load_model": "seg.checkpoint",
    "build_model": "seg.models",
    "SegModel": "seg.models",
    "train": "seg.training",
    "evaluate": "seg.evaluation",
    "load_seg_config": "seg.config",
    "SegConfig": "seg.config",
}


def __getattr__(name: str):
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'seg' has no attribute {name!r}")
