"""map_server export against a hand-made golden file, the loader, round trips, PNG."""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import yaml

from sonarslam.gridmap import (MapFormatError, OccupancyGrid, load_map_server, parse_pgm, png_bytes, png_image,
                               to_map_server, trinary_from_image)
from sonarslam.pipeline.outputs import write_map_server

DATA = Path(__file__).parent / "data"

# The golden 4 x 3 map (tests/data/map_4x3.pgm, .yaml), written by hand with printf, not by the exporter.
# Log-odds, row 0 = lowest y, element [0, 0] at global cell (i0, j0) = (-2, 1), cell 0.05 m:
#   row 2 (top):    [ 0.0,  3.0, -3.0, -0.5]
#   row 1:          [-3.0, -3.0,  0.5,  0.0]
#   row 0 (bottom): [ 3.0, -3.0,  0.0,  3.0]
# Thresholds 0.7 / 0.3 are log-odds +-0.8473: 3.0 -> occupied -> pixel 0; -3.0 -> free -> 254;
# 0, +-0.5 -> unknown -> 205. The PGM's first row is the highest y:
#   205 0 254 205 / 254 254 205 205 / 0 254 205 0   (octal \315 \000 \376 ...)
# after the header "P5\n4 3\n255\n". origin = (i0 c, j0 c) = (-0.1, 0.05).
LOGODDS = np.array([[3.0, -3.0, 0.0, 3.0],
                    [-3.0, -3.0, 0.5, 0.0],
                    [0.0, 3.0, -3.0, -0.5]])


def golden_grid() -> OccupancyGrid:
    return OccupancyGrid.from_logodds(LOGODDS, offset=(-2, 1), cell_size_m=0.05)


def test_export_matches_golden_files():
    pgm, text = to_map_server(golden_grid(), "map_4x3.pgm", occupied_prob=0.7, free_prob=0.3)
    assert pgm == (DATA / "map_4x3.pgm").read_bytes()
    assert text == (DATA / "map_4x3.yaml").read_text()
    d = yaml.safe_load(text)
    assert d["origin"] == [-0.1, 0.05, 0.0] and d["negate"] == 0 and d["mode"] == "trinary"


def test_loader_reads_golden_files_by_map_server_rules():
    tri, res, origin = load_map_server(DATA / "map_4x3.yaml")
    assert res == 0.05 and origin == (-0.1, 0.05, 0.0)
    # back to row 0 = lowest y: occupied 100, free 0, unknown -1
    assert tri.tolist() == [[100, 0, -1, 100], [0, 0, -1, -1], [-1, 100, 0, -1]]


def test_round_trip_through_files(tmp_path):
    rng = np.random.default_rng(3)
    g = OccupancyGrid.from_logodds(rng.normal(0, 2, (17, 23)) * (rng.random((17, 23)) > 0.3),
                                   offset=(-40, 7), cell_size_m=0.035)
    write_map_server(g, tmp_path / "out" / "map.yaml", 0.7, 0.3, png_path=tmp_path / "out" / "map.png")
    tri, res, origin = load_map_server(tmp_path / "out" / "map.yaml")
    np.testing.assert_array_equal(tri, g.thresholded(0.7, 0.3))
    assert res == 0.035 and origin[:2] == pytest.approx(g.origin_xy)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["map.pgm", "map.png", "map.yaml"]


def test_unknown_pixel_reloads_as_unknown_only_with_0196():
    # 205 -> occ = 50/255 = 0.19608: not < 0.196 (unknown), but < 0.25 (would be free: Nav2 PR #5278)
    img = np.array([[205]], dtype=np.uint8)
    assert trinary_from_image(img, 0.65, 0.196)[0, 0] == -1
    assert trinary_from_image(img, 0.65, 0.25)[0, 0] == 0
    assert trinary_from_image(np.array([[254, 0]], dtype=np.uint8), 0.65, 0.196).tolist() == [[0, 100]]


def test_png_image_orientation_and_bytes():
    g = golden_grid()
    img = png_image(g)
    assert img.shape == (3, 4) and img.dtype == np.uint8
    assert img[0, 1] == np.round(255 * (1 - 1 / (1 + np.exp(-3.0))))   # top row = highest y
    assert img[0, 0] == 205                                              # unknown
    from PIL import Image
    back = np.asarray(Image.open(io.BytesIO(png_bytes(img))))
    np.testing.assert_array_equal(back, img)


def test_bad_maps_raise_with_the_field(tmp_path):
    with pytest.raises(MapFormatError, match="P5"):
        parse_pgm(b"P2\n1 1\n255\n0")
    with pytest.raises(MapFormatError, match="bytes"):
        parse_pgm(b"P5\n4 3\n255\n\x00\x00")
    with pytest.raises(MapFormatError, match="truncated"):
        parse_pgm(b"P5\n4")
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 0.05\norigin: [0, 0]\n"
                                     "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    with pytest.raises(MapFormatError, match="origin"):
        load_map_server(tmp_path / "m.yaml")
    with pytest.raises(ValueError, match="empty"):
        to_map_server(OccupancyGrid(0.05))


def test_failed_export_writes_nothing(tmp_path):
    with pytest.raises(ValueError):
        write_map_server(OccupancyGrid(0.05), tmp_path / "map.yaml")
    assert list(tmp_path.iterdir()) == []
