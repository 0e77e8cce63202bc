"""Make-like stage bookkeeping: skip a stage whose inputs and config are those of its last run.

Each stage writes ``OUT/.stages/<name>.json`` when it finishes (atomically): a hash of its config
section and parameters (among them a hash of the source code that computes it, ``source_hash``: a
new swapf version, or an edited module, redoes the stages it changes), a fingerprint of each input (resolved path, size, modification time in ns and,
for files up to 8 MiB, a content hash; for a folder, of every file in it), its wall time and its
outputs. A stage is up to date when that stamp exists with the same hash and the same input
fingerprints, and every output exists. Comparing
for equality, not "older than the outputs", also catches an input replaced by an older file (``cp
-p``, ``rsync -a``, a checkpoint copied from another machine) or a path pointed at another file.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

from localize.formats import atomic_write_text


def params_hash(params) -> str:
    """Stable short hash of a JSON-able structure (the stage's config section and parameters)."""
    return hashlib.sha256(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:16]


#: files up to this size are fingerprinted by content too (telemetry, camera, sidecars, label frames):
#: an edit that keeps the size and the date is still seen; weights (.safetensors) always; videos by size
#: and date only
HASH_MAX_BYTES = 8 << 20


def content_hash(p: Path) -> str:
    """Short SHA-1 of a file's content, read in 1 MiB blocks (about 20 ms for 15 MB of weights)."""
    h = hashlib.sha1()
    with open(p, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=None)
def source_hash(*modules: str) -> str:
    """Short SHA-1 of the source files of the named modules and packages (a package: every ``.py``
    file under it), by relative path and content: a stage's outputs are a function of its code too.

    Computed once per process (the sources do not change under a running pipeline)."""
    h = hashlib.sha1()
    for name in modules:
        spec = importlib.util.find_spec(name)
        if spec is None:
            raise ModuleNotFoundError(f"source_hash: no module {name!r}")
        if spec.submodule_search_locations is not None:  # a package: every portion (namespace packages)
            roots = [Path(p) for p in spec.submodule_search_locations]
            pairs = [(r, f) for r in roots if r.is_dir() for f in sorted(r.rglob("*.py"))]
            readable = all(r.is_dir() for r in roots)
        else:
            origin = Path(spec.origin) if spec.origin else None
            readable = origin is not None and origin.is_file()
            pairs = [(origin.parent, origin)] if readable else []
        if not readable:  # built in, or inside a zip: the installed version stands for its code
            from importlib.metadata import PackageNotFoundError, version

            try:
                h.update(f"{name}@{version('swapf')}".encode())
            except PackageNotFoundError:
                h.update(f"{name}@unknown".encode())
        for root, f in pairs:
            h.update(f"{name}/{f.relative_to(root).as_posix()}".encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _file_print(p: Path) -> list:
    st = p.stat()
    out = [st.st_size, st.st_mtime_ns]
    # weights always by content too (as the onnx export cache does): a retrained model of the same
    # architecture has the same size, and cp -p / rsync -t / an archive keep a date
    if st.st_size <= HASH_MAX_BYTES or p.suffix == ".safetensors":
        out.append(content_hash(p))
    return out


def fingerprint(p: Path) -> list:
    """``[resolved path, size, mtime_ns(, content hash)]`` of a file (content hashed when small); for a
    folder, a hash of its files' names and fingerprints."""
    p = Path(p)
    if p.is_dir():
        entries = sorted([q.name] + _file_print(q) for q in p.iterdir() if q.is_file())
        return [str(p.resolve()), "dir", params_hash(entries)]
    return [str(p.resolve())] + _file_print(p)


def checkpoint_files(checkpoint) -> list[Path]:
    """The files of a checkpoint folder that shape its outputs: the weights, and the config (input scale,
    normalization, padding) and class list beside them when present."""
    ck = Path(checkpoint)
    return [ck / "model.safetensors"] + [ck / n for n in ("config.yaml", "classes.json") if (ck / n).is_file()]


@dataclass
class Stage:
    """A stage's name, input files (and folders), output files, and the parameters it depends on."""

    name: str
    inputs: Sequence[Path]
    outputs: Sequence[Path]
    params: object
    status: str = "pending"  # ran | skipped | pending | failed | not needed
    seconds: Optional[float] = None
    note: str = ""
    _t0: float = field(default=0.0, repr=False)
    _inputs_at_start: Optional[list] = field(default=None, repr=False)

    def stamp_path(self, out: Path) -> Path:
        return out / ".stages" / f"{self.name}.json"

    def input_fingerprints(self) -> Optional[list]:
        """The inputs' fingerprints, or None when one is missing."""
        ins = [Path(p) for p in self.inputs if p is not None]
        if not all(p.exists() for p in ins):
            return None
        return [fingerprint(p) for p in ins]

    def key(self) -> str:
        """A hash of the parameters and the input fingerprints: equal keys, equal outputs."""
        return params_hash([params_hash(self.params), self.input_fingerprints()])

    def up_to_date(self, out: Path) -> bool:
        sp = self.stamp_path(out)
        if not sp.is_file():
            return False
        try:
            stamp = json.loads(sp.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError):
            return False
        if not isinstance(stamp, dict):  # damaged: out of date
            return False
        if stamp.get("hash") != params_hash(self.params):
            return False
        if not all(Path(p).exists() for p in self.outputs):
            return False
        fps = self.input_fingerprints()
        if fps is None or stamp.get("inputs") != fps:
            return False
        # an output replaced since (e.g. OUT/map/map.png by a separate segment-map run) is not this stage's
        if stamp.get("output_prints") != self.output_prints():
            return False
        self.seconds = stamp.get("seconds")
        return True

    def output_prints(self) -> list:
        """Size and modification time of each output file (cheap: a stage may have thousands)."""
        prints = []
        for p in self.outputs:
            try:
                st = Path(p).stat()
            except FileNotFoundError:  # not written (up_to_date wants every output, so such a stage reruns)
                prints.append(None)
                continue
            prints.append([st.st_size, st.st_mtime_ns])
        return prints

    def start(self, out: Optional[Path] = None) -> None:
        """Begin the stage; with ``out``, its last stamp goes first: a run interrupted after writing some
        outputs must not leave them looking up to date under the earlier run's stamp. The inputs are
        fingerprinted now: the stamp must describe the inputs the outputs were made from, not an input
        edited while the stage ran."""
        if out is not None:
            self.stamp_path(out).unlink(missing_ok=True)
        self._inputs_at_start = self.input_fingerprints()
        self._t0 = time.perf_counter()

    def finish(self, out: Path) -> None:
        self.seconds = time.perf_counter() - self._t0
        self.status = "ran"
        inputs = self._inputs_at_start if self._inputs_at_start is not None else self.input_fingerprints()
        stamp = {"stage": self.name, "hash": params_hash(self.params), "inputs": inputs,
                 "seconds": round(self.seconds, 3), "outputs": [str(p) for p in self.outputs],
                 "output_prints": self.output_prints(), "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}
        atomic_write_text(self.stamp_path(out), json.dumps(stamp, indent=2) + "\n")
