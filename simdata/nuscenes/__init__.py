"""The nuScenes format both ways: `export` writes a synthetic dataset as a folder that nuscenes-devkit opens
and the peers' loaders read; `reader` reads any nuScenes-format folder (the real dataset or an export) as
samples with SimBEVDataset's keys. `schema` holds what both sides must agree on (tables, tokens, frames).

    from simdata.nuscenes import NuScenesDataset, export_nuscenes

The names are imported on first use (PEP 562).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from simdata.exports import lazy_exports

if TYPE_CHECKING:
    from simdata.nuscenes.export import export_nuscenes
    from simdata.nuscenes.reader import NuScenesDataset, TargetRule

_HOME = {"NuScenesDataset": "simdata.nuscenes.reader", "TargetRule": "simdata.nuscenes.reader",
         "export_nuscenes": "simdata.nuscenes.export"}  # fmt: skip
__all__ = ["NuScenesDataset", "TargetRule", "export_nuscenes"]  # = sorted(_HOME)

__getattr__ = lazy_exports("simdata.nuscenes", _HOME)
