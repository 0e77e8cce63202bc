"""The end-to-end pipeline's config (``configs/pipeline/NAME.yaml``), a typed schema.

Loaded with :func:`load_pipeline_config`, which rejects unknown keys and checks types and the
cross-field rules in ``validate`` (one map source, classes consistent between the segmenter and the
localizer). Relative paths are relative to the current working directory (the project root for the shipped configs). The
``localize`` section is the localizer's own :class:`~localize.swapf.config.LocalizeConfig` (partial
sections keep its defaults), so the UAV-to-map class mapping lives there.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Literal, Optional

from localize.schema import ConfigError, load_config
from localize.swapf.config import LocalizeConfig
from localize.taxonomy import SAT_CLASSES, UAV_CLASSES


@dataclass
class InputsConfig:
    """The flight and the map. Give ``map`` (a ready semantic map) or ``satellite`` (an image to segment)."""

    video: str  # the flight's RGB video (any format OpenCV reads)
    telemetry: str  # telemetry.csv (frame,t,vx,vy,yaw_rate[,alt][,yaw]), a row per video frame
    camera: str  # camera.yaml (width, height of the label frames, hfov_deg)
    gt: Optional[str] = None  # gt.csv: metrics.json, error.png, the truth in the plots and GeoJSON
    map: Optional[str] = None  # a semantic map (PNG + sidecar, or GeoTIFF) ...
    satellite: Optional[str] = None  # ... or a satellite image to segment (PNG, JPEG, GeoTIFF)
    #: metres per pixel of ``satellite`` (default: a GeoTIFF's own, else 1.0)
    satellite_mpp: Optional[float] = None
    #: optional true label frames of the video (synthetic flights): the report adds per-class IoU
    gt_labels: Optional[str] = None
    #: optional true semantic map on the satellite image's pixel grid (e.g. an annotated mask): with
    #: ``satellite``, the report adds the segmented map's pixel accuracy and per-class IoU against it
    gt_map: Optional[str] = None

    def validate(self) -> None:
        if self.satellite_mpp is not None and not self.satellite_mpp > 0:
            raise ConfigError(f"satellite_mpp: {self.satellite_mpp}, expected a positive number of metres per pixel "
                              "or null (a GeoTIFF's own, else 1.0)")


@dataclass
class SegmentConfig:
    """UAV video segmentation (``swapf segment-video``)."""

    checkpoint: str  # the UAV segmenter's checkpoint folder (or its model.safetensors)
    #: the classes the checkpoint must predict, in order (checked against its classes.json)
    classes: list[str] = field(default_factory=lambda: list(UAV_CLASSES))
    backend: Literal["torch", "onnx"] = "onnx"  # onnxruntime, or PyTorch eager
    device: Literal["auto", "cpu", "cuda"] = "auto"  # auto: CUDA when present
    batch: int = 4  # frames per inference batch
    #: [width, height] of the label frames; null = the camera's (camera.yaml describes the labels)
    size: Optional[list[int]] = None
    stride: int = 1  # segment every stride-th frame (the others are predict-only steps)
    threads: Optional[int] = None  # CPU threads of the engine; null: the library's default
    previews: bool = False  # also colour label PNGs (OUT/labels/preview/)
    overlay: bool = False  # also the video with its labels blended in (overlay.mp4)
    #: the localizer weighs each map class by how often this checkpoint's predictions of it are right
    #: on its validation set (its confusion.csv; ``localize.observation.confusion``), unless the
    #: ``localize.observation`` section sets a reliability of its own
    class_reliability: bool = True

    def validate(self) -> None:
        if self.batch < 1 or self.stride < 1:
            raise ConfigError(f"batch/stride: {self.batch}/{self.stride}, expected positive integers")
        if self.threads is not None and self.threads < 1:
            raise ConfigError(f"threads: {self.threads}, expected a positive integer or null (the library's default)")
        if self.size is not None and (len(self.size) != 2 or min(self.size) < 1):
            raise ConfigError(f"size: {self.size}, expected [width, height] in pixels (e.g. segment.size=[512,512]) or null")


@dataclass
class MapSegmentConfig:
    """Satellite image segmentation (``swapf segment-map``), used when ``inputs.satellite`` is given."""

    checkpoint: Optional[str] = None  # the satellite segmenter's checkpoint (required with inputs.satellite)
    classes: list[str] = field(default_factory=lambda: list(SAT_CLASSES))  # checked against its classes.json
    crop: int = 512  # sliding-window size (px)
    stride: Optional[int] = None  # step between windows; null: 3/4 of crop (384 for 512), as swapf segment-map
    batch: int = 2  # windows per inference batch
    backend: Literal["torch", "onnx"] = "onnx"  # as segment.backend
    device: Literal["auto", "cpu", "cuda"] = "auto"  # as segment.device
    threads: Optional[int] = None  # as segment.threads

    def validate(self) -> None:
        if self.crop < 1 or self.batch < 1:
            raise ConfigError(f"crop/batch: {self.crop}/{self.batch}, expected positive integers")
        if self.stride is not None and not 1 <= self.stride <= self.crop:
            raise ConfigError(f"stride: {self.stride}, expected 1 <= stride <= crop ({self.crop}), or null (3/4 of crop)")
        if self.threads is not None and self.threads < 1:
            raise ConfigError(f"threads: {self.threads}, expected a positive integer or null (the library's default)")

    @property
    def window_stride(self) -> int:
        """The step between windows: ``stride``, or 3/4 of ``crop``."""
        return self.stride if self.stride is not None else max(1, self.crop * 3 // 4)


@dataclass
class PipelineConfig:
    """One end-to-end run: writes ``out_dir`` (labels/, map/, poses, plots, report.md)."""

    name: str  # the run's name (in the report and plot titles)
    out_dir: str  # the folder the run writes (its stages' outputs, report.md); rerunning skips what is up to date
    inputs: InputsConfig
    segment: SegmentConfig
    map_segment: MapSegmentConfig = field(default_factory=MapSegmentConfig)
    localize: LocalizeConfig = field(default_factory=LocalizeConfig)
    seed: int = 0  # the localizer's seed: the same seed, the same trajectory
    plots: bool = True  # trajectory.png, error.png and the report's figures
    #: also localize on ``inputs.gt_labels`` (the true label frames, synthetic flights) into
    #: ``OUT/reference_true_labels/``: what a perfect segmenter would give, shown beside the real run
    reference_true_labels: bool = False

    def validate(self) -> None:
        i = self.inputs
        if not str(self.out_dir).strip():  # Path("") is the current folder: the outputs would land among the inputs
            raise ConfigError("out_dir: got '', expected the folder the run writes (e.g. runs/NAME)")
        if not 0 <= self.seed < 2**32:
            raise ConfigError(f"seed: got {self.seed}, expected an integer in [0, 2^32)")
        if self.reference_true_labels and i.gt_labels is None:
            raise ConfigError("reference_true_labels: true needs inputs.gt_labels (the true label frames), which is missing")
        if (i.map is None) == (i.satellite is None):
            raise ConfigError("inputs: give exactly one of 'map' (a semantic map) or 'satellite' (an image to segment)")
        if i.gt_map is not None and i.satellite is None:
            raise ConfigError("inputs.gt_map: given without inputs.satellite, expected it only beside a satellite image "
                              "to segment (it scores the segmented map)")
        if i.satellite_mpp is not None and i.satellite is None:
            raise ConfigError("inputs.satellite_mpp: given without inputs.satellite, expected it only beside a satellite "
                              "image to segment (a ready map's scale is its sidecar's meters_per_pixel)")
        if i.satellite is not None and self.map_segment.checkpoint is None:
            raise ConfigError("map_segment.checkpoint: missing, expected the satellite model's checkpoint folder "
                              "(inputs.satellite is given)")
        if list(self.localize.uav_classes) != list(self.segment.classes):
            raise ConfigError(f"localize.uav_classes: {self.localize.uav_classes}, expected the segmenter's classes "
                              f"segment.classes {self.segment.classes} (the label frames hold those ids)")
        missing = [c for c in self.segment.classes if c not in self.localize.mapping]
        if missing:
            raise ConfigError(f"localize.mapping: no entry for class(es) {missing}, expected one per segment.classes "
                              "(a map class name or null to drop)")


def load_pipeline_config(path: Optional[str] = None, overrides: Iterable[str] = ()) -> PipelineConfig:
    """Load and validate a pipeline config; errors name the file and key."""
    return load_config(PipelineConfig, path, overrides)
