# The paper's UAV model: SegFormer-B0 (MiT-b0), 7 UAV classes, 512 x 512 frames.
# The paper's schedule: stage 1, 50 epochs with the backbone frozen at batch 32; stage 2, 200 epochs of
# fine-tuning at batch 8; AdamW with cosine annealing. Set model.pretrained to a local folder with
# MiT-b0 / SegFormer weights (config.json + model.safetensors) to start from pretrained weights.
# Data: synthetic UAV frames (pipelines.synth.datasets.write_uav_dataset) under out/synth-uav/{train,val}.
run: segformer_b0_uav7-512
classes: [roof, wall, ground, road, vegetation, water, vehicle]
seed: 0
model:
  name: segformer_b0
  pretrained: null
  num_labels: 7
data:
  root: out/synth-uav
  train: [train]
  val: [val]
  mask_format: index
  crop_size: 512
  val_tile: 512
  num_workers: 4
augment:            # satellite augmentation plus blur, noise, brightness and contrast for UAV frames
  affine_p: 0.5
  scale: [0.75, 1.25]
  rotate_deg: 180
  hflip: 0.5
  vflip: 0.5
  blur: 0.3
  noise: 0.3
  brightness_contrast: 0.5
stages:
  - {epochs: 50, batch_size: 32, lr: 0.0006, freeze_backbone: true, warmup_epochs: 1}
  - {epochs: 200, batch_size: 8, lr: 0.00006}
optim:
  weight_decay: 0.01
trainer:
  val_every_n_epochs: 5
