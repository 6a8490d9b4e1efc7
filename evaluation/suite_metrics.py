"""The table of every number a suite reports: key, label, group, which way is better, format.

``evaluation.scoring`` and ``evaluation.isolation`` fill these keys; ``evaluation.report`` lays them out.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional


@dataclass(frozen=True)
class MetricDef:
    key: str
    label: str
    group: str
    better: Optional[str]     # "low", "high" or None (no best)
    fmt: str = "{:.3f}"


METRICS: tuple[MetricDef, ...] = (
    MetricDef("ate_rmse_m", "ATE RMSE [m]", "trajectory", "low"),
    MetricDef("ate_max_m", "ATE max [m]", "trajectory", "low"),
    MetricDef("rpe_1m_trans_m", "RPE 1 m, translation RMSE [m]", "trajectory", "low"),
    MetricDef("rpe_1m_rot_deg", "RPE 1 m, rotation RMSE [deg]", "trajectory", "low", "{:.2f}"),
    MetricDef("rpe_5m_trans_m", "RPE 5 m, translation RMSE [m]", "trajectory", "low"),
    MetricDef("rpe_5m_rot_deg", "RPE 5 m, rotation RMSE [deg]", "trajectory", "low", "{:.2f}"),
    MetricDef("rel_trans_mean_m", "relation error, translation mean [m]", "relations", "low", "{:.4f}"),
    MetricDef("rel_trans_std_m", "relation error, translation std [m]", "relations", None, "{:.4f}"),
    MetricDef("rel_rot_mean_deg", "relation error, rotation mean [deg]", "relations", "low", "{:.2f}"),
    MetricDef("rel_rot_std_deg", "relation error, rotation std [deg]", "relations", None, "{:.2f}"),
    MetricDef("rel_n", "relations scored", "relations", None, "{:.0f}"),
    MetricDef("rel_n_outside", "relations outside the estimate's time span", "relations", None, "{:.0f}"),
    MetricDef("loop_precision", "loop precision (true / scored accepted, relations reference)", "loops", "high"),
    MetricDef("loop_recall", "loop recall (overlapping submap pairs found)", "loops", "high"),
    MetricDef("loop_recall_in_reach", "loop recall of the queries with an overlapping pair in their window", "loops",
              "high"),
    MetricDef("loops_accepted", "loop factors accepted", "loops", None, "{:.0f}"),
    MetricDef("loops_false_accepted", "loop factors accepted but false", "loops", "low", "{:.0f}"),
    MetricDef("map_precision", "map precision (1 cell)", "map", "high"),
    MetricDef("map_recall", "map recall (1 cell)", "map", "high"),
    MetricDef("map_f1", "map F1 (1 cell)", "map", "high"),
    MetricDef("map_nearest_truth_m", "mean distance, map wall -> nearest true wall [m]", "map", "low", "{:.3f}"),
    MetricDef("map_nearest_map_m", "mean distance, true wall -> nearest map wall [m]", "map", "low", "{:.3f}"),
    MetricDef("map_cross_entropy", "cross-entropy on observed cells [nats]", "map", "low"),
    MetricDef("map_coverage", "coverage of true walls", "map", "high"),
    MetricDef("readings_used", "readings used", "cost", None, "{:.0f}"),
    MetricDef("time_total_s", "wall time, total [s]", "cost", "low", "{:.2f}"),
    MetricDef("readings_per_s", "readings per second", "cost", "high", "{:.0f}"),
    MetricDef("peak_rss_mb", "peak memory (worker RSS) [MB]", "cost", "low", "{:.0f}"),
    MetricDef("peak_rss_delta_mb", "peak memory added by the run [MB]", "cost", "low", "{:.0f}"),
    MetricDef("tracemalloc_peak_mb", "peak traced memory (tracemalloc) [MB]", "cost", "low", "{:.0f}"),
    MetricDef("rss_start_mb", "worker memory at the start of the run [MB]", "cost", None, "{:.0f}"),
)
METRIC_BY_KEY = {m.key: m for m in METRICS}
# keys whose values vary from run to run (everything else is deterministic)
NONDETERMINISTIC_PREFIXES = ("time_", "readings_per_s", "peak_rss", "tracemalloc")
