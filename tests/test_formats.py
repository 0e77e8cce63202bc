"""File formats: round trips and every reader error names the file, the field and the expectation."""

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from localize.formats import (
    POSES_COLUMNS, Camera, FormatError, SemanticMap, Telemetry, Trajectory, check_frames_match, list_label_frames,
    read_camera, read_gt, read_label_frame, read_label_png, read_map, read_poses, read_telemetry, read_tum, write_camera, write_gt,
    write_label_frame, write_map, write_png, write_poses, write_telemetry, write_tum,
)
from localize.taxonomy import SAT_CLASSES, UAV_CLASSES, MappingError, mapping_lut, DEFAULT_UAV_TO_MAP


def _map(h=20, w=30):
    rng = np.random.default_rng(0)
    lab = rng.integers(0, 4, (h, w)).astype(np.uint8)
    lab[0, 0] = 255
    return SemanticMap(lab, 0.5, SAT_CLASSES)


def test_map_round_trip(tmp_path):
    m = _map()
    write_map(tmp_path / "m.png", m)
    back = read_map(tmp_path / "m.png")
    assert np.array_equal(back.labels, m.labels)
    assert back.meters_per_pixel == 0.5 and back.classes == SAT_CLASSES
    assert not list(tmp_path.glob(".*tmp")), "no temporary file may be left behind"


def test_a_sidecar_with_half_a_georeference_is_a_warning(tmp_path):
    """crs without geotransform (or the reverse) does not georeference the map: said, not silently ignored."""
    m = _map()
    m.crs = "EPSG:32640"  # no geotransform
    write_map(tmp_path / "m.png", m)
    with pytest.warns(UserWarning, match=r"m\.yaml: field 'crs' without 'geotransform': the map is not georeferenced"):
        read_map(tmp_path / "m.png")
    m.crs, m.geotransform = None, (500000.0, 0.5, 0.0, 2700000.0, 0.0, -0.5)
    write_map(tmp_path / "m.png", m)
    with pytest.warns(UserWarning, match=r"field 'geotransform' without 'crs'"):
        read_map(tmp_path / "m.png")


def test_map_geotiff_round_trip(tmp_path):
    pytest.importorskip("rasterio")
    m = _map()
    m.crs = "EPSG:32640"
    m.geotransform = (500000.0, 0.5, 0.0, 2700000.0, 0.0, -0.5)
    write_map(tmp_path / "m.tif", m)
    back = read_map(tmp_path / "m.tif")
    assert np.array_equal(back.labels, m.labels)
    assert back.geotransform == m.geotransform and "32640" in back.crs
    x, y = back.pixel_to_geo(np.array([2.0]), np.array([4.0]))
    assert x[0] == pytest.approx(500001.0) and y[0] == pytest.approx(2699998.0)
    import rasterio

    with rasterio.open(tmp_path / "m.tif") as ds:
        assert ds.nodata == 255  # unknown pixels are no-data to GIS tools, not a class
        # a GIS viewer shows the classes in the previews' colours and says what the ids are
        from localize.taxonomy import palette

        cmap = ds.colormap(1)
        assert all(cmap[i][:3] == tuple(int(v) for v in palette(m.classes)[i]) for i in range(len(m.classes)))
        assert ds.descriptions[0] == "class id: " + ", ".join(f"{i} {c}" for i, c in enumerate(m.classes)) + ", 255 unknown"


def test_a_georeferenced_png_map_gets_a_world_file_gis_tools_read(tmp_path):
    """NAME.pgw and NAME.png.aux.xml beside a georeferenced PNG map: GDAL (as QGIS) places it where swapf
    does; a later map without a georeference at the same path removes them."""
    rasterio = pytest.importorskip("rasterio")
    pytest.importorskip("pyproj")
    m = _map()
    m.crs, m.geotransform = "EPSG:32640", (500000.0, 0.5, 0.0, 2700000.0, 0.0, -0.5)
    write_map(tmp_path / "m.png", m)
    assert (tmp_path / "m.pgw").read_text().split() == ["0.5", "0.0", "0.0", "-0.5", "500000.25", "2699999.75"]
    with rasterio.open(tmp_path / "m.png") as ds:
        assert tuple(ds.transform)[:6] == (0.5, 0.0, 500000.0, 0.0, -0.5, 2700000.0)
        assert ds.crs.to_epsg() == 32640
    m2 = _map()
    write_map(tmp_path / "m.png", m2)
    assert not (tmp_path / "m.pgw").exists() and not (tmp_path / "m.png.aux.xml").exists()
    m2.crs, m2.geotransform = "EPSG:nope", m.geotransform  # refused before any file is written
    with pytest.raises(FormatError, match=r"n\.png: crs 'EPSG:nope' is not a CRS pyproj knows"):
        write_map(tmp_path / "n.png", m2)
    assert not list(tmp_path.glob("n.*"))
    assert read_map(tmp_path / "m.png").geotransform is None


def test_geotiff_map_is_checked_as_a_png_map_is(tmp_path):
    """A GeoTIFF map's sidecar must agree with the GeoTIFF's own georeference (scale, crs,
    geotransform); class names from its tag are checked as a sidecar's are."""
    pytest.importorskip("rasterio")
    import rasterio

    m = _map()
    m.crs, m.geotransform = "EPSG:32640", (500000.0, 0.5, 0.0, 2700000.0, 0.0, -0.5)
    write_map(tmp_path / "m.tif", m)
    side = tmp_path / "m.yaml"
    side.write_text(yaml.safe_dump({"meters_per_pixel": 1.0, "classes": list(SAT_CLASSES)}))  # the GeoTIFF: 0.5 m
    with pytest.raises(FormatError, match=r"m\.yaml: field 'meters_per_pixel' is 1, but its crs and geotransform give 0\.5"):
        read_map(tmp_path / "m.tif")
    side.write_text(yaml.safe_dump({"meters_per_pixel": 0.5, "classes": list(SAT_CLASSES), "crs": "EPSG:32639"}))
    with pytest.raises(FormatError, match=r"m\.yaml: field 'crs' is EPSG:32639, but m\.tif says"):
        read_map(tmp_path / "m.tif")
    side.write_text(yaml.safe_dump({"meters_per_pixel": 0.5, "classes": list(SAT_CLASSES), "crs": "EPSG:32640",
                                    "geotransform": [500000.0, 0.5, 0.0, 2700000.0, 0.0, -0.5]}))
    assert read_map(tmp_path / "m.tif").meters_per_pixel == 0.5  # the same georeference written out: fine
    side.unlink()
    with rasterio.open(tmp_path / "m.tif", "r+") as ds:
        ds.update_tags(classes="road,,road")
    with pytest.raises(FormatError, match=r"m\.tif: its 'classes' tag is .*expected a non-empty list of class names"):
        read_map(tmp_path / "m.tif")
    with rasterio.open(tmp_path / "m.tif", "r+") as ds:
        ds.update_tags(classes="road,ground,road,vegetation")
    with pytest.raises(FormatError, match=r"m\.tif: its 'classes' tag has duplicate names"):
        read_map(tmp_path / "m.tif")


def test_map_errors(tmp_path):
    m = _map()
    write_png(tmp_path / "nosidecar.png", m.labels)
    with pytest.raises(FormatError, match=r"nosidecar.png: missing sidecar \S*/nosidecar.yaml"):
        read_map(tmp_path / "nosidecar.png")
    write_map(tmp_path / "m.png", m)
    (tmp_path / "m.yaml").write_text(yaml.safe_dump({"meters_per_pixel": -1, "classes": list(SAT_CLASSES)}))
    with pytest.raises(FormatError, match=r"m.yaml.*meters_per_pixel.*positive"):
        read_map(tmp_path / "m.png")
    (tmp_path / "m.yaml").write_text(yaml.safe_dump({"meters_per_pixel": 1, "classes": ["a", "a"]}))
    with pytest.raises(FormatError, match=r"m\.yaml.*classes.*duplicate|m\.yaml.*duplicate"):
        read_map(tmp_path / "m.png")
    (tmp_path / "m.yaml").write_text(yaml.safe_dump({"meters_per_pixel": 1, "classes": ["a", "b"], "colour": 1}))
    with pytest.raises(FormatError, match=r"unknown field.*colour"):
        read_map(tmp_path / "m.png")


