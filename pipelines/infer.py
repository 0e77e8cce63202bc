"""Batched inference backends over a seg checkpoint: PyTorch eager or onnxruntime.

Both take ``(B, H, W, 3) uint8`` RGB and return logits ``(B, C, H, W) float32`` or labels
``(B, H, W) uint8``; normalization, padding to 32 and the single logits resize are those of the
checkpoint (inside :class:`seg.SegModel`, and inside the exported ONNX graph). Both run the model as
:func:`seg.models.fuse_for_inference` prepares it. The ONNX backend exports the checkpoint once per
input size into ``<checkpoint>/onnx/model_<W>x<H>.v<N>.onnx`` (N: :data:`seg.export.GRAPH_VERSION`),
redone when the weights file is another than the export's (its size, time or content differs) or the
model code changed, and checks it against PyTorch on export, on the providers it will run on.

Devices: ``auto`` is CUDA when present (torch) / the CUDA execution provider when onnxruntime has it.
"""

from __future__ import annotations

import hmac
import json
import os
import tempfile
import time
import warnings
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from localize.formats import FormatError, atomic_write_bytes, atomic_write_text

#: the code that builds a checkpoint's model (its config parsed by localize.schema) and exports it
MODEL_CODE = ("seg", "localize.schema")

BACKENDS = ("torch", "onnx")

#: a leftover export temp file older than this (seconds) is a killed export's, not one being written now
STALE_EXPORT_S = 3600.0


def check_classes(checkpoint: str | Path, classes: Sequence[str], expected: Optional[Sequence[str]], what: str) -> None:
    """Raise ValueError when a checkpoint's classes differ from what the config expects."""
    if expected is not None and list(classes) != list(expected):
        raise ValueError(f"{Path(checkpoint) / 'classes.json'}: checkpoint classes {list(classes)} do not match "
                         f"{what} {list(expected)} (same names in the same order expected)")


#: on CPU, both backends run at most this many network input pixels at a time (frames x H x W x
#: input_scale^2), and at least one frame; a bigger batch is split into such runs. Per frame,
#: big runs are slower on CPU, whose caches they overflow. Full-resolution SegFormer-B0 at 512 px in
#: onnxruntime: 80-85 ms a frame one at a time, 86-101 ms four at a time; in PyTorch eager 86-90 ms
#: against 114-121. The demo's quarter-scale model runs best four frames at a time (PyTorch: 10.3 ms a
#: frame, 15 ms alone, 14 ms sixteen at a time). One 512 px frame, or four of the demo's, per run.
#: CUDA batches are not split.
CPU_RUN_PIXELS = 2**16


def frames_per_run(height: int, width: int, input_scale: float, device: str) -> int:
    """How many ``height x width`` frames one inference run takes (see :data:`CPU_RUN_PIXELS`)."""
    if device != "cpu":
        return 1 << 30
    net_pixels = max(1, round(height * input_scale) * round(width * input_scale))
    return max(1, CPU_RUN_PIXELS // net_pixels)


def _in_runs(fn, images: np.ndarray, step: int) -> np.ndarray:
    """``fn`` over ``images`` (B, ...) in runs of ``step`` frames, outputs concatenated."""
    parts = [fn(images[i:i + step]) for i in range(0, images.shape[0], step)]
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _stamp_key() -> bytes:
    """This user's secret for the exports' stamps (32 random bytes, made on first use, readable by this user
    only), in ``$XDG_CACHE_HOME/swapf/`` (default ``~/.cache``) or a private temp folder."""
    import secrets

    from localize import _private_temp_dir, _user_cache_home, _writable

    home = _user_cache_home()
    folder = os.path.join(home, "swapf") if _writable(os.path.join(home, "swapf")) else _private_temp_dir("swapf-keys")
    path = os.path.join(folder, "onnx-stamp.key")
    try:
        with open(path, "rb") as fh:
            key = fh.read()
        if len(key) >= 32:
            return key
    except FileNotFoundError:
        pass
    os.makedirs(folder, mode=0o700, exist_ok=True)
    key = secrets.token_bytes(32)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".onnx-stamp.key.")  # 0600
    with os.fdopen(fd, "wb") as fh:
        fh.write(key)
        fh.flush()
        os.fsync(fh.fileno())  # whole on disk before it is linked in: a crash must not leave an empty key
    try:
        os.link(tmp, path)  # a key another process made first is kept (and read back)
    except FileExistsError:
        pass
    except OSError:  # a file system without hard links
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)
    with open(path, "rb") as fh:
        got = fh.read()
    if len(got) < 32:  # a short key (damaged) is never used: anyone could compute its MACs
        atomic_write_bytes(path, key)
        os.chmod(path, 0o600)
        return key
    return got


