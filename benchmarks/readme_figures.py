"""Regenerate the README's map pictures (docs/images/) from the current code (not a test).

    .venv/bin/python benchmarks/readme_figures.py [--datasets DIR]     # default: $SONARSLAM_DATASETS

Maps the simulated thesis hallway (seed 0) with every back-end, and the real logs (Crazyflie ToF:
rice, olsson-demo; Udacity 8-sonar Pioneer-style log) with the graph back-end; each picture is the
map.png of `sonarslam map`, shrunk by keeping the darkest pixel of each block so thin walls stay.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from sonarslam.evaluation.datasets import default_datasets_root

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "images"


def shrink(src: Path, dst: Path, max_px: int = 520) -> None:
    a = np.asarray(Image.open(src).convert("L"))
    k = max(1, int(np.ceil(max(a.shape) / max_px)))
    h, w = (a.shape[0] // k) * k, (a.shape[1] // k) * k
    b = a[:h, :w].reshape(h // k, k, w // k, k).min(axis=(1, 3))
    dst.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(b).save(dst, optimize=True)


def sonarslam(*args: str) -> None:
    exe = str(Path(sys.executable).with_name("sonarslam"))
    subprocess.run([exe, *args], check=True, stdout=subprocess.DEVNULL)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--datasets", type=Path, default=default_datasets_root())
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        sonarslam("simulate", "thesis-hallway", "-o", str(d / "run.mcap"), "--seed", "0")
        for b in ("odometry", "thesis", "graph"):
            sonarslam("map", str(d / "run.mcap"), "--backend", b, "-o", str(d / b))
            shrink(d / b / "map.png", OUT / f"hallway-{b}.png")
        cfg = d / "udacity.yaml"
        cfg.write_text("grid: {cell_size_m: 0.05}\nsonar_model: {model_max_range_m: 4.0}\n")
        real = [("rice", a.datasets / "sparse_tof_crazyflie" / "rice.log", []),
                ("olsson-demo", a.datasets / "sparse_tof_crazyflie" / "olsson-demo.log", []),
                ("udacity", a.datasets / "sonar_udacity_pioneer8" / "measurement.txt", ["-c", str(cfg)])]
        for name, path, extra in real:
            if not path.exists():
                print(f"skipped {name}: {path} is absent")
                continue
            for b in ("odometry", "graph"):
                sonarslam("map", str(path), "--backend", b, "-o", str(d / f"{name}-{b}"), *extra)
                shrink(d / f"{name}-{b}" / "map.png", OUT / f"{name}-{b}.png")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