def test_georeferenced_map_errors(tmp_path):
    pytest.importorskip("pyproj")
    write_map(tmp_path / "m.png", _map())
    # Web Mercator near Dubai: a nominal 1 m pixel is 0.9 m on the ground, so meters_per_pixel 1 is refused
    merc = {"classes": list(SAT_CLASSES), "crs": "EPSG:3857", "geotransform": [6152000.0, 1.0, 0.0, 2900000.0, 0.0, -1.0]}
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(dict(merc, meters_per_pixel=1.0)))
    with pytest.raises(FormatError, match=r"m\.yaml: field 'meters_per_pixel' is 1, but its crs and geotransform give 0\.9"):
        read_map(tmp_path / "m.png")
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(dict(merc, meters_per_pixel=0.904)))
    assert read_map(tmp_path / "m.png").meters_per_pixel == 0.904
    # pixels 1 x 3 m in the CRS: refused with a meters_per_pixel beside them too (it was accepted then)
    (tmp_path / "m.yaml").write_text(yaml.safe_dump({"classes": list(SAT_CLASSES), "crs": "EPSG:32640", "meters_per_pixel": 1.0,
                                                     "geotransform": [500000.0, 1.0, 0.0, 2770000.0, 0.0, -3.0]}))
    with pytest.raises(FormatError, match=r"m\.yaml: pixels of 1 x 3 CRS units.*expected square pixels"):
        read_map(tmp_path / "m.png")
    # degrees: equal steps are 1.01 x 1.11 m on the ground at 25 deg N, not square, whatever the sidecar says
    # (they were taken at its meters_per_pixel, the map 9 % out of scale across); steps square on the ground
    # give their ground size, which the sidecar must match as in a projected CRS
    deg = {"classes": list(SAT_CLASSES), "crs": "EPSG:4326", "meters_per_pixel": 1.0}
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(dict(deg, geotransform=[55.0, 1e-5, 0.0, 25.0, 0.0, -1e-5])))
    with pytest.raises(FormatError, match=r"m\.yaml: geographic CRS EPSG:4326: pixels of 1e-05 x 1e-05 degrees are "
                                          r"1\.01 x 1\.11 m on the ground .*not square.*gdalwarp -t_srs EPSG:32640"):
        read_map(tmp_path / "m.png")
    square = [55.0, 1e-5 / math.cos(math.radians(25.0)), 0.0, 25.0, 0.0, -1e-5]
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(dict(deg, geotransform=square)))
    with pytest.raises(FormatError, match=r"m\.yaml: field 'meters_per_pixel' is 1, but its crs and geotransform give 1\.11"):
        read_map(tmp_path / "m.png")
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(dict(deg, geotransform=square, meters_per_pixel=1.108)))
    assert read_map(tmp_path / "m.png").meters_per_pixel == 1.108
    # a south-up grid is the ground's mirror image: no camera yaw matches it
    (tmp_path / "m.yaml").write_text(yaml.safe_dump({"classes": list(SAT_CLASSES), "crs": "EPSG:32640", "meters_per_pixel": 1.0,
                                                     "geotransform": [500000.0, 1.0, 0.0, 2769800.0, 0.0, 1.0]}))
    with pytest.raises(FormatError, match=r"m\.yaml: the geotransform .* maps the image mirrored on the ground .*"
                                          r"image down to 0 deg, as in a south-up grid"):
        read_map(tmp_path / "m.png")
    for bad in (float("nan"), float("inf"), True):  # NaN would make the GeoJSON invalid JSON
        (tmp_path / "m.yaml").write_text(yaml.safe_dump(dict(merc, meters_per_pixel=0.904,
                                                             geotransform=[bad, 1.0, 0.0, 2900000.0, 0.0, -1.0])))
        with pytest.raises(FormatError, match=r"m\.yaml: field 'geotransform' is .*expected 6 finite numbers"):
            read_map(tmp_path / "m.png")
    (tmp_path / "m.yaml").write_text(yaml.safe_dump({"meters_per_pixel": 1, "classes": list(SAT_CLASSES),
                                                     "crs": "EPSG:99999"}))
    with pytest.raises(FormatError, match=r"m\.yaml: field 'crs' is 'EPSG:99999', expected a CRS"):
        read_map(tmp_path / "m.png")  # at once, not after the localization when the GeoJSON is written


def test_georeferenced_map_without_pyproj_warns_what_goes_unchecked(tmp_path, monkeypatch):
    """The core install has no pyproj: a Web Mercator map's nominal scale (10 % off at 25 deg N) is not caught,
    so the user must hear that nothing georeferenced was checked."""
    import sys

    monkeypatch.setitem(sys.modules, "pyproj", None)  # import pyproj -> ImportError
    write_map(tmp_path / "m.png", _map())
    (tmp_path / "m.yaml").write_text(yaml.safe_dump({"classes": list(SAT_CLASSES), "crs": "EPSG:3857", "meters_per_pixel": 1.0,
                                                     "geotransform": [6152000.0, 1.0, 0.0, 2900000.0, 0.0, -1.0]}))
    with pytest.warns(UserWarning, match=r"m\.yaml: pyproj is not installed.*crs 'EPSG:3857' is not checked.*meters_per_pixel"):
        assert read_map(tmp_path / "m.png").meters_per_pixel == 1.0


def test_map_file_errors(tmp_path):
    # class ids beyond the sidecar's classes
    write_map(tmp_path / "m.png", _map())
    (tmp_path / "m.yaml").write_text(yaml.safe_dump({"meters_per_pixel": 1, "classes": ["a", "b"]}))
    with pytest.raises(FormatError, match=r"class id\(s\) \[2, 3\].*expected 0..1 or 255"):
        read_map(tmp_path / "m.png")
    # RGB instead of single channel
    write_png(tmp_path / "rgb.png", np.zeros((4, 4, 3), np.uint8))
    (tmp_path / "rgb.yaml").write_text(yaml.safe_dump({"meters_per_pixel": 1, "classes": ["a"]}))
    with pytest.raises(FormatError, match=r"rgb.png.*3 channels.*single-channel"):
        read_map(tmp_path / "rgb.png")
    # 16-bit
    import cv2

    cv2.imwrite(str(tmp_path / "deep.png"), np.zeros((4, 4), np.uint16))
    (tmp_path / "deep.yaml").write_text(yaml.safe_dump({"meters_per_pixel": 1, "classes": ["a"]}))
    with pytest.raises(FormatError, match=r"deep.png.*uint16.*uint8"):
        read_map(tmp_path / "deep.png")
    (tmp_path / "broken.png").write_bytes(b"not a png")
    with pytest.raises(FormatError, match=r"broken.png.*cannot decode"):
        read_label_frame(tmp_path / "broken.png", 7)


def test_label_frames(tmp_path):
    lab = np.zeros((8, 10), np.uint8)
    lab[2, 3] = 6
    for i in (0, 1, 2):
        write_label_frame(tmp_path, i, lab)
    (tmp_path / "notes.txt").write_text("ignored")
    frames = list_label_frames(tmp_path)
    assert list(frames) == [0, 1, 2] and frames[1].name == "000001.png"
    assert np.array_equal(read_label_frame(frames[2], len(UAV_CLASSES)), lab)
    bad = lab.copy()
    bad[0, 0] = 9
    write_label_frame(tmp_path, 3, bad)
    with pytest.raises(FormatError, match=r"000003.png.*class id\(s\) \[9\].*0..6 or 255"):
        read_label_frame(frames[2].parent / "000003.png", len(UAV_CLASSES))
    (tmp_path / "empty").mkdir()
    with pytest.raises(FormatError, match=r"empty: no label frames \(expected files named 000000.png, 000001.png, ...\)$"):
        list_label_frames(tmp_path / "empty")
    (tmp_path / "upper").mkdir()  # another tool's names: said, not passed over in silence
    for name in ("000000.PNG", "frame_1.png"):
        (tmp_path / "upper" / name).write_bytes(b"")
    with pytest.raises(FormatError, match=r"upper: no label frames .*holds 2 other image file\(s\), e.g. 000000.PNG, "
                                          r"frame_1.png: label frames are named NNNNNN.png .*lower-case .png.*losslessly$"):
        list_label_frames(tmp_path / "upper")
    (tmp_path / "upper" / "000002.jpg").write_bytes(b"")
    with pytest.raises(FormatError, match=r"holds 3 other image file.*do not rename a JPEG"):
        list_label_frames(tmp_path / "upper")
    with pytest.raises(FormatError, match=r"missing: label folder not found"):
        list_label_frames(tmp_path / "missing")
    with pytest.raises(FormatError, match=r"000003.png: label folder is a file, expected a folder"):
        list_label_frames(tmp_path / "000003.png")


