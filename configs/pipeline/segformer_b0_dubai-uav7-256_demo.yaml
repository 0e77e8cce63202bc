# The demo's UAV segmenter: SegFormer-B0 (MiT-b0 sizes, from scratch: no pretrained weights offline) on
# 256 x 256 UAV frames rendered over the real Dubai tiles 1-7 (pipelines.demo_data), never tile 8, which
# the demo localizes on. Train split: every part but image_part_009 of tiles 1-7; val: the image_part_009s.
# One pass over 2400 distinct frames (300 steps of 8; fresh frames are cheaper to render than epochs are to
# repeat), cosine-annealed, so that `make demo`'s first run fits its 15-minute budget on 2 cores. A wall-clock
# cap (trainer.max_time) guards the budget on a loaded machine: the run stops cleanly and keeps the last weights.
run: segformer_b0_dubai-uav7-256_demo
classes: [roof, wall, ground, road, vegetation, water, vehicle]
seed: 0
model:
  name: segformer_b0
  num_labels: 7
  # the net sees the 256 px frames at 128 px (about 1.8 m/px at 200 m): 4x cheaper on CPU; logits resized once to 256
  input_scale: 0.5
data:
  root: out/demo/uav-dubai
  train: [train]
  val: [val]
  crop_size: 256
  val_tile: 256
augment:
  affine_p: 0.5
  scale: [0.8, 1.25]
  rotate_deg: 180
  hflip: 0.5
  vflip: 0.5
  blur: 0.2
  noise: 0.2
  brightness_contrast: 0.5
loss:
  dice_weight: 0.0
stages:
  - {epochs: 1, batch_size: 8, lr: 0.002, warmup_epochs: 0.1}
trainer:
  num_threads: 2
  val_every_n_epochs: 100
  select: last
  max_time: "00:00:11:00"
  progress_bar: true
  log_every_n_steps: 10
