# U-Net (VGG16-BN encoder, from scratch) on the real Dubai MBRSC tiles: tiles 1-7 train, tile 8 validation.
# 4 satellite classes; water (and unlabeled) -> 255 (ignore). About 32 min on two CPU threads with bf16-mixed
# on a Zen 5 EPYC (benchmarks/results/seg_dubai_unet.md, the latest record; 40 min on a Xeon with AMX).
# bf16-mixed is the default precision on CPUs with AMX / AVX512-BF16: 2.1-2.3x the fp32 step rate with
# AVX512-BF16, 3.7-4.1x with AMX (seg_throughput.md); on other CPUs the 55-minute cap stops it earlier.
# The net sees the 1 m/px tiles at 2 m/px (input_scale 0.5), logits resized back to full resolution.
# Writes checkpoints/unet_vgg16_dubai-sat4/. Benchmark: benchmarks/seg_dubai_unet.py
run: unet_vgg16_dubai-sat4
classes: [building, ground, road, vegetation]
seed: 0
model:
  name: unet_vgg16
  encoder: vgg16_bn
  encoder_weights: null
  input_scale: 0.5
data:
  root: ../shared/data/dubai-mbrsc
  train: [tile1, tile2, tile3, tile4, tile5, tile6, tile7]
  val: [tile8]
  mask_format: rgb
  palette:
    "#3C1098": building
    "#8429F6": ground
    "#6EC1E4": road
    "#FEDD3A": vegetation
    "#E2A929": water
    "#9B9B9B": null
    "#000000": null
  source_classes: [building, ground, road, vegetation, water]
  remap: {water: null}
  crop_size: 384
  samples_per_epoch: 192
  # each image equally often (the default), not in proportion to its area (tile 7 would get half the
  # samples): leave-tile-2-out, 12 epochs, 'image' 0.439 mIoU / 69.1 % against 'area' 0.354 / 64.8 %
  sample_by: image
  val_tile: 512
  cache: true
augment:            # the paper's satellite augmentation: random scaling, rotation, cropping, flipping
  affine_p: 0.8
  scale: [0.75, 1.33]
  rotate_deg: 180
  hflip: 0.5
  vflip: 0.5
loss:
  dice_weight: 0.5
stages:
  - {epochs: 80, batch_size: 8, lr: 0.001, warmup_epochs: 2}
optim:
  weight_decay: 0.0001
  min_lr_ratio: 0.02
trainer:
  num_threads: 2
  max_time: "00:00:55:00"   # hard wall-clock cap; the run stops cleanly and keeps its last weights
  val_every_n_epochs: 40
  select: last              # tile 8 is the test tile: no checkpoint selection on it
  progress_bar: false
  log_every_n_steps: 5
