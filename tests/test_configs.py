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
