# Tiny SegFormer for tests (hidden sizes 8-16, one block per stage; builds offline in a second).
run: segformer_tiny_toy3-64
classes: [background, a, b]
seed: 0
model:
  name: segformer_b0
  num_labels: 3
  segformer:
    hidden_sizes: [8, 8, 16, 16]
    depths: [1, 1, 1, 1]
    num_attention_heads: [1, 1, 1, 1]
    decoder_hidden_size: 16
data:
  root: tests-data
  train: [train]
  val: [train]
  crop_size: 64
  val_tile: 64
stages:
  - {epochs: 1, batch_size: 4, lr: 0.01, freeze_backbone: true}
  - {epochs: 2, batch_size: 2, lr: 0.01}
trainer:
  num_threads: 1
  progress_bar: false
  log_every_n_steps: 1
