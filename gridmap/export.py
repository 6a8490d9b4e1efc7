"""Map export: ROS map_server YAML + trinary PGM, and a PNG image; and the map_server loader.

The functions that build outputs are pure (they return bytes, text or arrays); ``pipeline`` writes the
files atomically (``pipeline.outputs.write_map_server``). ``load_map_server`` is a thin reader for round
trips and evaluation.

map_server conventions (REFERENCE.md): binary PGM P5, free 254, occupied 0, unknown 205, the image's top
row is the highest y; YAML ``image``, ``resolution`` [m/pixel], ``origin`` [x, y, yaw] of the lower-left
pixel, ``negate: 0``, ``occupied_thresh: 0.65``, ``free_thresh: 0.196`` (a 205 pixel reloads as
occ = 50/255 = 0.19608 > 0.196: unknown; with 0.25 it would reload as free), ``mode: trinary``.
"""
from __future__ import annotations

from pathlib import Path


import numpy as np
import yaml

from .grid import OccupancyGrid
from sonarslam.errors import SonarslamError

PGM_FREE = 254
PGM_OCCUPIED = 0
PGM_UNKNOWN = 205
OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.196


class MapFormatError(SonarslamError):
    """A map_server YAML or PGM breaks a rule; the message names the file and the field."""


def trinary_to_pgm_bytes(trinary: np.ndarray) -> bytes:
    """Binary PGM (P5, maxval 255) of an int8 (ny, nx) trinary map (100 occ, 0 free, -1 unknown).

    Row 0 of ``trinary`` is the lowest y; the PGM's first row is the highest y, so rows are flipped.
    """
    t = np.asarray(trinary)
    if t.ndim != 2:
        raise ValueError(f"trinary map must be 2-D, got shape {t.shape}")
    bad = ~np.isin(t, (-1, 0, 100))
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise ValueError(f"trinary map value {t[r, c]} at row {r}, column {c}: must be -1, 0 or 100")
    ny, nx = t.shape
    img = np.full(t.shape, PGM_UNKNOWN, dtype=np.uint8)
    img[t == 0] = PGM_FREE
    img[t == 100] = PGM_OCCUPIED
    header = f"P5\n{nx} {ny}\n255\n".encode("ascii")
    return header + np.ascontiguousarray(img[::-1]).tobytes()


def map_yaml_text(image: str, resolution_m: float, origin_xy: tuple[float, float]) -> str:
    """The map_server YAML for a trinary map whose lower-left pixel corner is at ``origin_xy``."""
    d = {
        "image": image,
        "mode": "trinary",
        "resolution": float(resolution_m),
        "origin": [float(origin_xy[0]), float(origin_xy[1]), 0.0],
        "negate": 0,
        "occupied_thresh": OCCUPIED_THRESH,
        "free_thresh": FREE_THRESH,
    }
    return yaml.safe_dump(d, sort_keys=False, default_flow_style=None)


def to_map_server(grid: OccupancyGrid, image: str = "map.pgm", occupied_prob: float = 0.7,
                  free_prob: float = 0.3) -> tuple[bytes, str]:
    """(PGM bytes, YAML text) of ``grid`` thresholded at ``occupied_prob`` / ``free_prob``."""
    if grid.empty:
        raise ValueError("cannot export an empty grid (no reading was mapped)")
    tri = grid.thresholded(occupied_prob, free_prob)
    return trinary_to_pgm_bytes(tri), map_yaml_text(image, grid.cell_size_m, grid.origin_xy)


def png_image(grid: OccupancyGrid) -> np.ndarray:
    """uint8 (ny, nx) grey image, top row = highest y: 255 (1 - p), unknown cells mid grey (205 like the PGM).

    Shows the evidence, not only the threshold: a weak wall is light grey, a strong one black.
    """
    if grid.empty:
        raise ValueError("cannot render an empty grid")
    p = grid.probability()
    img = np.round(255.0 * (1.0 - p)).astype(np.uint8)
    img[~grid.known()] = PGM_UNKNOWN
    return np.ascontiguousarray(img[::-1])


def png_bytes(image: np.ndarray) -> bytes:
    """PNG file bytes of a uint8 grey (H, W) or RGB (H, W, 3) image (Pillow)."""
    import io

    from PIL import Image

    a = np.asarray(image)
    if a.dtype != np.uint8 or a.ndim not in (2, 3):
        raise ValueError(f"png_bytes needs a uint8 (H, W) or (H, W, 3) image, got {a.dtype} {a.shape}")
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG")
    return buf.getvalue()


# --- loading ----------------------------------------------------------------------------------------

