# The demo (`make demo` = `swapf demo`): a 256 x 256 px, 60 deg flight at 200 m over the real Dubai tile 8
# part 3 RGB image (rendered by pipelines.synth, seed in pipelines/demo.py), segmented by the demo
# SegFormer-B0 (trained on Dubai tiles 1-7 only, configs/pipeline/segformer_b0_dubai-uav7-256_demo.yaml),
# localized by SWA-PF on tile 8's semantic map (the dataset's own mask, water kept).
# `swapf demo` writes the flight under runs/demo/flight/ before running this config.
name: demo_dubai_tile8
out_dir: runs/demo/run
seed: 0
inputs:
  video: runs/demo/flight/video.mp4
  telemetry: runs/demo/flight/telemetry.csv
  camera: runs/demo/flight/camera.yaml
  gt: runs/demo/flight/gt.csv
  map: runs/demo/flight/map.png
  gt_labels: runs/demo/flight/labels
# also localize on the flight's true label frames (runs/demo/run/reference_true_labels/): what a perfect
# segmenter would give, printed beside the demo segmenter's result
reference_true_labels: true
segment:
  checkpoint: checkpoints/segformer_b0_dubai-uav7-256_demo
  backend: onnx
  batch: 4
  previews: false
  overlay: true
localize:
  # the tile 8 map keeps the dataset's water class (a lake): the segmenter predicts water, so use it
  # (what the default `water: auto` does on this map too; written out because the demo depends on it)
  mapping: {roof: building, wall: building, ground: ground, road: road, vegetation: vegetation, water: water,
            vehicle: road}
