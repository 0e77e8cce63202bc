# Small CPU run of SegFormer-B0 on synthetic UAV frames (pipelines.synth.datasets.write_uav_dataset at
# 256 x 256) under out/synth-uav/{train,val}. From scratch (no pretrained MiT-b0 offline), so there is no
# frozen-backbone stage: freezing a random encoder only wastes the CPU budget. With model.pretrained set,
# add the paper's frozen stage back (see segformer_b0_uav7-512.yaml).
run: segformer_b0_uav7-256_cpu-demo
classes: [roof, wall, ground, road, vegetation, water, vehicle]
seed: 0
model:
  name: segformer_b0
  num_labels: 7
data:
  root: out/synth-uav
  train: [train]
  val: [val]
  crop_size: 256
  val_tile: 512
augment:
  affine_p: 0.5
  scale: [0.75, 1.25]
  rotate_deg: 180
  hflip: 0.5
  vflip: 0.5
  blur: 0.2
  noise: 0.2
  brightness_contrast: 0.5
stages:
  - {epochs: 10, batch_size: 8, lr: 0.002, warmup_epochs: 0.5}
trainer:
  num_threads: 2
  val_every_n_epochs: 4
  progress_bar: true