def parse_pgm(data: bytes, source: str = "pgm") -> np.ndarray:
    """uint8 (H, W) image of a binary PGM (P5, maxval <= 255), first row = top of the image."""
    tokens: list[bytes] = []
    pos = 0
    n = len(data)
    while len(tokens) < 4:
        while pos < n and data[pos:pos + 1].isspace():
            pos += 1
        if pos < n and data[pos:pos + 1] == b"#":
            while pos < n and data[pos:pos + 1] not in (b"\n", b"\r"):
                pos += 1
            continue
        start = pos
        while pos < n and not data[pos:pos + 1].isspace() and data[pos:pos + 1] != b"#":
            pos += 1
        if start == pos:
            raise MapFormatError(f"{source}: truncated PGM header (got {len(tokens)} of 4 fields)")
        tokens.append(data[start:pos])
    if tokens[0] != b"P5":
        raise MapFormatError(f"{source}: magic {tokens[0]!r} is not P5 (binary PGM)")
    try:
        w, h, maxval = (int(t) for t in tokens[1:])
    except ValueError:
        raise MapFormatError(f"{source}: PGM width/height/maxval {tokens[1:]} are not integers") from None
    if w <= 0 or h <= 0 or not 0 < maxval <= 255:
        raise MapFormatError(f"{source}: PGM needs width, height > 0 and 0 < maxval <= 255, "
                             f"got {w} x {h}, maxval {maxval}")
    pos += 1  # exactly one whitespace byte after maxval
    body = data[pos:pos + w * h]
    if len(body) != w * h:
        raise MapFormatError(f"{source}: PGM pixel data has {len(body)} bytes, {w} x {h} = {w * h} needed")
    img = np.frombuffer(body, dtype=np.uint8).reshape(h, w)
    if maxval != 255:
        img = np.round(img.astype(float) * 255.0 / maxval).astype(np.uint8)
    return img


def parse_map_yaml(text: str, source: str = "map.yaml") -> dict:
    """The fields of a map_server YAML, checked (origin has exactly 3 values, thresholds in [0, 1])."""
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise MapFormatError(f"{source}: not valid YAML: {e}") from None
    if not isinstance(d, dict):
        raise MapFormatError(f"{source}: the top level must be a mapping")
    for key in ("image", "resolution", "origin", "occupied_thresh", "free_thresh"):
        if key not in d:
            raise MapFormatError(f"{source}: missing key {key!r}")
    if not isinstance(d["origin"], list) or len(d["origin"]) != 3:
        raise MapFormatError(f"{source}: key origin must be [x, y, yaw] (3 values), got {d['origin']!r}")
    if not float(d["resolution"]) > 0:
        raise MapFormatError(f"{source}: key resolution must be > 0, got {d['resolution']}")
    for key in ("occupied_thresh", "free_thresh"):
        if not 0.0 <= float(d[key]) <= 1.0:
            raise MapFormatError(f"{source}: key {key} must be in [0, 1], got {d[key]}")
    mode = d.get("mode", "trinary")
    if mode != "trinary":
        raise MapFormatError(f"{source}: key mode {mode!r}: only trinary maps are supported")
    return d


def trinary_from_image(img: np.ndarray, occupied_thresh: float, free_thresh: float,
                       negate: int = 0) -> np.ndarray:
    """map_server's trinary loading: occ = (255 - v)/255 (v/255 if negate); > occ thresh -> 100,
    < free thresh -> 0, else -1. Returns int8 with row 0 = lowest y (the image's bottom row)."""
    v = np.asarray(img, dtype=float)
    occ = v / 255.0 if negate else (255.0 - v) / 255.0
    out = np.full(v.shape, -1, dtype=np.int8)
    out[occ > occupied_thresh] = 100
    out[occ < free_thresh] = 0
    return out[::-1].copy()


def load_map_server(yaml_path: str | Path) -> tuple[np.ndarray, float, tuple[float, float, float]]:
    """(trinary int8 (ny, nx) with row 0 = lowest y, resolution [m], origin (x, y, yaw)) of a map_server map."""
    yp = Path(yaml_path)
    if not yp.exists():
        raise MapFormatError(f"map YAML {yp} does not exist")
    d = parse_map_yaml(yp.read_text(), str(yp))
    ip = Path(d["image"])
    if not ip.is_absolute():
        ip = yp.parent / ip
    if not ip.exists():
        raise MapFormatError(f"{yp}: key image: {ip} does not exist")
    img = parse_pgm(ip.read_bytes(), str(ip))
    tri = trinary_from_image(img, float(d["occupied_thresh"]), float(d["free_thresh"]), int(d.get("negate", 0)))
    o = d["origin"]
    return tri, float(d["resolution"]), (float(o[0]), float(o[1]), float(o[2]))


