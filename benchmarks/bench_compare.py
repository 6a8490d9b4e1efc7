"""Run the `real` suite (or read its results.json) and print the README's results table.

    .venv/bin/python benchmarks/bench_compare.py [-o REPORT/] [--backend graph ...] [--datasets DIR]
    .venv/bin/python benchmarks/bench_compare.py --results REPORT/results.json     # table only

The table: for intel, aces and fr079 through the ``pioneer-front8`` virtual ring (5 m cap), the Kuemmerle
relation error (translation mean +- std [m], rotation mean +- std [deg]) of each back-end, next to the
published figures of ../shared/docs/REFERENCE.md ("Anchors"). Also prints the wall time of the whole suite
and of each run (target: the whole ``real`` suite < 10 min on a 2-core machine).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

# Published relation errors, translational mean +- std [m] (rotational [deg] where known), transcribed
# from ../shared/docs/REFERENCE.md, section "Anchors" (Kuemmerle et al. 2009; sparse-gslam, IROS 2022).
ANCHORS = {
    "intel": {"GMapping (laser)": "0.070 ± 0.083", "sparse-gslam, 11 beams, 5 m": "0.0848 ± 0.1151 (2.32 ± 2.37°)",
              "GMapping, 30 beams": "0.114 ± 0.227 (2.28°)"},
    "aces": {"GMapping (laser)": "0.060 ± 0.049", "sparse-gslam, 11 beams, 5 m": "0.0455 ± 0.0492 (1.16 ± 1.44°)",
             "GMapping, 30 beams": "0.104 ± 0.284 (1.33°)"},
    "fr079": {"GMapping (laser)": "0.061 ± 0.044", "sparse-gslam, 11 beams, 5 m": "-", "GMapping, 30 beams": "-"},
}
LOGS = ("intel", "aces", "fr079")


def table(results: dict) -> str:
    backends = results["suite"]["backends"]
    logs = {lg["name"]: lg for lg in results["logs"]}
    anchor_cols = list(next(iter(ANCHORS.values())))
    head = ["log"] + [f"{b} (pioneer-front8)" for b in backends] + anchor_cols
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in LOGS:
        lg = logs.get(name)
        cells = [name]
        for b in backends:
            r = next((r for r in (lg or {}).get("runs", []) if r["backend"] == b), None)
            if lg is None or lg["status"] != "ok":
                cells.append(lg["status"] if lg else "not in suite")
            elif r is None or r["status"] != "ok":
                cells.append("failed" if r else "-")
            else:
                m = r["metrics"]
                if m.get("rel_trans_mean_m") is None:
                    cells.append("no relations")
                else:
                    cells.append(f"{m['rel_trans_mean_m']:.3f} ± {m['rel_trans_std_m']:.3f} "
                                 f"({m['rel_rot_mean_deg']:.2f} ± {m['rel_rot_std_deg']:.2f}°)")
        cells += [ANCHORS[name][c] for c in anchor_cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def timings(results: dict) -> str:
    out = [f"whole suite: {results['elapsed_s']:.0f} s on {results['machine']['cpus']} CPU(s)"]
    for lg in results["logs"]:
        if lg["status"] != "ok":
            out.append(f"  {lg['name']:20s} {lg['status']}: {lg['message']}")
            continue
        runs = ", ".join(f"{r['backend']} {r['metrics'].get('time_total_s') or float('nan'):.1f} s"
                         f" / +{r['metrics'].get('peak_rss_delta_mb') or float('nan'):.0f} MB"
                         if r["status"] == "ok" else f"{r['backend']} FAILED" for r in lg["runs"])
        out.append(f"  {lg['name']:20s} load {lg['info'].get('time_load_s', 0):.1f} s; {runs}")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="real")
    ap.add_argument("-o", "--output", type=Path, default=Path("real-report"))
    ap.add_argument("--results", type=Path, help="print the table of an existing results.json, run nothing")
    ap.add_argument("--backend", action="append")
    ap.add_argument("--log", action="append")
    ap.add_argument("--datasets", type=Path)
    args = ap.parse_args()
    if args.results is None:
        from sonarslam.cli.compare import compare
        last = [""]

        def progress(done: int, total: int, stage: str) -> None:
            head = stage.split(":")[0]
            if head != last[0]:
                last[0] = head
                print(f"[{time.strftime('%H:%M:%S')}] {done}/{total} {head}", file=sys.stderr, flush=True)
        compare(args.suite, args.output, args.backend, args.log, args.datasets, progress,
                lambda m: print(m, file=sys.stderr, flush=True))
        args.results = args.output / "results.json"
    results = json.loads(args.results.read_text())
    print(table(results))
    print()
    print(timings(results))


if __name__ == "__main__":
    main()
