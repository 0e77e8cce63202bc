# Small CPU run of the VGG16 U-Net on synthetic satellite tiles (pipelines.synth.datasets.write_sat_dataset)
# under out/synth-sat/{train,val}: 256 x 256 crops seen at half resolution, a few minutes on 2 cores.
run: unet_vgg16_sat4-256_cpu-demo
classes: [building, ground, road, vegetation]
seed: 0
model:
  name: unet_vgg16
  encoder: vgg16_bn
  input_scale: 0.5
data:
  root: out/synth-sat
  train: [train]
  val: [val]
  # write_sat_dataset(water="ignore") masks are already in the 4 classes with water = 255
  crop_size: 256
  samples_per_epoch: 64
  val_tile: 512
augment:
  affine_p: 0.8
  scale: [0.75, 1.33]
  rotate_deg: 180
  hflip: 0.5
  vflip: 0.5
loss:
  dice_weight: 0.5
stages:
  - {epochs: 8, batch_size: 8, lr: 0.001, warmup_epochs: 1}
trainer:
  num_threads: 2
  val_every_n_epochs: 4