def _grey_png_4bit(ids: np.ndarray) -> bytes:
    """A 4-bit greyscale PNG of ``ids`` (values < 16, even width), two pixels per byte, no filter."""
    import struct
    import zlib

    h, w = ids.shape
    rows = b"".join(b"\0" + ((ids[r, 0::2] << 4) | ids[r, 1::2]).astype(np.uint8).tobytes() for r in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 4, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


def test_low_bit_depth_label_pngs_keep_their_ids(tmp_path):
    """A binary mask saved as a 1-bit PNG: OpenCV decodes its 1s as 255, which is 'unknown' (the class was
    dropped without a word); 4 bits: ids x 17. The ids come back as stored."""
    from PIL import Image

    ids = np.zeros((16, 16), np.uint8)
    ids[4:8] = 1
    Image.fromarray(ids.astype(bool)).save(tmp_path / "b1.png")
    assert np.array_equal(read_label_png(tmp_path / "b1.png", 2), ids)
    ids[8:] = 2
    (tmp_path / "b4.png").write_bytes(_grey_png_4bit(ids))  # by hand: Pillow < 13 writes mode L at 8 bits
    assert open(tmp_path / "b4.png", "rb").read(26)[24] == 4  # the file is 4-bit
    assert np.array_equal(read_label_png(tmp_path / "b4.png", 3), ids)


def test_camera(tmp_path):
    write_camera(tmp_path / "camera.yaml", Camera(640, 480, 70.0))
    assert read_camera(tmp_path / "camera.yaml") == Camera(640, 480, 70.0)
    (tmp_path / "c.yaml").write_text("width: 640\nheight: 0\nhfov_deg: 70\n")
    with pytest.raises(FormatError, match=r"c.yaml.*'height'.*positive integer"):
        read_camera(tmp_path / "c.yaml")
    (tmp_path / "c.yaml").write_text("width: 640\nheight: 480\nhfov_deg: 190\n")
    with pytest.raises(FormatError, match=r"c\.yaml: field 'hfov_deg' is 190, expected degrees in \(0, 180\)"):
        read_camera(tmp_path / "c.yaml")
    (tmp_path / "c.yaml").write_text("width: 640\nheight: 480\n")
    with pytest.raises(FormatError, match=r"c\.yaml: missing field\(s\) \['hfov_deg'\]"):
        read_camera(tmp_path / "c.yaml")
    assert Camera(100, 100, 90.0).meters_per_pixel(50.0) == pytest.approx(1.0)


def _tel(n=5, alt=True):
    f = np.arange(n)
    return Telemetry(f, f * 0.5, np.full(n, 10.0), np.zeros(n), np.full(n, 0.01), np.full(n, 200.0) if alt else None)


def test_telemetry_round_trip(tmp_path):
    write_telemetry(tmp_path / "t.csv", _tel())
    t, want = read_telemetry(tmp_path / "t.csv"), _tel()
    assert np.array_equal(t.frame, np.arange(5)) and t.yaw is None
    for name in ("t", "vx", "vy", "yaw_rate", "alt"):  # every column comes back, in its place
        np.testing.assert_allclose(getattr(t, name), getattr(want, name), err_msg=name)
    write_telemetry(tmp_path / "t2.csv", _tel(alt=False))
    assert read_telemetry(tmp_path / "t2.csv").alt is None


@pytest.mark.parametrize(
    "text,match",
    [
        ("frame,t,vx,vy\n0,0,1,0\n", r"missing column\(s\) \['yaw_rate'\]"),
        ("frame,t,vx,vy,yaw_rate,speed\n0,0,1,0,0,1\n", r"unknown column\(s\) \['speed'\]; expected"),
        ("frame,t,vx,vy,yaw_rate,\n0,0,1,0,0,\n", r"unknown column\(s\) \[''\] \(an empty column name: a comma at the end"),
        ("frame,t,vx,vy,yaw_rate\n0,0,1,0,0\n1,0,1,0,0\n", r"line 3, column 't'.*strictly increasing"),
        ("frame,t,vx,vy,yaw_rate\n0,0,1,0,0\n1,1,nan,0,0\n", r"line 3, column 'vx'.*finite"),
        ("frame,t,vx,vy,yaw_rate\n0,0,1,0,0\n1,1,abc,0,0\n", r"line 3, column 'vx'.*not a number"),
        ("frame,t,vx,vy,yaw_rate\n0,0,1,0,0\n0,1,1,0,0\n", r"column 'frame'.*strictly increasing"),
        ("frame,t,vx,vy,yaw_rate\n0,0,1,0\n", r"line 2 has 4 fields, expected 5"),
        ("frame,t,vx,vy,yaw_rate,alt\n0,0,1,0,0,-5\n", r"column 'alt'.*positive"),
        ("frame,t,vx,vy,yaw_rate\n1e19,0,1,1,0\n", r"line 2, column 'frame': 1e\+19, expected a non-negative integer"),
        ("frame,t,vx,vy,yaw_rate\n0,0,1,0,0\n1,\"1,1,0,0\n" + "2,2,1,0,0\n" * 30000,
         r"not a readable CSV .*unbalanced double quote"),
        ("", "empty file"),
    ],
)
def test_telemetry_errors(tmp_path, text, match):
    p = tmp_path / "telemetry.csv"
    p.write_text(text)
    with pytest.raises(FormatError, match=match) as e:
        read_telemetry(p)
    assert "telemetry.csv" in str(e.value)


def test_frames_must_match(tmp_path):
    tel = _tel(4)
    check_frames_match(tel, [0, 1, 2, 3], "telemetry.csv", "labels/")
    with pytest.raises(FormatError, match=r"labels/.*missing for telemetry frame\(s\) \[3\]"):
        check_frames_match(tel, [0, 1, 2], "telemetry.csv", "labels/")
    with pytest.raises(FormatError, match=r"telemetry.csv.*no telemetry row for label frame\(s\) \[7\]"):
        check_frames_match(tel, [0, 1, 2, 3, 7], "telemetry.csv", "labels/")


def test_gt_poses_tum_round_trip(tmp_path):
    n = 6
    traj = Trajectory(np.arange(n), np.linspace(0, 50, n), np.linspace(10, 20, n), np.full(n, 150.0),
                      np.linspace(-3, 3, n), t=np.arange(n) * 0.1, std_xy=np.full(n, 2.0),
                      converged=np.array([0, 0, 1, 1, 1, 1], bool))
    write_gt(tmp_path / "gt.csv", traj)
    g = read_gt(tmp_path / "gt.csv")
    assert np.allclose(g.poses, traj.poses)
    write_poses(tmp_path / "poses.csv", traj)
    p = read_poses(tmp_path / "poses.csv")
    assert np.allclose(p.poses, traj.poses) and np.array_equal(p.converged, traj.converged)
    bare = Trajectory(traj.frame, traj.x, traj.y, traj.alt, traj.yaw)  # no t, std_xy, converged
    write_poses(tmp_path / "bare.csv", bare)
    back = read_poses(tmp_path / "bare.csv")  # written with std_xy nan: read back, not refused
    assert np.allclose(back.poses, bare.poses) and np.isnan(back.std_xy).all() and not back.converged.any()
    # no timestamps: none read back (frame numbers were written as t, and read back as seconds)
    assert back.t is None
    with pytest.raises(ValueError, match=r"bare.tum: the trajectory has no timestamps"):
        write_tum(tmp_path / "bare.tum", bare)
    (tmp_path / "some_t.csv").write_text("\n".join(["frame,t,x,y,alt,yaw,std_xy,converged", "0,0.0,1,2,150,0,nan,0",
                                                     "1,nan,1,2,150,0,nan,0"]) + "\n")
    with pytest.raises(FormatError, match=r"some_t.csv: line 3, column 't': nan, expected seconds on every row"):
        read_poses(tmp_path / "some_t.csv")
    write_tum(tmp_path / "poses.tum", traj)
    tum = read_tum(tmp_path / "poses.tum")
    assert np.allclose(tum.x, traj.x, atol=1e-3) and np.allclose(tum.y, traj.y, atol=1e-3)
    assert np.allclose(np.cos(tum.yaw - traj.yaw), 1.0, atol=1e-6)
    # TUM frame: ty = -y (map up is +ty)
    first = (tmp_path / "poses.tum").read_text().splitlines()[1].split()
    assert float(first[2]) == pytest.approx(-10.0)
    # frames without an estimate (the Python API leaves unstepped frames NaN): poses.csv keeps their rows
    # and reads them back (they were refused); the TUM file leaves them out (evo scored NaN lines as NaN)
    gap = Trajectory(traj.frame, traj.x.copy(), traj.y.copy(), traj.alt.copy(), traj.yaw.copy(), t=traj.t,
                     std_xy=traj.std_xy.copy(), converged=traj.converged)
    for col in (gap.x, gap.y, gap.alt, gap.yaw, gap.std_xy):
        col[[1, 4]] = np.nan
    write_poses(tmp_path / "gap.csv", gap)
    back = read_poses(tmp_path / "gap.csv")
    assert np.array_equal(back.poses, gap.poses, equal_nan=True)
    # a converged flag on a frame without a pose (an API caller's) is written as 0: read_poses refuses a 1 there
    assert gap.converged[4] and not back.converged[[1, 4]].any()
    assert np.array_equal(back.converged[[0, 2, 3]], gap.converged[[0, 2, 3]])
    write_tum(tmp_path / "gap.tum", gap)
    stamps = [float(line.split()[0]) for line in (tmp_path / "gap.tum").read_text().splitlines()[1:]]
    assert stamps == pytest.approx([0.0, 0.2, 0.3, 0.5]) and "nan" not in (tmp_path / "gap.tum").read_text()


def test_gt_poses_tum_errors_name_file_line_and_field(tmp_path):
    (tmp_path / "gt.csv").write_text("frame,x,y,alt\n0,1,2,150\n")
    with pytest.raises(FormatError, match=r"gt\.csv.*yaw"):
        read_gt(tmp_path / "gt.csv")
    (tmp_path / "gt.csv").write_text("frame,x,y,alt,yaw\n0,1,2,150,0\n1,1,abc,150,0\n")
    with pytest.raises(FormatError, match=r"gt\.csv.*(row|line) 3.*'y'.*abc"):
        read_gt(tmp_path / "gt.csv")
    (tmp_path / "gt.csv").write_text("frame,x,y,alt,yaw\n0,1,2,150,0\n1,1,2,0,0\n")
    with pytest.raises(FormatError, match=r"gt\.csv: line 3, column 'alt': 0.0, expected a positive altitude"):
        read_gt(tmp_path / "gt.csv")
    head = ",".join(POSES_COLUMNS)
    (tmp_path / "poses.csv").write_text(f"{head}\n0,0,1,2,150,0,1,1\n0,0,1,2,150,0,1,1\n")
    with pytest.raises(FormatError, match=r"poses\.csv: line 3, column 'frame': 0 after 0, expected strictly"):
        read_poses(tmp_path / "poses.csv")
    (tmp_path / "poses.csv").write_text(f"{head}\n0,0,1,2,150,0,1,0.5\n")
    with pytest.raises(FormatError, match=r"poses\.csv: line 2, column 'converged': 0.5, expected 0 or 1"):
        read_poses(tmp_path / "poses.csv")
    (tmp_path / "poses.csv").write_text(f"{head}\n0,0,1,2,150,0,1,1\n1,1,1,2,150,0,-2,1\n")
    with pytest.raises(FormatError, match=r"poses\.csv: line 3, column 'std_xy': -2, expected a standard deviation"):
        read_poses(tmp_path / "poses.csv")
    (tmp_path / "p.tum").write_text("0 1 2 3 0 0 0\n")
    with pytest.raises(FormatError, match=r"p\.tum: line 1 has 7 fields, expected 8"):
        read_tum(tmp_path / "p.tum")
    (tmp_path / "p.tum").write_text("# t tx ty tz qx qy qz qw\n0 1 2 3 0 0 nan? 1\n")
    with pytest.raises(FormatError, match=r"p\.tum: line 2, column 'qz': 'nan\?' is not a number"):
        read_tum(tmp_path / "p.tum")
    (tmp_path / "p.tum").write_text("# only a header\n")
    with pytest.raises(FormatError, match=r"p\.tum: no poses"):
        read_tum(tmp_path / "p.tum")
    with pytest.raises(FormatError, match=r"none\.tum: TUM trajectory file not found"):
        read_tum(tmp_path / "none.tum")
    (tmp_path / "p.tum").write_bytes(b"0 1 2 3 0 0 0 1\n\xff\xfe\n")
    with pytest.raises(FormatError, match=r"p\.tum: not a UTF-8 text file"):
        read_tum(tmp_path / "p.tum")
    (tmp_path / "p.tum").write_bytes("\ufeff# t tx ty tz qx qy qz qw\r\n0 1 2 3 0 0 0 1\r\n".encode())  # BOM + CRLF
    assert len(read_tum(tmp_path / "p.tum")) == 1


@pytest.mark.parametrize("yaw_deg, motion", [(0, (0, 1)), (90, (1, 0)), (180, (0, -1)), (-90, (-1, 0)), (30, (0.5, 0.866))])
def test_tum_body_x_axis_points_along_the_motion(tmp_path, yaw_deg, motion):
    """A tool reading poses.tum (evo, ROS: body x forward) sees the heading of travel: a vehicle with yaw
    (clockwise from map up) moves along (sin yaw, cos yaw) in TUM's (tx, ty); the quaternion's body x
    axis, R [1, 0, 0], must point the same way."""
    n = 3
    yaw = np.radians(yaw_deg)
    x, y = 10 * np.arange(n) * np.sin(yaw), -10 * np.arange(n) * np.cos(yaw)  # map frame: y grows downwards
    write_tum(tmp_path / "p.tum", Trajectory(np.arange(n), x, y, np.full(n, 100.0), np.full(n, yaw), t=np.arange(n, dtype=float)))
    rows = np.array([[float(v) for v in ln.split()] for ln in (tmp_path / "p.tum").read_text().splitlines()[1:]])
    step = rows[1, 1:3] - rows[0, 1:3]
    np.testing.assert_allclose(step / np.linalg.norm(step), motion, atol=1e-3)
    qx, qy, qz, qw = rows[0, 4:]
    body_x = np.array([1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qz * qw)])  # first column of R, in (tx, ty)
    np.testing.assert_allclose(body_x, motion, atol=1e-3)


