"""swapf.seg: config-driven training, evaluation, export and inference of segmentation models."""
