"""Exports of shard directories to the layouts existing models train on.

`zju_l5` writes the ZJU-L5 layout of DELTAR (Li et al., ECCV 2022), which DELTAR, DEPTHOR and
CFPNet read: one HDF5 file per frame plus a `data.json` split list.
"""

from .zju_l5 import ExportReport, export_zju_l5, parse_split, zone_boxes

__all__ = ["ExportReport", "export_zju_l5", "parse_split", "zone_boxes"]