def test_mapping_lut_and_errors():
    lut = mapping_lut(UAV_CLASSES, SAT_CLASSES, DEFAULT_UAV_TO_MAP)
    assert lut[UAV_CLASSES.index("wall")] == SAT_CLASSES.index("building")
    assert lut[UAV_CLASSES.index("water")] == 255 and lut[255] == 255  # "auto": the map has no water
    with_water = SAT_CLASSES + ("water",)
    lut = mapping_lut(UAV_CLASSES, with_water, DEFAULT_UAV_TO_MAP)
    assert DEFAULT_UAV_TO_MAP["water"] == "auto" and lut[UAV_CLASSES.index("water")] == with_water.index("water")
    lut = mapping_lut(UAV_CLASSES, with_water, {**DEFAULT_UAV_TO_MAP, "water": None})
    assert lut[UAV_CLASSES.index("water")] == 255  # an explicit null still drops it
    with pytest.raises(MappingError, match=r"'road' maps to 'street', which the map does not have"):
        mapping_lut(UAV_CLASSES, SAT_CLASSES, {**DEFAULT_UAV_TO_MAP, "road": "street"})
    with pytest.raises(MappingError, match=r"no mapping for class\(es\) \['vehicle'\]"):
        mapping_lut(UAV_CLASSES, SAT_CLASSES, {k: v for k, v in DEFAULT_UAV_TO_MAP.items() if k != "vehicle"})


