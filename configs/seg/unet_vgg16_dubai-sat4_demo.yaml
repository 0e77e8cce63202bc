# The demo's satellite segmenter: the VGG16-BN U-Net (from scratch: no pretrained weights offline) on the
# real Dubai tiles 1-7, never tile 8, whose satellite image it turns into the demo's semantic map (as the
# SWA-PF paper does: a U-Net map of the satellite image, a SegFormer on the UAV frames).
# Train split: every part but image_part_009 of tiles 1-7; val: the image_part_009s (pipelines.demo puts
# them under out/demo/sat-dubai/{train,val}/, linked to ../shared/data/dubai-mbrsc). The settings of
# configs/seg/unet_vgg16_dubai-sat4.yaml (4 classes, water ignored), but the 1 m/px tiles seen at 4 m/px
# (input_scale 0.25, not 0.5) and 16 epochs instead of 80, so that `make demo`'s first run fits its
# 15-minute budget (at 0.5 a step costs 5x as much on two AVX2 cores: a 5-minute cap then stopped it after
# 34 of 192 steps, and the demo, on a map 70 % right, converged 700 m off: a 2026-12-17 record of
# benchmarks/results/pipeline_demo.md on an AVX2 EPYC, since replaced there; in git, commit 3db00a0).
# Why 16 (2026-12-24): with 8, the localizer on the flight's true label frames ranged from 34 to 93 %
# Recall@10m over U-Net training draws (benchmarks/results/pipeline_demo.md); with 16, 87-100 % (24: 90-96 %).
# 16 epochs take 2.7 minutes on the Zen 5 EPYC (bf16). A wall-clock cap (trainer.max_time, 6 minutes,
# annealed to it) guards the budget on slower CPUs (fp32 on two AVX2 cores took 5-6 minutes for 8 epochs, so
# 16 would take about 11 uncapped; not measured): the run stops cleanly, keeps the last weights, and the
# report says so.
run: unet_vgg16_dubai-sat4_demo
classes: [building, ground, road, vegetation]
seed: 0
model:
  name: unet_vgg16
  encoder: vgg16_bn
  encoder_weights: null
  input_scale: 0.25
data:
  root: out/demo/sat-dubai
  train: [train]
  val: [val]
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
  val_tile: 512
  cache: true
augment:
  affine_p: 0.8
  scale: [0.75, 1.33]
  rotate_deg: 180
  hflip: 0.5
  vflip: 0.5
loss:
  dice_weight: 0.5
stages:
  - {epochs: 16, batch_size: 8, lr: 0.001, warmup_epochs: 0.5}
optim:
  weight_decay: 0.0001
  min_lr_ratio: 0.02
trainer:
  num_threads: 2
  max_time: "00:00:06:00"
  # a slower CPU than the schedule was sized for: the learning rate still anneals by the cap
  # (the schedule compressed to the time it had) instead of stopping at a high rate
  anneal_to_max_time: true
  val_every_n_epochs: 100
  select: last
  progress_bar: true
  log_every_n_steps: 5