def _stamp_mac(want: dict, graph: Path) -> str:
    """An HMAC, under this user's key, of a stamp's fields and the graph file's own hash: a checkpoint folder
    received from someone else may hold a graph and a stamp they wrote (any graph, its stamp computed from the
    weights' public fingerprint): such a graph is exported again here, not run."""
    import hashlib
    import hmac

    h = hashlib.sha256()
    with open(graph, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    msg = json.dumps(want, sort_keys=True).encode("utf-8") + b"\0" + h.hexdigest().encode()
    return hmac.new(_stamp_key(), msg, hashlib.sha256).hexdigest()


def onnx_cache_dir(checkpoint: Path, env=os.environ) -> Path:
    """Where the ONNX exports of ``checkpoint`` are cached: its ``onnx/`` folder, or, when the checkpoint folder
    cannot be written (a read-only mount, another user's models), ``$XDG_CACHE_HOME/swapf/onnx/<key>`` (default
    ``~/.cache``), the key a hash of the checkpoint's resolved path. The exports' stamps name the weights they
    were made from, so a cache shared by several checkpoints of one path is still checked."""
    import hashlib

    from localize import _user_cache_home, _writable

    own = checkpoint / "onnx"
    if _writable(str(own)):
        return own
    home = _user_cache_home(env)
    key = hashlib.sha256(str(checkpoint.resolve()).encode("utf-8", "surrogateescape")).hexdigest()[:16]
    return Path(home) / "swapf" / "onnx" / f"{checkpoint.name}-{key}"


class NoCuda(ValueError):
    """CUDA asked for where the backend has none (:func:`make_backend` names the setting)."""


class TorchBackend:
    """PyTorch eager inference, fp16 autocast on CUDA, on the checkpoint's model as
    :func:`seg.models.fuse_for_inference` prepares it for inference (a SegFormer's decode head fused,
    its activations channels-last: the same logits up to float rounding (so where two classes' logits tie
    exactly, e.g. a duplicated class, the first maximum may differ from onnxruntime's), faster on CPU;
    ``benchmarks/results/pipeline_segment_video.md`` times both). On CPU a batch runs in pieces of
    :func:`frames_per_run` frames."""

    name = "torch"

    def __init__(self, checkpoint: str | Path, device: str = "auto", threads: Optional[int] = None):
        import torch

        from seg import load_model
        from seg.models import fuse_for_inference

        if threads:
            torch.set_num_threads(int(threads))
        if device == "cuda" and not torch.cuda.is_available():
            raise NoCuda("PyTorch sees no CUDA device here (use auto or cpu)")
        self.checkpoint = Path(checkpoint)
        self.model = fuse_for_inference(load_model(self.checkpoint, None if device == "auto" else device))
        self.classes = tuple(self.model.classes)
        self.device = str(self.model.device)

    def _step(self, images: np.ndarray) -> int:
        return frames_per_run(images.shape[1], images.shape[2], self.model.input_scale, self.model.device.type)

    def logits(self, images: np.ndarray) -> np.ndarray:
        arr = np.asarray(images)
        run = lambda x: self.model.predict_logits(x).float().cpu().numpy()  # noqa: E731
        return _in_runs(run, arr, self._step(arr)) if arr.ndim == 4 else run(arr)  # else: one frame, or its error

    def predict(self, images: np.ndarray) -> np.ndarray:
        arr = np.asarray(images)
        return _in_runs(self.model.predict, arr, self._step(arr)) if arr.ndim == 4 else self.model.predict(arr)


class OnnxBackend:
    """onnxruntime inference on graphs exported from the checkpoint, one per input size."""

    name = "onnx"

    def __init__(self, checkpoint: str | Path, device: str = "auto", threads: Optional[int] = None,
                 cache_dir: Optional[str | Path] = None, device_option: str = "--device"):
        from seg.checkpoint import WEIGHTS, checkpoint_header

        self.checkpoint = Path(checkpoint)
        # classes.json against config.yaml and the weights' own metadata, as loading the model checks: a cached
        # graph is used without loading the weights, and an edited classes.json relabelled its output silently
        self.classes = tuple(checkpoint_header(self.checkpoint, self.checkpoint / WEIGHTS)[1])
        self.cache = Path(cache_dir) if cache_dir else onnx_cache_dir(self.checkpoint)
        self.threads = threads
        self.want, self.device_option = device, device_option
        self._sessions: dict[tuple[int, int], object] = {}
        #: seconds spent exporting graphs and starting their sessions (once per input size), which a throughput
        #: figure leaves out
        self.setup_seconds = 0.0
        self._run_frames: dict[tuple[int, int], int] = {}  # frames per onnxruntime run, per input size
        self._torch = None
        self._torch_weights = None  # the weights file's fingerprint when self._torch was loaded
        import onnxruntime as ort

        avail = ort.get_available_providers()
        if device == "cpu":
            self.providers = ["CPUExecutionProvider"]
        elif device in ("cuda", "auto") and "CUDAExecutionProvider" in avail:
            self.providers = ["CUDAExecutionProvider", "CPUExecutionProvider"]
        elif device == "cuda":
            raise NoCuda("onnxruntime has no CUDAExecutionProvider here (install onnxruntime-gpu, or use auto or cpu)")
        else:
            self.providers = ["CPUExecutionProvider"]
            if device == "auto" and _torch_sees_cuda():  # 'auto' would quietly run a GPU machine's onnx on CPU
                warnings.warn("backend onnx, device auto: PyTorch sees a CUDA device but onnxruntime has no "
                              "CUDAExecutionProvider (the CPU-only 'onnxruntime' wheel is installed), so onnx runs on "
                              "the CPU; replace it with 'onnxruntime-gpu', or use the torch backend", stacklevel=3)
        self.device = "cuda" if self.providers[0].startswith("CUDA") else "cpu"

    def _model_file(self, h: int, w: int) -> Path:
        from seg.export import GRAPH_VERSION

        from pipelines.stages import content_hash, fingerprint, source_hash

        path = self.cache / f"model_{w}x{h}.v{GRAPH_VERSION}.onnx"
        stamp = path.with_suffix(".weights.json")  # which weights and config the graph was exported from
        weights = self.checkpoint / "model.safetensors"
        if not weights.is_file():
            raise FileNotFoundError(f"{weights}: weights missing (expected model.safetensors in the checkpoint folder)")
        # size, mtime and the content's hash (always: a weights file swapped for another of the same size with its
        # date kept, by cp -p or rsync -t, must not reuse the other's graph)
        want = {"weights": fingerprint(weights)[1:3] + [content_hash(weights)]}
        config = self.checkpoint / "config.yaml"  # the input scale and padding come from there
        if config.is_file():
            want["config"] = fingerprint(config)[1:]
        # and the code that builds the model and exports it: an edited seg/ module must not reuse the
        # graph the old code exported (the stages' stamps redo the stage; this redoes the export)
        want["code"] = source_hash(*MODEL_CODE)
        if path.is_file() and stamp.is_file():
            try:
                got = json.loads(stamp.read_text(encoding="utf-8"))
                if isinstance(got, dict) and {k: v for k, v in got.items() if k != "mac"} == want \
                        and hmac.compare_digest(_stamp_mac(want, path), str(got.get("mac", ""))):
                    return path
            except (json.JSONDecodeError, UnicodeDecodeError):  # damaged: export again
                pass
        from seg import load_model
        from seg.export import check_onnx, export_onnx

        if self._torch is None or self._torch_weights != want["weights"]:  # the weights the graph is made from
            self._torch = load_model(self.checkpoint, "cpu")
            self._torch_weights = want["weights"]
        for stale in self.cache.glob(f".model_{w}x{h}.v*.onnx.*.tmp"):
            # an export of this size killed mid-write; not one another process is writing now
            try:
                if time.time() - stale.stat().st_mtime > STALE_EXPORT_S:
                    stale.unlink(missing_ok=True)
            except FileNotFoundError:
                pass
        # the stamp goes first: a graph replaced and then killed before its new stamp must not pass
        # for the old weights' graph (weights A, export B killed, weights A again)
        stamp.unlink(missing_ok=True)
        export_onnx(self._torch, path, h, w)
        check_onnx(self._torch, path, h, w, batch=1, providers=self.providers)
        atomic_write_text(stamp, json.dumps({**want, "mac": _stamp_mac(want, path)}) + "\n")
        for old in self.cache.glob(f"model_{w}x{h}.v*.onnx"):  # exports of an older graph version (this size only)
            if old != path:
                old.unlink()
                old.with_suffix(".weights.json").unlink(missing_ok=True)
        return path

    def session(self, h: int, w: int):
        key = (h, w)
        if key not in self._sessions:
            t0 = time.perf_counter()
            import onnxruntime as ort

            opts = ort.SessionOptions()
            if self.threads:
                opts.intra_op_num_threads = int(self.threads)
                opts.inter_op_num_threads = 1
            opts.log_severity_level = 3
            sess = ort.InferenceSession(str(self._model_file(h, w)), sess_options=opts, providers=self.providers)
            self._check_provider(sess)
            meta = sess.get_modelmeta().custom_metadata_map
            graph_classes = meta.get("classes")
            if graph_classes is not None and json.loads(graph_classes) != list(self.classes):
                raise ValueError(f"{self._model_file(h, w)}: the exported graph's classes {json.loads(graph_classes)} "
                                 f"differ from the checkpoint's {list(self.classes)}; delete {self.cache} to export again")
            scale = float(meta.get("input_scale", "1"))
            self._run_frames[key] = frames_per_run(h, w, scale, self.device)
            self._sessions[key] = sess
            self.setup_seconds += time.perf_counter() - t0
        return self._sessions[key]

    def _check_provider(self, sess) -> None:
        """onnxruntime-gpu falls back to the CPU, with only a log line, when its CUDA provider cannot start
        (CUDA or cuDNN libraries missing or mismatched): device cuda is then an error; auto warns and
        goes on as cpu (batch sizes and reports follow)."""
        if not self.providers[0].startswith("CUDA") or sess.get_providers()[0].startswith("CUDA"):
            return
        if self.want == "cuda":
            raise NoCuda(f"{self.device_option} cuda: onnxruntime could not start its CUDAExecutionProvider (the CUDA "
                         "or cuDNN libraries onnxruntime-gpu needs are missing or of another version); use auto or cpu")
        warnings.warn("backend onnx, device auto: onnxruntime could not start its CUDAExecutionProvider (CUDA or "
                      "cuDNN libraries missing or of another version), so onnx runs on the CPU", stacklevel=4)
        self.providers, self.device = ["CPUExecutionProvider"], "cpu"

    def _run(self, images: np.ndarray, output: str) -> np.ndarray:
        from seg.models import image_batch

        arr = image_batch(images)
        sess = self.session(arr.shape[1], arr.shape[2])

        def run(x: np.ndarray) -> np.ndarray:
            return sess.run([output], {"images": np.ascontiguousarray(x.transpose(0, 3, 1, 2), dtype=np.float32)})[0]

        return _in_runs(run, arr, self._run_frames[arr.shape[1:3]])

    def logits(self, images: np.ndarray) -> np.ndarray:
        return self._run(images, "logits")

    def predict(self, images: np.ndarray) -> np.ndarray:
        """Labels from the graph's own argmax output: the logits stay inside onnxruntime."""
        single = np.asarray(images).ndim == 3
        lab = self._run(images, "labels")
        return lab[0] if single else lab


def setting_names(section: Optional[str]) -> tuple[str, str]:
    """How errors name the checkpoint and device settings: a config ``section``'s keys, else the options."""
    return (f"{section}.checkpoint", f"{section}.device") if section else ("--checkpoint", "--device")


def _torch_sees_cuda() -> bool:
    try:
        import torch
    except ImportError:
        return False
    return bool(torch.cuda.is_available())


def make_backend(checkpoint: str | Path, backend: str = "torch", device: str = "auto", threads: Optional[int] = None,
                 expected_classes: Optional[Sequence[str]] = None, what: str = "the expected classes",
                 option: str = "--checkpoint", device_option: str = "--device"):
    """A :class:`TorchBackend` or :class:`OnnxBackend` for ``checkpoint`` (its folder, or its
    ``model.safetensors``); checks its classes. ``option`` / ``device_option``: how errors name the
    checkpoint and device settings (``swapf run``: its config keys)."""
    from seg.checkpoint import checkpoint_dir

    ck = checkpoint_dir(checkpoint, option)
    if backend not in BACKENDS:
        raise ValueError(f"backend {backend!r}, expected one of {list(BACKENDS)}")
    if device not in ("auto", "cpu", "cuda"):
        raise ValueError(f"{device_option} {device!r}, expected auto, cpu or cuda")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    try:
        b = (TorchBackend(ck, device, threads) if backend == "torch"
             else OnnxBackend(ck, device, threads, device_option=device_option))
    except NoCuda as e:
        raise ValueError(f"{device_option} cuda: {e}") from None
    check_classes(ck, b.classes, expected_classes, what)
    return b


__all__ = ["BACKENDS", "NoCuda", "OnnxBackend", "TorchBackend", "check_classes", "make_backend", "setting_names",
           "FormatError"]
