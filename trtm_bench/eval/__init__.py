"""Evaluation: the paper's reconstruction metrics (Eq. 9-12, Table 1), coverage and silhouette
similarity for manipulation, bootstrap intervals, and the evaluation of a checkpoint per source."""

from __future__ import annotations

from trtm_bench.eval.bootstrap import Interval, bootstrap_mean, bootstrap_paired_difference
from trtm_bench.eval.metrics import (METRICS, UNITS, chamfer_mm, coverage, flag_error, keypoint_metrics,
                                     position_error_mm, silhouette_error, silhouette_similarity, t_loss,
                                     vertex_metrics)

__all__ = [
    "METRICS", "UNITS", "flag_error", "position_error_mm", "vertex_metrics", "keypoint_metrics",
    "silhouette_error", "chamfer_mm", "t_loss", "coverage", "silhouette_similarity",
    "Interval", "bootstrap_mean", "bootstrap_paired_difference",
]
