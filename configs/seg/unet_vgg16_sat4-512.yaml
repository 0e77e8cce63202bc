# The paper's satellite model: U-Net with a VGG16 encoder, 4 classes (building, ground, road, vegetation),
# 512 x 512 crops, random scaling / rotation / cropping / flipping, cross-entropy ignoring 255, AdamW with
# cosine annealing. The epoch count and learning rate are ours (the paper does not list them for the U-Net).
# Set model.encoder_weights to a local ImageNet VGG16 state dict to start from pretrained weights.
run: unet_vgg16_sat4-512
classes: [building, ground, road, vegetation]
seed: 0
model:
  name: unet_vgg16
  encoder: vgg16
  encoder_weights: null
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
  crop_size: 512
  samples_per_epoch: 512
  val_tile: 512
  cache: true
  num_workers: 4
augment:
  affine_p: 0.8
  scale: [0.5, 2.0]
  rotate_deg: 180
  hflip: 0.5
  vflip: 0.5
stages:
  - {epochs: 100, batch_size: 8, lr: 0.0003, warmup_epochs: 2}
optim:
  weight_decay: 0.01
trainer:
  val_every_n_epochs: 5
  # tile 8 is the test tile (the demo localizes on it, seg_dubai_unet scores on it): keep the last
  # weights, do not pick the epoch that scores best on it
  select: last