def test_csv_encodings_and_row_numbers(tmp_path):
    """A byte-order mark (spreadsheet exports) is accepted; a binary file is named; rows are file lines."""
    text = "frame,t,vx,vy,yaw_rate\n0,0.0,1,0,0\n1,1.0,1,0,0\n"
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbf" + text.encode())
    assert read_telemetry(tmp_path / "bom.csv").frame.tolist() == [0, 1]
    (tmp_path / "bin.csv").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00")
    with pytest.raises(FormatError, match=r"bin.csv: not a UTF-8 text file.*expected a CSV telemetry"):
        read_telemetry(tmp_path / "bin.csv")
    # line 4 is blank; the time that goes backwards is on line 5
    (tmp_path / "gap.csv").write_text("frame,t,vx,vy,yaw_rate\n0,0.0,1,0,0\n1,1.0,1,0,0\n\n2,0.5,1,0,0\n")
    with pytest.raises(FormatError, match=r"gap.csv: line 5, column 't'"):
        read_telemetry(tmp_path / "gap.csv")
    (tmp_path / "cam.yaml").write_bytes(b"width: 64\n\xff\xfe")
    with pytest.raises(FormatError, match=r"cam.yaml: not a UTF-8 text file.*camera"):
        read_camera(tmp_path / "cam.yaml")


def test_map_output_paths_are_checked_before_writing(tmp_path):
    from localize.formats import check_map_out

    smap = SemanticMap(np.zeros((4, 4), np.uint8), 1.0, ("a",))
    with pytest.raises(FormatError, match=r"map.jpg: map path must end in .png .* or .tif"):
        write_map(tmp_path / "map.jpg", smap)
    (tmp_path / "m.yaml").mkdir()
    with pytest.raises(FormatError, match=r"m.yaml: is a folder"):
        write_map(tmp_path / "m.png", smap)
    assert not (tmp_path / "m.png").exists()  # nothing half-written: no map without its sidecar
    (tmp_path / "afile").write_text("x")
    with pytest.raises(FormatError, match=r"--out's folder is inside .*afile, which is a file"):
        check_map_out(tmp_path / "afile" / "sub" / "map.png")


def test_an_empty_image_file_is_a_clear_error(tmp_path):
    from localize.formats import FormatError, read_image_rgb

    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(FormatError, match=r"empty\.png: empty file \(0 bytes\); expected an image"):
        read_image_rgb(tmp_path / "empty.png")


def test_images_are_read_as_stored_whatever_their_exif_orientation(tmp_path):
    """A JPEG tagged 'rotate 90' keeps its stored pixel grid, the grid its (EXIF-less) mask PNG has."""
    from PIL import Image

    from localize.formats import read_image_rgb

    rgb = np.zeros((24, 40, 3), np.uint8)
    rgb[:8] = 255  # a white band along the top of the stored image
    exif = Image.Exif()
    exif[0x0112] = 6  # Orientation: rotate 90 degrees clockwise to display
    Image.fromarray(rgb).save(tmp_path / "tagged.jpg", exif=exif.tobytes(), quality=95)
    img = read_image_rgb(tmp_path / "tagged.jpg")
    assert img.shape == (24, 40, 3)
    assert img[:8].mean() > 240 and img[12:].mean() < 15


def test_ground_pixel_size_of_projected_and_geographic_grids():
    """Metres on the ground: UTM ~ nominal, Web Mercator x cos(lat), feet converted, degrees refused."""
    import math

    pytest.importorskip("pyproj")
    from pyproj import Transformer

    from localize.formats import ground_pixel_size

    lon, lat = 55.27, 25.20  # Dubai
    x, y = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True).transform(lon, lat)
    gt_merc = (x - 500, 1.0, 0.0, y + 500, 0.0, -1.0)
    merc = ground_pixel_size("EPSG:3857", gt_merc, (1000, 1000))
    assert merc == pytest.approx(math.cos(math.radians(lat)), rel=4e-3)  # the nominal 1 m would be 10 % off
    # 1000 m east and 1000 m south of the centre, in pixels of that size, are 1000 m away on the ellipsoid
    # within 0.3 % (Web Mercator pixels are 0.5 % taller than wide there: the error is split)
    from pyproj import Geod

    to_ll = Transformer.from_crs("EPSG:3857", "EPSG:4326", always_xy=True)
    c0 = to_ll.transform(x, y)
    for dx, dy in ((1000 / merc, 0.0), (0.0, -1000 / merc)):
        c1 = to_ll.transform(x + dx, y + dy)
        assert Geod(ellps="WGS84").inv(*c0, *c1)[2] == pytest.approx(1000.0, rel=3e-3)
    with pytest.raises(FormatError, match=r"m\.tif: pixels of 1 x 2 CRS units .*expected square pixels"):
        ground_pixel_size("EPSG:32640", (e0 := 300000.0, 1.0, 0.0, 2.8e6, 0.0, -2.0), (100, 100), "m.tif")
    with pytest.raises(FormatError, match=r"m\.tif: sheared pixels"):
        ground_pixel_size("EPSG:32640", (e0, 1.0, 0.6, 2.8e6, 0.0, -0.8), (100, 100), "m.tif")  # unit steps, 53 deg apart
    rot = math.radians(30)  # a rotated grid is fine
    assert ground_pixel_size("EPSG:32640", (e0, math.cos(rot), math.sin(rot), 2.8e6, math.sin(rot), -math.cos(rot)),
                             (100, 100)) == pytest.approx(1.0, rel=2e-3)
    e, n = Transformer.from_crs("EPSG:4326", "EPSG:32640", always_xy=True).transform(lon, lat)  # UTM 40N
    utm = ground_pixel_size("EPSG:32640", (e - 250, 0.5, 0.0, n + 250, 0.0, -0.5), (1000, 1000))
    assert utm == pytest.approx(0.5, rel=1e-3)
    ft = ground_pixel_size("EPSG:2263", (980000.0, 2.0, 0.0, 200000.0, 0.0, -2.0), (100, 100))  # NY State Plane, US ft
    assert ft == pytest.approx(2 * 0.3048006, rel=1e-3)
    from pyproj import Geod

    geod = Geod(ellps="WGS84")
    for geographic in ("EPSG:4326", "EPSG:4269"):
        with pytest.raises(FormatError, match=r"map.tif: geographic CRS .*not square.*reproject"):
            ground_pixel_size(geographic, (55.0, 1e-5, 0.0, 25.3, 0.0, -1e-5), (100, 100), "map.tif")
        # steps square on the ground within 1 % (dlon = dlat / cos lat; 0.5 % apart on the ellipsoid): the
        # geometric mean of their ground lengths, checked with pyproj's geodesic
        dlat = 2e-5
        gt = (55.0, dlat / math.cos(math.radians(25.3)), 0.0, 25.3, 0.0, -dlat)
        lon_c, lat_c = 55.0 + 50 * gt[1], 25.3 - 50 * dlat
        want = math.sqrt(geod.inv(lon_c, lat_c, lon_c + gt[1], lat_c)[2] * geod.inv(lon_c, lat_c, lon_c, lat_c - dlat)[2])
        assert ground_pixel_size(geographic, gt, (100, 100)) == pytest.approx(want, rel=2e-3)
    # a non-conformal projection in metres (plate carree, EPSG:4087) at 60 deg N: 0.5 x 1 m on the ground
    with pytest.raises(FormatError, match=r"m.tif: CRS EPSG:4087: pixels of 1 x 1 CRS units are 0.501 x 1 m on the "
                                          r"ground .*not square.*conformal"):
        ground_pixel_size("EPSG:4087", (1e6, 1.0, 0.0, 6679000.0, 0.0, -1.0), (100, 100), "m.tif")
    with pytest.raises(FormatError, match=r"m.tif: the geotransform .*mirrored on the ground"):  # south-up UTM
        ground_pixel_size("EPSG:32640", (300000.0, 1.0, 0.0, 2.8e6, 0.0, 1.0), (100, 100), "m.tif")


