# The demo's UAV segmenter: SegFormer-B0 (MiT-b0 sizes, from scratch: no pretrained weights offline) on
# 256 x 256 UAV frames rendered over the real Dubai tiles 1-7 (pipelines.demo_data), never tile 8, which
# the demo localizes on. Train split: every part but image_part_009 of tiles 1-7; val: the image_part_009s.
# Twelve passes over 2400 distinct frames (3600 steps of 8), cosine-annealed, the loss on the net's own
# 64 px grid (loss.stride 4: a 1.63x faster step, benchmarks/results/seg_loss_stride.md). 3600 steps took
# 4.5 min (270 s) on the AMD EPYC (Zen 5, AVX-512) VM in one hour, under the cap (the run then reproducible);
# the checkpoint of benchmarks/results/pipeline_demo.md's latest record was trained in a slower hour of that
# VM and stopped at the cap after 3454 of 3600 steps (420 s): with it the demo flight's labels are 78.0 %
# right and localizer seeds 0-5 converge at frames 14-54. Eight passes (the earlier 2400 steps) labelled it 73.5 % right (an older
# record of that file, in git). Other training seeds of this recipe: 67-79 %
# (benchmarks/results/pipeline_demo_train_seeds.md). A
# wall-clock cap (trainer.max_time, 7 minutes; with the U-Net's 6 the first run stays within 15) guards the
# budget on a slower or loaded machine (an Intel Xeon VM gets about 2200 steps in 7 minutes): the run stops
# cleanly, keeps the last weights, and the report says so.
run: segformer_b0_dubai-uav7-256_demo
classes: [roof, wall, ground, road, vegetation, water, vehicle]
seed: 0
model:
  name: segformer_b0
  num_labels: 7
  # the net sees the 256 px frames at 64 px (about 3.6 m/px at 200 m): 16x fewer pixels than full
  # resolution (training 10x faster on CPU, benchmarks/results/seg_throughput.md), logits (16 x 16) resized
  # once to 256. What limits the demo is how far training gets, not this resolution.
  input_scale: 0.25
data:
  root: out/demo/uav-dubai
  train: [train]
  val: [val]
  crop_size: 256
  val_tile: 256
  # one worker process decodes and augments the next batches on the second core
  num_workers: 1
augment:
  # no affine: every frame is already rendered at a random yaw and altitude (150-250 m)
  hflip: 0.5
  vflip: 0.5
  blur: 0.2
  noise: 0.2
  brightness_contrast: 0.5
loss:
  dice_weight: 0.5
  # the net sees 64 px and predicts 16 x 16: the loss on a 64 x 64 grid instead of 256 x 256 loses little
  # and makes the step 1.63x faster (benchmarks/results/seg_loss_stride.md; 2.21x on a Xeon); validation
  # stays at full resolution
  stride: 4
stages:
  - {epochs: 12, batch_size: 8, lr: 0.003, warmup_epochs: 0.2}
trainer:
  # fp32 even on CPUs with native bf16: at 64 px the step is overhead-bound, so bf16 gave no speed in a
  # 300-step trial (scratch, an earlier session's notes on the seg issue) and a lower val mIoU; fp32 also
  # keeps the recorded demo results
  precision: 32-true
  # one thread, leaving the other core to the data-loading worker (3600 steps in 270 s on the Zen 5 EPYC
  # of benchmarks/results/pipeline_demo.md)
  num_threads: 1
  val_every_n_epochs: 100
  select: last
  max_time: "00:00:07:00"
  # a slower CPU than the schedule was sized for: the learning rate still anneals by the cap
  # (the schedule compressed to the time it had) instead of stopping at a high rate
  anneal_to_max_time: true
  progress_bar: true
  log_every_n_steps: 10
