"""The comparison report of a suite run: REPORT/index.html, results.json, results.csv, figures.

Layout of REPORT/ (every link in index.html is relative, so the folder opens from disk and can be moved)::

    index.html                 overview table, then per log: maps side by side, trajectories, error over
                               distance, the table of every metric (best per row marked), the configs used
    results.json               every number of the page (NaN/inf -> null), the suite, the memory method
    results.csv                one row per (log, back-end), the same numbers (floats written with repr)
    img/<log>-maps.png         the back-ends' maps side by side (matplotlib, Agg)
    img/<log>-trajectories.png trajectories over the ground truth (or alone, without one)
    img/<log>-error.png        error over distance travelled
    runs/<log>/<backend>/      map.png (the grid as exported), trajectory.tum, config.yaml

Everything is rendered in memory and each file is written atomically; index.html is written last, so a
folder with an index.html is complete.
"""
from __future__ import annotations

import csv
import html
import io
import math
import platform
import time
from pathlib import Path
from typing import Any, Optional

import numpy as np
import yaml

from sonarslam.pipeline.outputs import atomic_write_bytes, atomic_write_text, json_text, tum_text
from sonarslam.pipeline.run import output_grid

from .report_figures import colour, error_figure, maps_figure, trajectories_figure
from .suite import LogResult, SuiteResult
from .suite_metrics import METRIC_BY_KEY, METRICS, MetricDef



# --- numbers -------------------------------------------------------------------------------------------
def _num(v: Any) -> Optional[float]:
    if v is None or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def metric_keys(result: SuiteResult) -> list[str]:
    """Metric keys present in any run: the declared ones in their order, then the rest sorted."""
    present = {k for lg in result.logs for r in lg.runs for k in r.metrics}
    declared = [m.key for m in METRICS if m.key in present]
    return declared + sorted(present - set(declared))


def metric_def(key: str) -> MetricDef:
    if key in METRIC_BY_KEY:
        return METRIC_BY_KEY[key]
    if key.startswith("time_") and key.endswith("_s"):
        return MetricDef(key, f"wall time, {key[5:-2].replace('_', ' ')} [s]", "cost", None, "{:.2f}")
    if key.endswith("_mb"):
        return MetricDef(key, key.replace("_", " ").replace(" mb", " [MB]"), "cost", None, "{:.0f}")
    return MetricDef(key, key.replace("_", " "), "other", None, "{:.4g}")


def best_backends(values: dict[str, Optional[float]], better: Optional[str]) -> set[str]:
    """The back-ends with the best value of a row (ties all marked); none with fewer than two values."""
    vals = {b: v for b, v in values.items() if v is not None}
    if better is None or len(vals) < 2:
        return set()
    target = min(vals.values()) if better == "low" else max(vals.values())
    return {b for b, v in vals.items() if v == target}


def results_dict(result: SuiteResult, files: Optional[dict[tuple[str, str], dict[str, str]]] = None) -> dict:
    s = result.suite
    keys = metric_keys(result)
    logs = []
    for lg in result.logs:
        logs.append({
            "name": lg.spec.name, "status": lg.status, "message": lg.message, "notes": list(lg.notes),
            "source": lg.spec.describe(), "description": lg.spec.description, "info": lg.info,
            "runs": [{"backend": r.backend, "status": r.status, "message": r.message, "notes": list(r.notes),
                      "metrics": r.metrics, "timings_s": r.timings_s, "overrides": r.overrides,
                      "files": (files or {}).get((lg.spec.name, r.backend), {})} for r in lg.runs],
        })
    return {
        "suite": {"name": s.name, "source": s.source, "description": s.description,
                  "datasets_root": str(s.datasets_root), "backends": list(s.backends)},
        "memory_method": result.memory_method,
        "elapsed_s": result.elapsed_s,
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "cpus": _cpu_count()},
        "metrics": {k: {"label": metric_def(k).label, "group": metric_def(k).group,
                        "better": metric_def(k).better} for k in keys},
        "logs": logs,
    }


def _cpu_count() -> Optional[int]:
    import os
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count()


def _csv_value(v: Any) -> str:
    f = _num(v)
    if f is None:
        return "" if (v is None or isinstance(v, float)) else str(v)
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    return repr(f)


