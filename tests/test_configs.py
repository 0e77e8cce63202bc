"""Every shipped localizer config validates and builds offline (the mmsegmentation idea)."""

from pathlib import Path

import numpy as np
import pytest

from localize.formats import Camera
from localize.schema import load_config
from localize.swapf.config import LocalizeConfig
from localize.swapf.localizer import Localizer
from scene import block_map, render

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs" / "localize").glob("*.yaml"))


def test_there_are_configs():
    assert len(CONFIGS) >= 4


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_config_builds(path):
    """Each shipped config builds a localizer that starts from a frame: N particles on the map, in the
    config's altitude range, with finite weights."""
    cfg = load_config(LocalizeConfig, path)
    smap = block_map(200, 300, seed=0, n_blocks=50)
    cam = Camera(64, 64, 60.0)
    loc = Localizer(smap, cam, cfg, np.random.default_rng(0), has_alt=False)
    frame = render(smap, cam, (150.0, 100.0, 200.0, 0.5))
    loc.start(frame, None)
    p = loc.pf.particles
    assert p.states.shape == (cfg.filter.n_particles, 4) and np.isfinite(p.log_w).all()
    x, y, alt = p.states[:, 0], p.states[:, 1], p.states[:, 2]
    assert x.min() >= 0 and x.max() <= 300 and y.min() >= 0 and y.max() <= 200
    assert alt.min() >= cfg.motion.alt_min - 1e-6 and alt.max() <= cfg.motion.alt_max + 1e-6


def test_written_defaults_equal_builtin():
    """configs/localize/swapf.yaml documents the defaults: it must not drift from the code."""
    from localize.schema import to_dict

    written = load_config(LocalizeConfig, [p for p in CONFIGS if p.name == "swapf.yaml"][0])
    assert to_dict(written) == to_dict(LocalizeConfig())


def test_config_reference_is_current_and_lists_every_key():
    """docs/config_reference.md is what localize.config_doc writes from the schemas (rerun it after changing a
    config field or its comment), and it names every key of every schema."""
    pytest.importorskip("seg")  # the reference covers the seg and pipeline configs too
    import dataclasses

    from localize.auv.sim import AuvSimConfig
    from localize.config_doc import DOC, main, render
    from pipelines.config import PipelineConfig
    from seg.config import SegConfig

    assert DOC.read_text(encoding="utf-8") == render(), "docs/config_reference.md is stale: python -m localize.config_doc"
    assert main(["--check"]) == 0
    text = render()

    def keys(cls, prefix=""):
        import typing

        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if not f.init:  # not a key
                continue
            t = hints[f.name]
            if typing.get_origin(t) is list and dataclasses.is_dataclass(typing.get_args(t)[0]):
                yield prefix + f.name
                yield from keys(typing.get_args(t)[0], prefix + f.name + "[].")
            elif isinstance(t, type) and dataclasses.is_dataclass(t):
                yield from keys(t, prefix + f.name + ".")
            else:
                yield prefix + f.name

    for cls in (LocalizeConfig, AuvSimConfig, PipelineConfig, SegConfig):
        for k in keys(cls):
            if cls is PipelineConfig and k.startswith("localize."):
                continue  # documented once, in the localizer's section
            assert f"| `{k}` |" in text, k
    # a comment beside a field reaches the reference (one from each schema's source file)
    assert "| `filter.ess_threshold` | float | 0.5 | resample when ESS < ess_threshold * N |" in text
    assert "the UAV segmenter's checkpoint folder (or its model.safetensors)" in text


def test_config_reference_leaves_out_derived_fields():
    """AuvMotionConfig's altitude fields are init=False (the schema refuses them as keys): not listed."""
    pytest.importorskip("seg")
    from localize.config_doc import render

    auv = render().split("## AUV simulation")[1].split("## Pipeline")[0]
    assert "| `motion.alt_min` |" not in auv and "| `motion.sigma_v` |" in auv
