"""Benchmark: training throughput (images/s) of the U-Net (VGG16) and SegFormer-B0 at 256 and 512 px, and
inference frames/s, PyTorch eager against onnxruntime, measured in the same run on the same threads.

Writes benchmarks/results/seg_throughput.md (command at the top)::

    python benchmarks/seg_throughput.py --threads 1
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import describe  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from localize.formats import atomic_write_text  # noqa: E402
from seg.config import load_seg_config  # noqa: E402
from seg.export import export_onnx, onnx_session  # noqa: E402
from seg.lightning_module import SegLightning, adamw  # noqa: E402
from seg.models import FactoredSegformerHead, build_model, fuse_for_inference  # noqa: E402
from seg.training import cpu_has_fast_bf16  # noqa: E402

CONFIGS = {"unet_vgg16": "configs/seg/unet_vgg16_sat4-512.yaml", "segformer_b0": "configs/seg/segformer_b0_uav7-512.yaml"}
# the demo's segmenter (make demo trains it): 256 px frames seen at 64 px, loss on the 64 px grid, batch 8
DEMO = ("segformer_b0 demo", "configs/seg/segformer_b0_dubai-uav7-256_demo.yaml", 256, 8)


def original_head(head: FactoredSegformerHead):
    """The Hugging Face decode head with the factored head's weights (the baseline it replaced)."""
    from transformers.models.segformer.modeling_segformer import SegformerDecodeHead

    orig = SegformerDecodeHead(head.config).to(head.linear_fuse.weight.device)
    orig.load_state_dict(head.state_dict())
    return orig