def test_a_failed_geotiff_map_write_leaves_nothing_behind(tmp_path, monkeypatch):
    pytest.importorskip("rasterio")
    import rasterio.io

    from localize.formats import write_map

    def broken(self, **tags):
        raise OSError("disk full")

    monkeypatch.setattr(rasterio.io.DatasetWriter, "update_tags", broken)
    smap = SemanticMap(np.zeros((8, 10), np.uint8), 0.5, ("a", "b"), "EPSG:32640", (500000.0, 0.5, 0.0, 2770000.0, 0.0, -0.5))
    with pytest.raises(OSError, match="disk full"):
        write_map(tmp_path / "map.tif", smap)
    assert list(tmp_path.iterdir()) == []


def test_palette_png_label_images_keep_their_class_ids(tmp_path):
    from PIL import Image

    from localize.formats import read_label_png

    ids = np.array([[0, 1, 2], [255, 1, 0]], np.uint8)
    im = Image.fromarray(ids, mode="P")
    im.putpalette([0, 0, 0, 255, 0, 0, 0, 255, 0] + [128] * (3 * 253))  # VOC-style: colours for display
    im.save(tmp_path / "p.png")
    assert np.array_equal(read_label_png(tmp_path / "p.png", 3), ids)
    Image.fromarray(np.zeros((2, 3, 3), np.uint8)).save(tmp_path / "rgb.png")
    with pytest.raises(FormatError, match=r"rgb\.png: label image has 3 channels \(RGB\)"):
        read_label_png(tmp_path / "rgb.png")
    # greyscale with alpha: the file's 2 channels (OpenCV decodes it as 4)
    Image.fromarray(np.zeros((2, 3, 2), np.uint8), mode="LA").save(tmp_path / "la.png")
    with pytest.raises(FormatError, match=r"la\.png: label image has 2 channels \(LA\), expected a single-channel"):
        read_label_png(tmp_path / "la.png")


def test_maps_and_cameras_built_in_python_are_checked():
    """The API's objects refuse what the readers refuse: float or out-of-range class ids, a field of view
    of 0 or 180 deg and more, a size that is not a positive whole number."""
    lab = np.zeros((4, 5), np.uint8)
    with pytest.raises(ValueError, match=r"SemanticMap.labels: got ndarray float64 of shape \(4, 5\), expected an"):
        SemanticMap(lab.astype(float), 1.0, SAT_CLASSES)
    lab[0, 0] = 7
    with pytest.raises(ValueError, match=r"holds class id 7, expected 0..3 or 255 \(unknown\)"):
        SemanticMap(lab, 1.0, SAT_CLASSES)
    lab[0, 0] = 255
    assert SemanticMap(lab, 1.0, SAT_CLASSES).shape == (4, 5)
    with pytest.raises(ValueError, match=r"meters_per_pixel: got 0.0"):
        SemanticMap(lab, 0.0, SAT_CLASSES)
    for bad in (0.0, -60.0, 180.0, float("nan")):
        with pytest.raises(ValueError, match=r"Camera.hfov_deg: got .*, expected degrees in \(0, 180\)"):
            Camera(128, 128, bad)
    with pytest.raises(ValueError, match=r"Camera.width: got 0, expected a positive whole number"):
        Camera(0, 128, 60.0)
    cam = Camera(np.int64(64), 48, np.float32(60))
    assert type(cam.width) is int and type(cam.hfov_deg) is float and cam.meters_per_pixel(100.0) > 0
    assert SemanticMap(np.full((2, 2), 255, np.uint8), np.int64(2), SAT_CLASSES).meters_per_pixel == 2  # all unknown
    with pytest.raises(ValueError, match=r"classes has duplicate names"):
        SemanticMap(np.zeros((2, 2), np.uint8), 1.0, ("a", "a"))


