"""Trajectories as GeoJSON (WGS84 lon/lat) when the map is georeferenced.

Map metres (x right, y down from the top-left corner) are fractional pixel coordinates
``(col, row) = (x, y) / meters_per_pixel`` (pixel corners at integers, centres at +0.5, as the
geotransform counts them), then the map's geotransform gives CRS coordinates and pyproj WGS84.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np

from localize.formats import SemanticMap, Trajectory, atomic_write_text


def is_georeferenced(smap: SemanticMap) -> bool:
    return smap.geotransform is not None and smap.crs is not None


def to_lonlat(smap: SemanticMap, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map metres -> (lon, lat) degrees (WGS84)."""
    from pyproj import CRS, Transformer

    g = smap.meters_per_pixel
    ex, ny = smap.pixel_to_geo(np.asarray(x) / g, np.asarray(y) / g)
    tr = Transformer.from_crs(CRS.from_user_input(smap.crs), CRS.from_epsg(4326), always_xy=True)
    lon, lat = tr.transform(ex, ny)
    return np.asarray(lon), np.asarray(lat)


def from_lonlat(smap: SemanticMap, lon: float, lat: float) -> tuple[float, float]:
    """(lon, lat) degrees (WGS84) -> map metres (x, y): the inverse of :func:`to_lonlat`."""
    from pyproj import CRS, Transformer

    tr = Transformer.from_crs(CRS.from_epsg(4326), CRS.from_user_input(smap.crs), always_xy=True)
    ex, ny = tr.transform(float(lon), float(lat))
    x0, dx, rx, y0, ry, dy = smap.geotransform  # (ex, ny) = (x0, y0) + [[dx, rx], [ry, dy]] (col, row)
    col, row = np.linalg.solve(np.array([[dx, rx], [ry, dy]], float), np.array([ex - x0, ny - y0], float))
    g = smap.meters_per_pixel
    return float(col * g), float(row * g)


def _num(v) -> Optional[float]:
    """A JSON number, or null for NaN / infinity (which JSON has no literal for)."""
    v = float(v)
    return v if np.isfinite(v) else None


def _line(name: str, lon: np.ndarray, lat: np.ndarray) -> list[dict]:
    """A LineString feature through the finite positions; none with fewer than two (RFC 7946 3.1.4)."""
    pts = [[float(a), float(b)] for a, b in zip(lon, lat) if np.isfinite(a) and np.isfinite(b)]
    return [{"type": "Feature", "properties": {"name": name}, "geometry": {"type": "LineString", "coordinates": pts}}] \
        if len(pts) >= 2 else []


def trajectory_geojson(smap: SemanticMap, est: Trajectory, gt: Optional[Trajectory] = None) -> dict:
    """FeatureCollection: the estimate as a LineString and one Point per frame; the truth as a LineString.
    A frame without a finite pose keeps its Point feature with a null geometry (RFC 7946 3.2)."""
    lon, lat = to_lonlat(smap, est.x, est.y)
    feats = _line("estimate", lon, lat)
    for k in range(len(est)):
        props = {"frame": int(est.frame[k]), "alt_m": _num(est.alt[k]), "yaw_rad": _num(est.yaw[k])}
        if est.t is not None:
            props["t"] = _num(est.t[k])
        if est.std_xy is not None:
            props["std_xy_m"] = _num(est.std_xy[k])
        if est.converged is not None:
            props["converged"] = bool(est.converged[k])
        ok = np.isfinite(lon[k]) and np.isfinite(lat[k])
        feats.append({"type": "Feature", "properties": props,
                      "geometry": {"type": "Point", "coordinates": [float(lon[k]), float(lat[k])]} if ok else None})
    if gt is not None:
        feats += _line("ground truth", *to_lonlat(smap, gt.x, gt.y))
    return {"type": "FeatureCollection", "features": feats}


def write_geojson(path: str | Path, smap: SemanticMap, est: Trajectory, gt: Optional[Trajectory] = None) -> None:
    """Strict JSON (no NaN literals), written atomically."""
    atomic_write_text(path, json.dumps(trajectory_geojson(smap, est, gt), allow_nan=False) + "\n")
