"""The README's Python blocks run as written (a checkpoint the suite cannot train stands in for the demo's)."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
DEMO_CKPT = "checkpoints/segformer_b0_dubai-uav7-256_demo"


def test_readme_python_blocks_run(tmp_path, monkeypatch):
    from localize.taxonomy import UAV_CLASSES
    from pipelines.testing import tiny_checkpoint

    blocks = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
    assert len(blocks) >= 3, "the README's Python API section lost its examples"
    tiny = tiny_checkpoint(tmp_path / "ck", UAV_CLASSES, "segformer")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for k, code in enumerate(blocks):
        assert DEMO_CKPT in code or "seg.load_model" not in code
        exec(compile(code.replace(DEMO_CKPT, str(tiny)), f"README.md python block {k}", "exec"), namespace)
    assert namespace["ids"].shape == (2, 256, 256)
    assert abs(namespace["step"].estimate.mean[0] - 20.0) < 2.0 and abs(namespace["step"].estimate.mean[1] - 20.0) < 2.0
    assert set(namespace["summary"]["variants"]) == {"semantic", "geometric"}