def test_staged_writes_replace_files_whole_and_sweep_a_killed_runs_scratch(tmp_path):
    """write_staged moves what it wrote into place, removes the stale names it did not write, leaves the
    folder as it was when the write fails, and removes a killed run's scratch folder (over an hour old)
    but not one a running job writes now."""
    import os
    import time

    from localize.formats import write_staged

    (tmp_path / "a.csv").write_text("old a")
    (tmp_path / "gone.json").write_text("an earlier run's")
    killed = tmp_path / ".staged-killed"
    killed.mkdir()
    (killed / "a.csv").write_text("half")
    old = time.time() - 2 * 3600
    os.utime(killed / "a.csv", (old, old))
    os.utime(killed, (old, old))
    busy = tmp_path / ".staged-busy"
    (busy / "rgb").mkdir(parents=True)
    (busy / "rgb" / "000123.png").write_bytes(b"a frame written now")  # a long run writing into a subfolder:
    os.utime(busy / "rgb", (old, old))  # the folders' own times stay old
    os.utime(busy, (old, old))

    def fail(d):
        (d / "a.csv").write_text("new a, unfinished")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_staged(tmp_path, fail, stale=["gone.json"])
    assert (tmp_path / "a.csv").read_text() == "old a" and (tmp_path / "gone.json").exists()
    assert not killed.exists() and busy.exists()
    assert write_staged(tmp_path, lambda d: (d / "a.csv").write_text("new a") and 7, stale=["gone.json"]) == 7
    assert (tmp_path / "a.csv").read_text() == "new a" and not (tmp_path / "gone.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".staged-busy", "a.csv"]


def test_readers_refuse_what_the_formats_do_not_allow(tmp_path):
    """Found by a review of the readers: two files of one frame number (one was dropped by listing order);
    CSV cells Python's float() takes but the format does not ('1_5', non-ASCII digits); poses.csv with
    times going back, a negative altitude or half a pose; indented comments and NaN times in TUM;
    sidecar keys of mixed types (a TypeError)."""
    from localize.formats import csv_number, read_map, write_label_frame, write_map

    d = tmp_path / "labels"
    write_label_frame(d, 1, np.zeros((4, 4), np.uint8))
    write_label_frame(d, 2, np.zeros((4, 4), np.uint8))
    (d / "0000001.png").write_bytes((d / "000001.png").read_bytes())
    with pytest.raises(FormatError, match=r"0000001.png and 000001.png are both frame 1; expected one file per frame"):
        list_label_frames(d)
    for cell in ("1_5", "\u0661\u0662", "0x10"):
        with pytest.raises(FormatError, match="is not a number"):
            csv_number("f.csv", 2, "x", cell)
    assert csv_number("f.csv", 2, "x", " -1.5e3 ") == -1500.0
    head = "frame,t,x,y,alt,yaw,std_xy,converged\n"
    for rows, match in (("0,5.0,1,1,100,0,1,1\n1,2.0,1,1,100,0,1,1\n", r"line 3, column 't'.*increasing"),
                        ("0,0.0,1,1,-100,0,1,1\n", r"line 2, column 'alt'"),
                        ("0,0.0,nan,1,100,0,1,1\n", r"line 2, column 'x'.*a whole pose")):
        (tmp_path / "p.csv").write_text(head + rows)
        with pytest.raises(FormatError, match=match):
            read_poses(tmp_path / "p.csv")
    (tmp_path / "p.tum").write_text("  # an indented comment\n0.0 1 -2 100 0 0 0.7071 0.7071\n")
    assert len(read_tum(tmp_path / "p.tum")) == 1
    traj = Trajectory(np.arange(2), np.ones(2), np.ones(2), np.full(2, 100.0), np.zeros(2), t=np.array([0.0, np.nan]))
    write_tum(tmp_path / "q.tum", traj)
    assert "nan" not in (tmp_path / "q.tum").read_text() and len(read_tum(tmp_path / "q.tum")) == 1
    write_map(tmp_path / "m.png", _map())
    side = tmp_path / "m.yaml"
    side.write_text(side.read_text() + "1: x\nfoo: y\n")
    with pytest.raises(FormatError, match=r"unknown field\(s\) \[1, 'foo'\]"):
        read_map(tmp_path / "m.png")


def test_a_tiff_map_without_georeference_needs_its_scale_and_a_rotated_one_is_measured(tmp_path):
    """A plain TIFF (no CRS, no geotransform) was read at 1 m/px without a word; a rotated geotransform
    without a CRS was measured by its cosine (0.433 m/px for 0.5 m pixels at 30 deg)."""
    rasterio = pytest.importorskip("rasterio")
    from affine import Affine

    lab = _map().labels
    with rasterio.open(tmp_path / "plain.tif", "w", driver="GTiff", height=lab.shape[0], width=lab.shape[1], count=1,
                       dtype="uint8") as ds:
        ds.write(lab, 1)
    (tmp_path / "plain.yaml").write_text(yaml.safe_dump({"classes": list(SAT_CLASSES)}))
    with pytest.raises(FormatError, match=r"plain.tif: a TIFF without a CRS or geotransform.*meters_per_pixel"):
        read_map(tmp_path / "plain.tif")
    rot = Affine.translation(100.0, 200.0) @ Affine.rotation(30.0) @ Affine.scale(0.5, -0.5)
    with rasterio.open(tmp_path / "rot.tif", "w", driver="GTiff", height=lab.shape[0], width=lab.shape[1], count=1,
                       dtype="uint8", transform=rot) as ds:
        ds.write(lab, 1)
    (tmp_path / "rot.yaml").write_text(yaml.safe_dump({"classes": list(SAT_CLASSES)}))
    assert read_map(tmp_path / "rot.tif").meters_per_pixel == pytest.approx(0.5)


def test_an_unreadable_label_png_is_named_as_such(tmp_path, monkeypatch):
    """A file it may not read: OpenCV returned None, which read 'cannot decode (corrupt or not an image)'
    (root here reads every file, so the denied read is simulated)."""
    from pathlib import Path

    from localize.formats import read_label_png, write_label_frame

    p = write_label_frame(tmp_path, 0, np.zeros((4, 4), np.uint8))
    monkeypatch.setattr(Path, "read_bytes", lambda self: (_ for _ in ()).throw(PermissionError(13, "Permission denied")))
    with pytest.raises(FormatError, match=r"000000.png: label image not readable \(permission denied\)"):
        read_label_png(p, 7)


def test_map_rewrite_never_mixes_two_versions(tmp_path, monkeypatch):
    """A failed write keeps the old map whole; a stop between the renames leaves no sidecar (a clear error),
    never new labels read with the old sidecar's classes and scale; no temp file is left in either case."""
    import localize.formats as fm

    old = _map()
    write_map(tmp_path / "m.png", old)
    new = SemanticMap(np.zeros((20, 30), np.uint8), 2.0, SAT_CLASSES[:2])

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fm.os, "fsync", full_disk)
    with pytest.raises(OSError, match="No space") as err:
        write_map(tmp_path / "m.png", new)
    assert err.value.filename == str(tmp_path / "m.png")
    monkeypatch.undo()
    back = read_map(tmp_path / "m.png")
    assert back.meters_per_pixel == old.meters_per_pixel and np.array_equal(back.labels, old.labels)
    assert sorted(f.name for f in tmp_path.iterdir()) == ["m.png", "m.yaml"]

    real_replace, calls = fm.os.replace, []

    def stop_after_first(src, dst):
        if calls:
            raise KeyboardInterrupt
        calls.append(dst)
        real_replace(src, dst)

    monkeypatch.setattr(fm.os, "replace", stop_after_first)
    with pytest.raises(KeyboardInterrupt):
        write_map(tmp_path / "m.png", new)
    monkeypatch.undo()
    assert [Path(c).name for c in calls] == ["m.png"]
    with pytest.raises(FormatError, match=r"missing sidecar \S*/m.yaml"):
        read_map(tmp_path / "m.png")
    assert sorted(f.name for f in tmp_path.iterdir()) == ["m.png"]
    write_map(tmp_path / "m.png", new)
    back = read_map(tmp_path / "m.png")
    assert back.classes == SAT_CLASSES[:2] and back.meters_per_pixel == 2.0


def test_a_full_disk_error_names_the_file(tmp_path, monkeypatch):
    import localize.formats as fm

    def full(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fm.os, "fsync", full)
    with pytest.raises(OSError) as err:
        fm.atomic_write_text(tmp_path / "poses.csv", "frame\n")
    assert err.value.errno == 28 and err.value.filename == str(tmp_path / "poses.csv")
    assert "poses.csv" in str(err.value) and not list(tmp_path.iterdir())


def test_a_read_only_output_folder_is_an_error_before_the_work(tmp_path, monkeypatch):
    """check_writable (make_out_dir, check_map_out and the commands' early checks call it): a folder no file
    can be written in was found only when the first output was written, after the whole run."""
    import os
    import tempfile as tf

    import localize.formats as fm

    real = tf.mkstemp

    def read_only(*a, **k):
        if str(k.get("prefix", "")).startswith(".swapf-write-check-"):
            raise PermissionError(13, "Permission denied")
        return real(*a, **k)

    monkeypatch.setattr(fm.tempfile, "mkstemp", read_only)
    (tmp_path / "ro").mkdir()
    with pytest.raises(FormatError, match=r"ro: --out: cannot write in .*ro \(Permission denied\)"):
        fm.make_out_dir(tmp_path / "ro")
    with pytest.raises(FormatError, match=r"new/sub: --out: cannot write in .*\(Permission denied\)"):
        fm.make_out_dir(tmp_path / "new" / "sub")
    assert not (tmp_path / "new").exists()  # the folder it made for the run is removed again
    with pytest.raises(FormatError, match=r"--out's folder: cannot write in"):
        fm.check_map_out(tmp_path / "ro" / "map.png")
    monkeypatch.undo()
    fm.check_writable(tmp_path / "ro")  # writable: no error, no probe file left
    assert not list((tmp_path / "ro").iterdir())
    if os.geteuid() != 0:  # the real thing (root may write anywhere)
        os.chmod(tmp_path / "ro", 0o555)
        try:
            with pytest.raises(FormatError, match="cannot write in"):
                fm.check_writable(tmp_path / "ro")
        finally:
            os.chmod(tmp_path / "ro", 0o755)


def test_a_failed_geotiff_map_rewrite_keeps_the_old_map_and_its_sidecar(tmp_path, monkeypatch):
    rasterio = pytest.importorskip("rasterio")
    m = _map()
    write_map(tmp_path / "m.tif", m, extra={"source": "the first map"})
    real = rasterio.open

    def full_disk(path, mode="r", *a, **k):
        if mode == "w":
            raise rasterio.errors.RasterioIOError("No space left on device")
        return real(path, mode, *a, **k)

    monkeypatch.setattr(rasterio, "open", full_disk)
    with pytest.raises(rasterio.errors.RasterioIOError):
        write_map(tmp_path / "m.tif", SemanticMap(np.zeros((20, 30), np.uint8), 0.5, SAT_CLASSES))
    monkeypatch.undo()
    assert "the first map" in (tmp_path / "m.yaml").read_text()  # the sidecar was removed before the write
    assert np.array_equal(read_map(tmp_path / "m.tif").labels, m.labels)


def test_atomic_writes_do_not_set_the_process_umask(tmp_path, monkeypatch):
    """Reading the umask means setting it to 0 for a moment: a file another thread (segment-video's
    writer) created meanwhile was world-writable. It is read once, at import."""
    import os
    import stat

    from localize.formats import _UMASK, atomic_write_text

    monkeypatch.setattr(os, "umask", lambda *a: (_ for _ in ()).throw(AssertionError("umask set while writing")))
    atomic_write_text(tmp_path / "a.txt", "x")
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o666 & ~_UMASK


