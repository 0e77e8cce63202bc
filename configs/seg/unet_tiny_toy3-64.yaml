# Tiny U-Net for tests (3 toy classes, 64 px, mobilenet_v2 encoder at depth 3): set data.root to a
# folder with train/ (and val/) made by seg.toydata.write_toy_dataset.
run: unet_tiny_toy3-64
classes: [background, a, b]
seed: 0
model:
  name: unet
  encoder: mobilenet_v2
  encoder_depth: 3
  decoder_channels: [16, 16, 16]
data:
  root: tests-data
  train: [train]
  val: [train]
  crop_size: 64
  val_tile: 64
augment:
  hflip: 0.5
stages:
  - {epochs: 2, batch_size: 4, lr: 0.003}
trainer:
  num_threads: 1
  progress_bar: false
  log_every_n_steps: 1