def timed(fn, n: int, warmup: int = 1) -> float:
    """Median seconds of ``n`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def bench(name: str, size: int, batch: int, steps: int, frames: int, device: torch.device, threads: int,
          config: str | None = None) -> dict:
    cfg = load_seg_config(config or CONFIGS[name])
    torch.manual_seed(0)
    model = build_model(cfg.model, cfg.classes).to(device)
    module = SegLightning(model, cfg, 1).to(device)
    opt = adamw(model.parameters(), lr=1e-4)  # what `swapf train` uses (fused kernel)
    x = torch.rand(batch, 3, size, size, device=device) * 255
    y = torch.randint(0, len(cfg.classes), (batch, size, size), device=device)
    model.train()

    def step(mixed: bool):
        # the mixed precision `swapf train` picks by default: fp16 on CUDA, bf16 on CPUs with native bf16
        dtype = torch.float16 if device.type == "cuda" else torch.bfloat16
        with torch.autocast(device.type, dtype=dtype, enabled=mixed):
            loss = module.train_loss(x, y)  # on the config's loss.stride grid, as in training
        opt.zero_grad()
        loss.backward()
        opt.step()
        if device.type == "cuda":
            torch.cuda.synchronize()

    train_ips = batch / timed(lambda: step(False), steps)
    mixed = device.type == "cuda" or cpu_has_fast_bf16()
    mixed_ips = batch / timed(lambda: step(True), steps) if mixed else float("nan")
    frame = np.random.default_rng(0).integers(0, 256, (1, size, size, 3)).astype(np.uint8)
    layout = {}
    # baselines in this run (fp32): the per-parameter AdamW loop (torch's CPU default), and for SegFormer
    # also the Hugging Face decode head the factored one replaced (with that loop: the previous trainer)
    fused_opt = opt
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, foreach=False)
    layout["train_ips_loop_adamw"] = batch / timed(lambda: step(False), steps)
    head = getattr(getattr(model.core, "net", None), "decode_head", None)
    if isinstance(head, FactoredSegformerHead):
        model.core.net.decode_head = original_head(head).train()
        # a fresh loop AdamW over the model as it now is, the Hugging Face head's parameters included
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4, foreach=False)
        layout["train_ips_before"] = batch / timed(lambda: step(False), steps)
        model.eval()
        layout["torch_fps_original_head"] = 1.0 / timed(lambda: model.predict(frame), frames)
        model.core.net.decode_head = head
        model.train()
    opt = fused_opt
    if hasattr(model.core, "channels_last"):  # the U-Net's channels-last input against contiguous input
        model.core.channels_last = False
        layout["train_ips_contiguous"] = batch / timed(lambda: step(False), steps)
        model.eval()
        layout["torch_fps_contiguous"] = 1.0 / timed(lambda: model.predict(frame), frames)
        model.core.channels_last = True
    model.eval()
    torch_fps = 1.0 / timed(lambda: model.predict(frame), frames)
    prepared = fuse_for_inference(model)  # what the torch backend runs (a SegFormer: fused head, channels-last)
    torch_fps_prepared = torch_fps if prepared is model else 1.0 / timed(lambda: prepared.predict(frame), frames)
    with tempfile.TemporaryDirectory() as d:
        path = export_onnx(model.cpu(), Path(d) / "m.onnx", size, size)
        sess = onnx_session(path, threads=threads)
        # the uint8 frame's conversion to the graph's float NCHW input timed too, as predict's is
        ort_fps = 1.0 / timed(lambda: sess.run(["labels"], {"images": frame.transpose(0, 3, 1, 2).astype(np.float32)})[0],
                              frames)  # argmax in the graph
    if device.type != "cpu":
        model.to(device)
    return {"model": name, "size": size, "batch": batch, "train_ips": train_ips, "mixed_ips": mixed_ips,
            "torch_fps": torch_fps, "torch_fps_prepared": torch_fps_prepared, "ort_fps": ort_fps, **layout}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    p.add_argument("--batch", type=int, default=2)
    p.add_argument("--steps", type=int, default=2, help="timed training steps per case (median)")
    p.add_argument("--frames", type=int, default=3, help="timed inference frames per case (median)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--no-demo", action="store_true", help="skip the demo segmenter's case (256 px at scale 0.25, batch 8)")
    p.add_argument("--demo-steps", type=int, default=10, help="timed training steps of the demo case (median; its steps are short)")
    p.add_argument("--out", default="benchmarks/results/seg_throughput.md")
    a = p.parse_args()
    os.chdir(ROOT)
    torch.set_num_threads(a.threads)
    device = torch.device(a.device)
    rows = []
    for name in CONFIGS:
        for size in a.sizes:
            r = bench(name, size, a.batch, a.steps, a.frames, device, a.threads)
            print(r, flush=True)
            rows.append(r)
    if not a.no_demo:
        r = bench(DEMO[0], DEMO[2], DEMO[3], a.demo_steps, a.frames, device, a.threads, config=DEMO[1])
        print(r, flush=True)
        rows.append(r)
    command = f".venv/bin/python benchmarks/{Path(__file__).name} " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    mixed_name = "fp16 autocast on CUDA" if device.type == "cuda" else "bf16 autocast on CPU"
    lines = [
        "# seg_throughput: training images/s and inference frames/s (PyTorch eager vs onnxruntime)",
        "",
        f"Command: `{command}`",
        "",
        f"Device: {a.device} ({describe()}, shared with other jobs); "
        f"torch {torch.__version__}, {a.threads} torch / onnxruntime thread(s). Training: batch {a.batch} (the demo row: 8), AdamW, the config's loss, "
        f"median of {a.steps} steps ({a.demo_steps} for the demo row), in fp32 and in the mixed precision `swapf train` uses by default ({mixed_name}; "
        f"n/a when this CPU has no native bf16). Inference (fp32): batch 1 uint8 frame -> labels, "
        f"median of {a.frames} frames; PyTorch on the model as trained and as `seg.models.fuse_for_inference` prepares "
        "it (what the torch backend runs; the same model for the U-Net); onnxruntime on the exported graph (made from "
        "the prepared model; normalization, padding and resize inside).",
        "",
        "| model | px | train img/s fp32 | train img/s mixed | mixed / fp32 | PyTorch FPS | PyTorch FPS prepared "
        "| onnxruntime FPS | onnxruntime / PyTorch | onnxruntime / prepared |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        mixed = "n/a | n/a" if np.isnan(r["mixed_ips"]) else f"{r['mixed_ips']:.2f} | {r['mixed_ips'] / r['train_ips']:.2f}x"
        lines.append(f"| {r['model']} | {r['size']} | {r['train_ips']:.2f} | {mixed} "
                     f"| {r['torch_fps']:.2f} | {r['torch_fps_prepared']:.2f} | {r['ort_fps']:.2f} "
                     f"| {r['ort_fps'] / r['torch_fps']:.2f}x | {r['ort_fps'] / r['torch_fps_prepared']:.2f}x |")
    lay = [r for r in rows if "train_ips_contiguous" in r]
    if lay:
        lines += ["", "The U-Net feeds its convolutions channels-last input (`seg.models._UnetCore`); the same model with "
                  "contiguous input, timed in this run (fp32):", "",
                  "| model | px | train img/s contiguous | train img/s channels-last | ratio | PyTorch FPS contiguous | "
                  "PyTorch FPS channels-last | ratio |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for r in lay:
            lines.append(f"| {r['model']} | {r['size']} | {r['train_ips_contiguous']:.2f} | {r['train_ips']:.2f} | "
                         f"{r['train_ips'] / r['train_ips_contiguous']:.2f}x | {r['torch_fps_contiguous']:.2f} | "
                         f"{r['torch_fps']:.2f} | {r['torch_fps'] / r['torch_fps_contiguous']:.2f}x |")
    lines += ["", "Training-step baselines timed in this run (fp32, img/s): `swapf train` uses AdamW's fused kernel "
              "(`seg.lightning_module.adamw`) against the per-parameter loop (torch's CPU default, which the trainer used "
              "before), and SegFormer's factored decode head (`seg.models.FactoredSegformerHead`: the same function) "
              "against the Hugging Face head; 'before' = Hugging Face head + loop AdamW.", "",
              "| model | px | batch | now | loop AdamW | now / loop | before | now / before | PyTorch FPS, HF head | PyTorch FPS, factored |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        before = (f"{r['train_ips_before']:.2f} | {r['train_ips'] / r['train_ips_before']:.2f}x"
                  if "train_ips_before" in r else "- | -")
        fps = f"{r['torch_fps_original_head']:.2f} | {r['torch_fps']:.2f}" if "torch_fps_original_head" in r else "- | -"
        lines.append(f"| {r['model']} | {r['size']} | {r['batch']} | {r['train_ips']:.2f} | {r['train_ips_loop_adamw']:.2f} | "
                     f"{r['train_ips'] / r['train_ips_loop_adamw']:.2f}x | {before} | {fps} |")
    atomic_write_text(a.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