def test_numba_gets_a_cache_folder_where_neither_the_package_nor_home_is_writable(tmp_path, monkeypatch):
    """numba's cache=True kernels raised "no locator available" on import in a read-only install with no
    writable HOME (a container run as another user, a robot's read-only image): localize would not load."""
    import os

    import localize

    ro = tmp_path / "pkg"
    (ro / "swapf").mkdir(parents=True)
    home = tmp_path / "home"
    home.mkdir()
    writable = {str(home)}
    monkeypatch.setattr(os, "access", lambda p, mode: str(p) in writable)
    env = {"XDG_CACHE_HOME": str(tmp_path / "nowhere" / "cache")}
    d = localize._numba_cache_fallback(env, str(ro))
    assert d is not None and "swapf-numba-cache" in d
    assert localize._numba_cache_fallback({**env, "NUMBA_CACHE_DIR": "/x"}, str(ro)) is None  # the user's choice
    assert localize._numba_cache_fallback({"XDG_CACHE_HOME": str(home)}, str(ro)) is None  # numba's own user cache
    writable |= {str(ro), str(ro / "swapf")}
    assert localize._numba_cache_fallback(env, str(ro)) is None  # the package's own __pycache__ folders


def test_paths_that_are_not_utf8_are_read_or_refused_clearly_not_a_crash(tmp_path):
    """A folder whose name is not valid UTF-8 (Latin-1 bytes from an old USB stick or a zip file): Python
    gives it surrogate characters, on which OpenCV's imread, VideoCapture and VideoWriter crashed the process
    (SIGSEGV). Label images are now read through Python's bytes; videos get a clear error."""
    import os

    import numpy as np

    from localize.formats import read_label_png, write_png
    from pipelines.video import VideoFileWriter, probe_video

    name = os.fsdecode(b"caf" + bytes([0xE9]) + b" flight")
    assert "\udce9" in name  # a surrogate escape: not encodable as UTF-8
    d = tmp_path / name
    d.mkdir()
    lab = np.arange(12, dtype=np.uint8).reshape(3, 4) % 3
    write_png(d / "000000.png", lab)
    assert np.array_equal(read_label_png(d / "000000.png"), lab)
    (d / "v.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(64))
    with pytest.raises(FormatError, match="not valid UTF-8"):
        probe_video(d / "v.mp4")
    with pytest.raises(FormatError, match="not valid UTF-8"):
        VideoFileWriter(d / "out.mp4", (4, 4), 10.0)


def test_the_numba_fallback_cache_is_a_folder_only_this_user_can_write(tmp_path, monkeypatch):
    """numba unpickles its cache's index files: a predictable /tmp folder another user created first (or
    can write to) would run their code. The per-user folder is used only when it is ours and closed."""
    import os
    import stat
    import tempfile

    import localize

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    d = localize._private_temp_dir("swapf-t")
    st = os.lstat(d)
    assert d == str(tmp_path / f"swapf-t-{os.getuid()}") and st.st_uid == os.getuid() and not st.st_mode & 0o077
    assert localize._private_temp_dir("swapf-t") == d  # reused
    os.chmod(d, 0o777)  # opened to others (or made by someone else): not trusted, a fresh private one instead
    d2 = localize._private_temp_dir("swapf-t")
    assert d2 != d and not os.lstat(d2).st_mode & 0o077 and stat.S_ISDIR(os.lstat(d2).st_mode)
    (tmp_path / f"swapf-u-{os.getuid()}").symlink_to(tmp_path)  # a planted link: not followed
    assert localize._private_temp_dir("swapf-u") != str(tmp_path / f"swapf-u-{os.getuid()}")


def test_a_geotiff_map_is_not_written_through_a_planted_temp_symlink(tmp_path):
    """The GeoTIFF map's temp name was fixed (.map.tif.tmp): a symlink planted there made write_map write
    the map over the file it points to. The temp file is now made fresh (mkstemp)."""
    pytest.importorskip("rasterio")
    from localize.formats import SemanticMap, read_map, write_map

    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    (tmp_path / ".map.tif.tmp").symlink_to(victim)
    smap = SemanticMap(np.ones((8, 10), np.uint8), 0.5, ("a", "b"), "EPSG:32640", (500000.0, 0.5, 0.0, 2770000.0, 0.0, -0.5))
    write_map(tmp_path / "map.tif", smap)
    assert victim.read_text() == "keep me" and not (tmp_path / "map.tif").is_symlink()
    assert np.array_equal(read_map(tmp_path / "map.tif").labels, smap.labels)


def test_a_geotiff_larger_than_the_image_pixel_limit_is_refused_before_it_is_read(tmp_path, monkeypatch):
    """rasterio reads a GeoTIFF of any declared size (a 1.8 MB sparse file asked for 37 GB: security review);
    maps and satellite GeoTIFFs now get OpenCV's pixel limit, checked from the header."""
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import from_origin

    from localize.formats import read_map
    from pipelines.segment_map import read_geo_image

    monkeypatch.setenv("OPENCV_IO_MAX_IMAGE_PIXELS", "1000")
    for name, count in (("map.tif", 1), ("sat.tif", 3)):
        with rasterio.open(tmp_path / name, "w", driver="GTiff", height=40, width=50, count=count, dtype="uint8",
                           crs="EPSG:32640", transform=from_origin(500000.0, 2770000.0, 1.0, 1.0)) as ds:
            ds.write(np.zeros((count, 40, 50), np.uint8))
            ds.update_tags(classes="a,b")
    with pytest.raises(FormatError, match=r"map.tif: map GeoTIFF of 50 x 40 pixels is too large to read"):
        read_map(tmp_path / "map.tif")
    with pytest.raises(FormatError, match=r"sat.tif: GeoTIFF of 50 x 40 pixels is too large"):
        read_geo_image(tmp_path / "sat.tif")
    monkeypatch.setenv("OPENCV_IO_MAX_IMAGE_PIXELS", "2000")
    assert read_map(tmp_path / "map.tif").labels.shape == (40, 50)


def test_staged_writes_accept_an_older_versions_folder_and_survive_a_kill_after_the_moves(tmp_path, monkeypatch):
    """The manifest of staged folders (review of this change): a folder an older swapf wrote has none, and its
    dataset was refused on a rerun; and a run killed after moving its folders in but before writing the
    manifest locked the next run out. Marker files identify an older run's folder; the manifest is written
    before the moves."""
    import localize.formats as fm

    def write(stage):
        (stage / "images").mkdir()
        (stage / "images" / "0.png").write_bytes(b"new")
        (stage / "index.csv").write_text("new\n")

    old = tmp_path / "old"  # an older version's dataset: its markers, no manifest
    (old / "images").mkdir(parents=True)
    (old / "images" / "0.png").write_bytes(b"old")
    (old / "index.csv").write_text("old\n")
    (old / "classes.yaml").write_text("classes: [a]\n")
    with pytest.raises(FormatError, match="not one an earlier swapf run wrote here"):
        fm.write_staged(old, write, stale=("images", "index.csv"))  # no markers given: refused
    fm.write_staged(old, write, stale=("images", "index.csv"), markers=("classes.yaml", "index.csv"))
    assert (old / "images" / "0.png").read_bytes() == b"new"
    new = tmp_path / "new"
    new.mkdir()
    real = fm.atomic_write_text
    calls = []

    def kill_after_moves(path, text):
        calls.append(path)
        if len(calls) == 2:  # the manifest due after the moves: the run dies before it is written
            raise KeyboardInterrupt
        real(path, text)

    monkeypatch.setattr(fm, "atomic_write_text", kill_after_moves)
    with pytest.raises(KeyboardInterrupt):
        fm.write_staged(new, write, stale=("images", "index.csv"))
    monkeypatch.setattr(fm, "atomic_write_text", real)
    fm.write_staged(new, write, stale=("images", "index.csv"))  # the next run is not locked out
    assert (new / "images" / "0.png").read_bytes() == b"new"
