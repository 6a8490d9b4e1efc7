"""What a Foxglove user sees, drawn headless from the messages the viewer sent (``--record-view FILE.mcap``).

    python -m sonarslam.pipeline.live.snapshot view.mcap view.png [--at-fraction 0.6]

The map grid, the corrected trajectory, the loop closures (green kept, red switched off) and the current
pose, each the last message of its topic at the chosen point of the session (by log time; 1.0: the end),
in the ``map`` frame seen from above, as the layout's 3D panel shows them; and the status text beside.
"""
from __future__ import annotations

import argparse
import base64
import json
from pathlib import Path

import numpy as np

from .foxglove_viewer import TOPICS


def last_messages(mcap_path: str | Path, at_fraction: float = 1.0) -> dict[str, dict]:
    """{topic: the last decoded JSON message at or before ``at_fraction`` of the session's log time span
    (measured between the first and the last message)}."""
    from mcap.reader import make_reader
    msgs: list[tuple[int, str, bytes]] = []
    with open(mcap_path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.message_encoding == "json":      # not /map (CDR); /map_grid is the same map
                msgs.append((message.log_time, channel.topic, message.data))
    if not msgs:
        return {}
    t0, t1 = msgs[0][0], msgs[-1][0]
    cut = t0 + at_fraction * (t1 - t0)
    out: dict[str, dict] = {}
    for t, topic, data in msgs:
        if t <= cut:
            out[topic] = json.loads(data)
    return out


def draw(messages: dict[str, dict], png_path: str | Path, title: str = "sonarslam live") -> None:
    """The messages as one PNG (matplotlib, no display)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax, side) = plt.subplots(1, 2, figsize=(11, 7), gridspec_kw={"width_ratios": [3, 1]})
    g = messages.get(TOPICS["grid"])
    if g is not None:
        cells = np.frombuffer(base64.b64decode(g["data"]), dtype="<f4")
        nx = g["column_count"]
        prob = cells.reshape(-1, nx)
        c = g["cell_size"]["x"]
        x0, y0 = g["pose"]["position"]["x"], g["pose"]["position"]["y"]
        ax.imshow(1.0 - prob, origin="lower", cmap="gray", vmin=0, vmax=1,
                  extent=(x0, x0 + nx * c, y0, y0 + prob.shape[0] * c), interpolation="nearest")
    tr = messages.get(TOPICS["poses"])
    if tr is not None and tr["poses"]:
        xy = np.array([[p["position"]["x"], p["position"]["y"]] for p in tr["poses"]])
        ax.plot(xy[:, 0], xy[:, 1], color="#1f77b4", lw=1.2, label="corrected trajectory")
    sc = messages.get(TOPICS["scene"])
    if sc is not None:
        for e in sc["entities"]:
            for line in e["lines"]:
                p = line["points"]
                col = line["color"]
                ax.plot([p[0]["x"], p[1]["x"]], [p[0]["y"], p[1]["y"]], color=(col["r"], col["g"], col["b"]), lw=1.0)
    ps = messages.get(TOPICS["pose"])
    if ps is not None:
        q = ps["pose"]
        yaw = 2.0 * np.arctan2(q["orientation"]["z"], q["orientation"]["w"])
        ax.arrow(q["position"]["x"], q["position"]["y"], 0.8 * np.cos(yaw), 0.8 * np.sin(yaw), width=0.12,
                 color="#d62728", length_includes_head=True)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (map)")
    ax.set_ylabel("y [m] (map)")
    ax.set_title(title)
    side.axis("off")
    st = messages.get(TOPICS["status"])
    if st is not None:
        keys = ("state", "submaps", "nodes", "loop_closures_accepted", "loop_closures_rejected", "input_time_s",
                "lag_s", "readings")
        txt = "\n".join(f"{k}: {st[k]:.2f}" if isinstance(st.get(k), float) else f"{k}: {st.get(k)}" for k in keys)
        txt += "\nfactors:\n" + "\n".join(f"  {k}: {v}" for k, v in sorted(st.get("factors", {}).items()))
        side.text(0.0, 1.0, "/status\n" + txt, va="top", family="monospace", fontsize=9)
    fig.tight_layout()
    fig.savefig(png_path, dpi=90)
    plt.close(fig)


def main() -> None:  # pragma: no cover - a docs helper
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("mcap")
    ap.add_argument("png")
    ap.add_argument("--at-fraction", type=float, default=1.0)
    ap.add_argument("--title", default="sonarslam live")
    a = ap.parse_args()
    draw(last_messages(a.mcap, a.at_fraction), a.png, a.title)


if __name__ == "__main__":  # pragma: no cover
    main()
