"""Make-like stage bookkeeping: skip a stage whose outputs are newer than its inputs and config.

Each stage writes ``OUT/.stages/<name>.json`` when it finishes (atomically): a hash of its config
section and parameters, its wall time and its outputs. A stage is up to date when that stamp exists
with the same hash, every output exists, and the oldest output is newer than the newest input.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

from localize.formats import atomic_write_text


def params_hash(params) -> str:
    """Stable short hash of a JSON-able structure (the stage's config section and parameters)."""
    return hashlib.sha256(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _mtime(p: Path) -> float:
    if p.is_dir():
        times = [q.stat().st_mtime for q in p.iterdir() if q.is_file()]
        return max(times) if times else p.stat().st_mtime
    return p.stat().st_mtime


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

    def stamp_path(self, out: Path) -> Path:
        return out / ".stages" / f"{self.name}.json"

    def up_to_date(self, out: Path) -> bool:
        sp = self.stamp_path(out)
        if not sp.is_file():
            return False
        try:
            stamp = json.loads(sp.read_text(encoding="utf-8"))
        except json.JSONDecodeError:
            return False
        if stamp.get("hash") != params_hash(self.params):
            return False
        outs = [Path(p) for p in self.outputs]
        if not all(p.exists() for p in outs):
            return False
        ins = [Path(p) for p in self.inputs if p is not None]
        missing = [p for p in ins if not p.exists()]
        if missing:
            return False
        if ins and outs and min(_mtime(p) for p in outs) < max(_mtime(p) for p in ins):
            return False
        self.seconds = stamp.get("seconds")
        return True

    def start(self) -> None:
        self._t0 = time.perf_counter()

    def finish(self, out: Path) -> None:
        self.seconds = time.perf_counter() - self._t0
        self.status = "ran"
        stamp = {"stage": self.name, "hash": params_hash(self.params), "seconds": round(self.seconds, 3),
                 "outputs": [str(p) for p in self.outputs], "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}
        atomic_write_text(self.stamp_path(out), json.dumps(stamp, indent=2) + "\n")
