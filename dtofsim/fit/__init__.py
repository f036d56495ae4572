"""Fit a sensor profile to real captures (`dtofsim sensors fit`): readers, statistics, fit, report."""

from .logs import FORMATS, LogError, ZoneLog, read_log
from .stats import BinStats, bin_edges, bin_stats, robust_sigma

__all__ = ["FORMATS", "BinStats", "LogError", "ZoneLog", "bin_edges", "bin_stats", "read_log", "robust_sigma"]