def results_csv(result: SuiteResult) -> str:
    """One row per (log, back-end), skipped logs included (with their back-ends and no numbers)."""
    keys = metric_keys(result)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["log", "backend", "log_status", "run_status", "message"] + keys)
    for lg in result.logs:
        if lg.runs:
            for r in lg.runs:
                msg = "; ".join(x for x in [r.message] + r.notes if x)
                w.writerow([lg.spec.name, r.backend, lg.status, r.status, msg]
                           + [_csv_value(r.metrics.get(k)) for k in keys])
        else:
            for b in lg.spec.backends:
                w.writerow([lg.spec.name, b, lg.status, "", lg.message] + [""] * len(keys))
    return buf.getvalue()


# --- HTML ----------------------------------------------------------------------------------------------
CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:0;color:#222;background:#f6f7f9}
header{background:#22303c;color:#fff;padding:18px 32px}
header h1{margin:0 0 4px 0;font-size:22px} header p{margin:2px 0;color:#c9d3dc;font-size:13px}
main{padding:8px 32px 40px 32px;max-width:1500px}
section{background:#fff;border-radius:8px;box-shadow:0 1px 3px rgba(0,0,0,.08);padding:14px 22px;margin:18px 0}
h2{font-size:18px;margin:6px 0} h3{font-size:14px;margin:14px 0 6px 0;color:#445}
.meta{color:#667;font-size:13px;margin:2px 0 8px 0}
table{border-collapse:collapse;font-size:13px;margin:6px 0}
th,td{padding:4px 10px;border-bottom:1px solid #e5e8ec;text-align:right}
th:first-child,td:first-child{text-align:left}
thead th{background:#eef1f4;position:sticky;top:0}
td.best{background:#e3f4e1;font-weight:600} td.best::after{content:" \\2605";color:#3a8f3a}
tr.group td{background:#fafbfc;color:#889;font-size:11px;text-transform:uppercase;letter-spacing:.05em;text-align:left}
.figs img{max-width:100%;height:auto;border:1px solid #e5e8ec;border-radius:4px;margin:4px 0}
.row{display:flex;flex-wrap:wrap;gap:14px} .row>div{flex:1 1 420px}
.status{display:inline-block;padding:1px 8px;border-radius:10px;font-size:12px;font-weight:600}
.ok{background:#e3f4e1;color:#2d6b2d} .skipped{background:#fff3d6;color:#8a6100} .failed{background:#fde2e1;color:#a12622}
details{margin:6px 0} summary{cursor:pointer;color:#336;font-size:13px}
pre{background:#f4f5f7;padding:8px;border-radius:4px;font-size:12px;overflow:auto;max-height:420px}
.note{color:#8a6100;font-size:13px} a{color:#2b5d9b}
nav a{margin-right:12px;font-size:13px}
"""


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _fmt(v: Any, d: MetricDef) -> str:
    f = _num(v)
    if f is None:
        return "&ndash;"
    if d.fmt in ("{:.3f}", "{:.4f}") and 0 < abs(f) < 0.01:
        return _e(f"{f:.2g}")            # 0.00041 rather than 0.000
    try:
        return _e(d.fmt.format(f))
    except (ValueError, TypeError):
        return _e(f"{f:.4g}")


def _headline(lg: LogResult) -> Optional[str]:
    keys = ("rel_trans_mean_m", "ate_rmse_m", "map_f1")
    for k in keys:
        if any(_num(r.metrics.get(k)) is not None for r in lg.runs):
            return k
    return None


def _overview(result: SuiteResult) -> str:
    backends = list(result.suite.backends)
    rows = []
    for lg in result.logs:
        name = f'<a href="#log-{_e(lg.spec.name)}">{_e(lg.spec.name)}</a>'
        if lg.status != "ok":
            rows.append(f"<tr><td>{name}</td><td><span class='status {lg.status}'>{lg.status}</span></td>"
                        f"<td colspan='{len(backends)}' style='text-align:left'>{_e(lg.message)}</td></tr>")
            continue
        k = _headline(lg)
        by = {r.backend: r for r in lg.runs}
        cells = []
        if k is None:
            d = METRIC_BY_KEY["time_total_s"]
            vals = {b: _num(by[b].metrics.get(d.key)) if b in by else None for b in backends}
            label = "(no ground truth) " + d.label
        else:
            d = metric_def(k)
            vals = {b: _num(by[b].metrics.get(k)) if b in by else None for b in backends}
            label = d.label
        best = best_backends(vals, d.better)
        for b in backends:
            if b in by and by[b].status != "ok":
                cells.append("<td><span class='status failed'>failed</span></td>")
            else:
                cells.append(f"<td class='{'best' if b in best else ''}'>{_fmt(vals[b], d)}</td>")
        rows.append(f"<tr><td>{name}</td><td style='text-align:left'>{_e(label)}</td>{''.join(cells)}</tr>")
    head = "".join(f"<th style='color:{colour(result, b)}'>{_e(b)}</th>" for b in backends)
    return (f"<table><thead><tr><th>log</th><th style='text-align:left'>headline metric</th>{head}</tr></thead>"
            f"<tbody>{''.join(rows)}</tbody></table>")


def _metric_table(result: SuiteResult, lg: LogResult) -> str:
    runs = lg.runs
    keys = [k for k in metric_keys(result) if any(_num(r.metrics.get(k)) is not None for r in runs)
            and k not in ("rss_start_mb",)]
    head = "".join(f"<th style='color:{colour(result, r.backend)}'>{_e(r.backend)}</th>" for r in runs)
    body = []
    group = None
    for k in keys:
        d = metric_def(k)
        if d.group != group:
            group = d.group
            body.append(f"<tr class='group'><td colspan='{len(runs) + 1}'>{_e(group)}</td></tr>")
        vals = {r.backend: _num(r.metrics.get(k)) for r in runs if r.status == "ok"}
        best = best_backends(vals, d.better)
        tds = "".join(f"<td class='{'best' if r.backend in best else ''}'>"
                      f"{_fmt(r.metrics.get(k), d) if r.status == 'ok' else 'failed'}</td>" for r in runs)
        body.append(f"<tr><td title='{_e(k)}'>{_e(d.label)}</td>{tds}</tr>")
    return f"<table><thead><tr><th>metric</th>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _configs(lg: LogResult, files: dict) -> str:
    parts = []
    for r in lg.runs:
        over = {k: v for k, v in r.overrides.items() if k != "backend"}
        link = files.get((lg.spec.name, r.backend), {}).get("config")
        link_html = f" &middot; <a href='{_e(link)}'>config.yaml</a>" if link else ""
        parts.append(
            f"<details><summary>{_e(r.backend)}: overrides "
            f"{_e(yaml.safe_dump(over, default_flow_style=True).strip()) if over else '(none: the defaults)'}"
            f"{link_html}</summary><pre>{_e(yaml.safe_dump(r.config, sort_keys=False))}</pre></details>")
    return "<details><summary><b>configs used</b></summary>" + "".join(parts) + "</details>"


def _log_section(result: SuiteResult, lg: LogResult, imgs: dict[str, str], files: dict) -> str:
    name = lg.spec.name
    out = [f"<section id='log-{_e(name)}'><h2>{_e(name)} <span class='status {lg.status}'>{lg.status}</span></h2>"]
    out.append(f"<p class='meta'>{_e(lg.spec.describe())}"
               + (f" &mdash; {_e(lg.spec.description)}" if lg.spec.description else "") + "</p>")
    if lg.status != "ok":
        out.append(f"<p class='note'>{_e(lg.message)}</p></section>")
        return "".join(out)
    i = lg.info
    facts = [f"ring {i.get('ring')} ({i.get('sensors')} sensors)", f"{i.get('readings')} readings",
             f"{i.get('duration_s', 0):.0f} s", f"odometry path {i.get('odometry_path_m', 0):.1f} m",
             "ground truth" if i.get("ground_truth") else "no ground truth"]
    if i.get("relations"):
        facts.append(f"relations {i.get('relations')} ({i.get('relations_total', '?')})")
    facts.append(f"loaded in {i.get('time_load_s', 0):.1f} s")
    out.append(f"<p class='meta'>{_e(' · '.join(facts))}</p>")
    for note in lg.notes + [f"{r.backend}: {x}" for r in lg.runs for x in ([r.message] if r.message else []) + r.notes]:
        out.append(f"<p class='note'>{_e(note)}</p>")
    out.append("<div class='figs'>")
    if "maps" in imgs:
        out.append(f"<h3>maps</h3><img src='{_e(imgs['maps'])}' alt='maps of {_e(name)}'>")
    out.append("<div class='row'>")
    if "trajectories" in imgs:
        out.append(f"<div><h3>trajectories</h3><img src='{_e(imgs['trajectories'])}' alt='trajectories'></div>")
    if "error" in imgs:
        out.append(f"<div><h3>error over distance</h3><img src='{_e(imgs['error'])}' alt='error over distance'></div>")
    out.append("</div></div>")
    out.append("<h3>metrics</h3>" + _metric_table(result, lg))
    links = []
    for r in lg.runs:
        f = files.get((name, r.backend), {})
        if f:
            links.append(f"{_e(r.backend)}: " + ", ".join(f"<a href='{_e(v)}'>{_e(Path(v).name)}</a>"
                                                        for k, v in f.items()))
    if links:
        out.append("<p class='meta'>files: " + " &middot; ".join(links) + "</p>")
    out.append(_configs(lg, files))
    out.append("</section>")
    return "".join(out)


def render_html(result: SuiteResult, imgs: dict[str, dict[str, str]], files: dict) -> str:
    s = result.suite
    n_runs = sum(len(lg.runs) for lg in result.logs)
    skipped = sum(lg.status == "skipped" for lg in result.logs)
    nav = "".join(f"<a href='#log-{_e(lg.spec.name)}'>{_e(lg.spec.name)}</a>" for lg in result.logs)
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>sonarslam compare: {_e(s.name)}</title><style>{CSS}</style></head><body>",
        f"<header><h1>sonarslam compare &mdash; {_e(s.name)}</h1>",
        f"<p>{_e(s.description)}</p>" if s.description else "",
        f"<p>{len(result.logs)} logs ({skipped} skipped), back-ends {_e(', '.join(s.backends))}, {n_runs} runs "
        f"in {result.elapsed_s:.0f} s &middot; suite {_e(s.source)} &middot; generated "
        f"{_e(time.strftime('%Y-%m-%d %H:%M'))}</p>",
        "<p><a style='color:#fff' href='results.json'>results.json</a> &middot; "
        "<a style='color:#fff' href='results.csv'>results.csv</a></p></header><main>",
        f"<section><h2>overview</h2><p class='meta'>Best per row marked &#9733;. Lower is better for errors, "
        f"time and memory; higher for precision, recall, F1, coverage and throughput.</p>{_overview(result)}"
        f"<nav>{nav}</nav></section>",
    ]
    for lg in result.logs:
        parts.append(_log_section(result, lg, imgs.get(lg.spec.name, {}), files))
    parts.append(f"<section><h2>how these numbers were measured</h2><p class='meta'>"
                 f"ATE: RMSE of position after the best SE(2) alignment (rotation + translation, no scale) of the "
                 f"estimate onto the ground truth. RPE: relative pose error over 1 m and 5 m of travelled distance. "
                 f"Relation error: Kuemmerle et al. 2009, mean &plusmn; std over the relation file, the estimate "
                 f"interpolated at the relation stamps. Map: occupied cells (p &gt; occupied threshold) against the "
                 f"simulator's wall raster with a 1-cell tolerance. Memory: {_e(result.memory_method)}. "
                 f"Wall time: the back-end's own stage timings.</p></section>")
    parts.append("</main></body></html>\n")
    return "".join(parts)


def write_report(result: SuiteResult, out_dir: str | Path) -> Path:
    """Render and write the report; returns the path of index.html."""
    from sonarslam.gridmap import export
    from sonarslam.pipeline.config import Config, dump_config
    out = Path(out_dir)
    blobs: dict[str, bytes] = {}
    imgs: dict[str, dict[str, str]] = {}
    files: dict[tuple[str, str], dict[str, str]] = {}
    for lg in result.logs:
        if lg.status != "ok":
            continue
        name = lg.spec.name
        mine: dict[str, str] = {}
        for kind, fn in (("maps", maps_figure), ("trajectories", trajectories_figure), ("error", error_figure)):
            png = fn(result, lg)
            if png is not None:
                rel = f"img/{name}-{kind}.png"
                blobs[rel] = png
                mine[kind] = rel
        imgs[name] = mine
        for r in lg.runs:
            if r.status != "ok":
                continue
            base = f"runs/{name}/{r.backend}"
            f: dict[str, str] = {}
            if r.grid is not None and not r.grid.empty:
                blobs[f"{base}/map.png"] = export.png_bytes(export.png_image(output_grid(r.grid)))
                f["map"] = f"{base}/map.png"
            blobs[f"{base}/trajectory.tum"] = tum_text(r.t, r.poses).encode()
            f["trajectory"] = f"{base}/trajectory.tum"
            blobs[f"{base}/config.yaml"] = dump_config(Config.model_validate(r.config)).encode()
            f["config"] = f"{base}/config.yaml"
            files[(name, r.backend)] = f
    page = render_html(result, imgs, files)
    js = json_text(results_dict(result, files))
    cs = results_csv(result)
    out.mkdir(parents=True, exist_ok=True)
    for rel, data in blobs.items():
        atomic_write_bytes(out / rel, data)
    atomic_write_text(out / "results.json", js)
    atomic_write_text(out / "results.csv", cs)
    atomic_write_text(out / "index.html", page)
    return out / "index.html"
