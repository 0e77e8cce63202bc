"""Every shipped localizer config validates and builds offline (the mmsegmentation idea)."""

from pathlib import Path

import numpy as np
import pytest

from localize.formats import Camera
from localize.schema import load_config
from localize.swapf.config import LocalizeConfig
from localize.swapf.localizer import Localizer
from scene import block_map

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs" / "localize").glob("*.yaml"))


def test_there_are_configs():
    assert len(CONFIGS) >= 4


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_config_builds(path):
    cfg = load_config(LocalizeConfig, path)
    loc = Localizer(block_map(200, 300, seed=0, n_blocks=50), Camera(64, 64, 60.0), cfg, np.random.default_rng(0))
    assert loc.pf.cfg.n_particles == cfg.filter.n_particles


def test_written_defaults_equal_builtin():
    """configs/localize/swapf.yaml documents the defaults: it must not drift from the code."""
    from localize.schema import to_dict

    written = load_config(LocalizeConfig, [p for p in CONFIGS if p.name == "swapf.yaml"][0])
    assert to_dict(written) == to_dict(LocalizeConfig())
