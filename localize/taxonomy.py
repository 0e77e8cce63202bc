"""The class taxonomies of swapf, in one place.

Satellite maps use ``SAT_CLASSES`` (the paper's four); UAV label frames use ``UAV_CLASSES``.
``IGNORE`` (255) means unknown / ignore everywhere: in masks, label frames and maps.
The UAV-to-map mapping is data (a dict of class names, ``None`` = drop, ``"auto"`` = the map class of
the same name when the map has one, else drop), normally read from config.
"""

from __future__ import annotations

from typing import Mapping, Optional, Sequence

import numpy as np

IGNORE = 255

SAT_CLASSES: tuple[str, ...] = ("building", "ground", "road", "vegetation")
UAV_CLASSES: tuple[str, ...] = ("roof", "wall", "ground", "road", "vegetation", "water", "vehicle")
#: classes of the synthetic world and of converted Dubai maps: the satellite four plus water, which
#: the default UAV-to-map mapping uses only where the map has it (the paper's four have no water).
WORLD_CLASSES: tuple[str, ...] = SAT_CLASSES + ("water",)

#: a mapping target: the map class of the same name if the map has one, else dropped
AUTO = "auto"

DEFAULT_UAV_TO_MAP: dict[str, Optional[str]] = {
    "roof": "building",
    "wall": "building",
    "ground": "ground",
    "road": "road",
    "vegetation": "vegetation",
    "water": AUTO,  # a lake shore is a strong cue where the map has water; dropped on the paper's four
    "vehicle": "road",
}

#: display colours (RGB) for previews and plots
COLORS: dict[str, tuple[int, int, int]] = {
    "building": (60, 16, 152),
    "roof": (60, 16, 152),
    "wall": (230, 60, 60),
    "ground": (132, 41, 246),
    "road": (110, 193, 228),
    "vegetation": (254, 221, 58),
    "water": (226, 169, 41),
    "vehicle": (255, 255, 255),
}
IGNORE_COLOR = (0, 0, 0)


class MappingError(ValueError):
    """A class mapping names classes that do not exist on one side."""


def mapping_lut(
    src_classes: Sequence[str],
    dst_classes: Sequence[str],
    mapping: Mapping[str, Optional[str]],
    source: str = "mapping",
) -> np.ndarray:
    """Lookup table ``(256,) uint8`` taking source class ids to destination class ids.

    Every source class must appear in ``mapping``; a value of ``None`` maps to ``IGNORE``; ``"auto"``
    to the destination class of the same name, or ``IGNORE`` when there is none; every other value
    must be one of ``dst_classes``. ``IGNORE`` and ids beyond the source classes map to ``IGNORE``.
    """
    lut = np.full(256, IGNORE, dtype=np.uint8)
    missing = [c for c in src_classes if c not in mapping]
    if missing:
        raise MappingError(f"{source}: no mapping for class(es) {missing}; expected an entry for each of {list(src_classes)}")
    unknown = [k for k in mapping if k not in src_classes]
    if unknown:
        raise MappingError(f"{source}: unknown source class(es) {unknown}; expected names from {list(src_classes)}")
    for i, name in enumerate(src_classes):
        target = mapping[name]
        if target == AUTO and AUTO not in dst_classes:
            target = name if name in dst_classes else None
        if target is None:
            continue
        if target not in dst_classes:
            raise MappingError(
                f"{source}: class {name!r} maps to {target!r}, which the map does not have; "
                f"map classes are {list(dst_classes)}"
            )
        lut[i] = dst_classes.index(target)
    return lut


def palette(classes: Sequence[str]) -> np.ndarray:
    """``(256, 3) uint8`` RGB colour of each class id (a class without a colour of its own gets a
    made-up one; ids past the classes, and ignore, are black): what previews and plots draw."""
    pal = np.zeros((256, 3), dtype=np.uint8)
    pal[:] = IGNORE_COLOR
    for i, name in enumerate(classes):
        pal[i] = COLORS.get(name, ((37 * i) % 255, (91 * i) % 255, (173 * i) % 255))
    return pal


def colorize(labels: np.ndarray, classes: Sequence[str]) -> np.ndarray:
    """``(H, W) uint8`` class ids -> ``(H, W, 3) uint8`` RGB preview (ignore = black)."""
    return palette(classes)[labels]
