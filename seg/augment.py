"""Training augmentation from config (albumentations).

Satellite tiles: the paper's random scaling, rotation, cropping and flipping. UAV frames: plus blur,
noise, brightness and contrast. Masks are warped with nearest neighbour and padded with 255 (ignore).
"""

from __future__ import annotations

import math
import random

import cv2
import numpy as np

from localize.taxonomy import IGNORE
from seg.config import AugmentConfig


def precrop_size(cfg: AugmentConfig, crop: int) -> int:
    """Side of the region cut before the affine warp, so the final crop never sees the warp's border."""
    if cfg.affine_p <= 0:
        return crop
    reach = math.sqrt(2.0) if cfg.rotate_deg > 0 else 1.0
    return int(math.ceil(crop * reach / min(cfg.scale[0], 1.0))) + 2


def build_train_transform(cfg: AugmentConfig, crop: int):
    """``A.Compose`` taking a pre-cropped region (see :func:`precrop_size`) to a ``crop`` x ``crop`` sample."""
    import albumentations as A

    t: list = []
    if cfg.affine_p > 0:
        # keep_ratio: one scale for both axes (albumentations draws x and y apart by default: a stretch of up
        # to 1.8x between them at [0.75, 1.33], shapes nadir imagery never shows); balanced_scale: zooming in
        # and out equally likely (a uniform draw over [0.5, 2] zooms in two times out of three)
        t.append(A.Affine(scale=tuple(cfg.scale), rotate=(-cfg.rotate_deg, cfg.rotate_deg), interpolation=cv2.INTER_LINEAR,
                          mask_interpolation=cv2.INTER_NEAREST, border_mode=cv2.BORDER_CONSTANT, fill=0,
                          fill_mask=IGNORE, keep_ratio=True, balanced_scale=True, p=cfg.affine_p))
    t.append(A.CenterCrop(crop, crop, pad_if_needed=True, border_mode=cv2.BORDER_CONSTANT, fill=0, fill_mask=IGNORE))
    if cfg.hflip > 0:
        t.append(A.HorizontalFlip(p=cfg.hflip))
    if cfg.vflip > 0:
        t.append(A.VerticalFlip(p=cfg.vflip))
    if cfg.rot90 > 0:
        t.append(A.RandomRotate90(p=cfg.rot90))
    if cfg.blur > 0:
        t.append(A.GaussianBlur(blur_limit=(3, 5), sigma_limit=(0.3, 1.5), p=cfg.blur))
    if cfg.noise > 0:
        t.append(A.GaussNoise(std_range=tuple(cfg.noise_std), p=cfg.noise))
    if cfg.brightness_contrast > 0:
        t.append(A.RandomBrightnessContrast(brightness_limit=cfg.brightness_limit, contrast_limit=cfg.contrast_limit,
                                            p=cfg.brightness_contrast))
    compose = A.Compose(t)
    seed_aug(compose, 0)  # reseeded per sample by the dataset (seed_aug: one generator for all transforms)
    return compose


def seed_aug(transform, seed: int) -> None:
    """One generator, seeded per sample, shared by every transform of the pipeline in turn.

    Not ``Compose.set_random_seed``: in albumentations 2.x it gives each transform its own generator
    from the same seed, so they all draw the same numbers and fire together (hflip and vflip at 0.5
    flipped both ways or neither, never one).
    """
    transform.set_random_state(np.random.default_rng(seed), random.Random(seed))
