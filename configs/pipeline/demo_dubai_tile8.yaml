# The demo (`make demo` = `swapf demo`): a 256 x 256 px, 60 deg flight at 200 m over the real Dubai tile 8
# part 3 RGB image (rendered by pipelines.synth, seed in pipelines/demo.py). As in the SWA-PF paper, the
# satellite image is segmented into the semantic map by a U-Net (configs/seg/unet_vgg16_dubai-sat4_demo.yaml)
# and the video by SegFormer-B0 (configs/seg/segformer_b0_dubai-uav7-256_demo.yaml), both trained on
# Dubai tiles 1-7 only; SWA-PF localizes on that map. The dataset's own tile 8 mask (gt_map) only scores
# the map in the report. `swapf demo` writes the flight under runs/demo/flight/ before running this config.
name: demo_dubai_tile8
out_dir: runs/demo/run
seed: 0
inputs:
  video: runs/demo/flight/video.mp4
  telemetry: runs/demo/flight/telemetry.csv
  camera: runs/demo/flight/camera.yaml
  gt: runs/demo/flight/gt.csv
  satellite: data/dubai/tile8_part3.jpg
  satellite_mpp: 1.0
  gt_map: runs/demo/flight/map.png
  gt_labels: runs/demo/flight/labels
# also localize on the flight's true label frames (runs/demo/run/reference_true_labels/), on the same map:
# what a perfect UAV segmenter would give, printed beside the demo segmenter's result
reference_true_labels: true
map_segment:
  checkpoint: checkpoints/unet_vgg16_dubai-sat4_demo
  backend: onnx
segment:
  checkpoint: checkpoints/segformer_b0_dubai-uav7-256_demo
  backend: onnx
  # (the default) the localizer weighs each map class by how often the checkpoint's predictions of it
  # are right on its validation frames (its confusion.csv: localize.observation.confusion), so a frame
  # of unreliable classes says less and a confirmation takes more frames. On held-out flights 1-8 (16
  # runs) it turned four confidently wrong runs into none (benchmarks/results/pipeline_demo_heldout.md)
  class_reliability: true
  batch: 4
  previews: false
  overlay: true
localize:
  # the U-Net map has no water class (its training ignores water, as the paper's 4 classes do): the
  # UAV's water pixels are then not used (what the default `water: auto` does; written out because the
  # demo depends on it)
  mapping: {roof: building, wall: building, ground: ground, road: road, vegetation: vegetation, water: auto,
            vehicle: road}
  # both sides of the comparison are segmentations here (the map about 87 % right, the flight's labels
  # about 78 %), so one sample's cost is capped lower than the default 4 (the synthetic benchmark's,
  # on a true map): a mislabelled pixel pulls less; and the distance scale once converged is 2 m, not
  # the default 6: the cost is capped at sqrt(2 x 2.5) x 2 = 4.5 m off, so the cloud follows the map's
  # edges instead of drifting along the track with the telemetry's scale error. Both chosen on
  # held-out flights over tile 8 (flights 1-8, not the demo's): sigma_m 6 -> 2 took them from 79.8 to
  # 93.4 % Recall@10m on segmented frames (the SegFormer draw of that choice; on the next draw 82.0 ->
  # 89.7 %), 87.7 to 96.1 % on true ones, no run wrong (benchmarks/pipeline_demo_heldout.py,
  # results/pipeline_demo_heldout.md); the demo flight's localizer seeds 0-5: mean 89.3 -> 99.0 %, and with
  # the ring descriptors of 2026-12-24 100 % each (results/pipeline_demo.md, its latest record). A poor
  # SegFormer draw is confirmed wrong a little more often (results/pipeline_demo_train_seeds.md)
  sensor: {floor: 2.5, sigma_m: 2.0}
  # the exhaustive track search (localize/swapf/search.py): with both sides segmentations one frame says
  # little. On the checkpoints of 2026-12-23 the filter alone converged at frames 51-123 over localizer
  # seeds 0-5, three of them on a wrong place; with the search at frames 18-28 (one at 94), none wrong. On
  # the checkpoints of 2026-12-24, with the search and sigma_m 2: frames 32-56, none wrong; with the ring
  # descriptors' fix frames 14-54, none wrong (benchmarks/results/pipeline_demo.md, its latest record;
  # held-out flights: pipeline_demo_heldout.md)
  search: {enabled: true}
