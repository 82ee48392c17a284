"""simdata: a synthetic surround-camera BEV dataset generated from highway-env rollouts.

    from simdata import DATA_PRESETS, SimBEVDataset, collate, generate_dataset
    generate_dataset(DATA_PRESETS["tiny"], Path("data/tiny"))
    loader = DataLoader(SimBEVDataset("data/tiny", "train"), batch_size=4, collate_fn=collate)

Generation runs in spawned worker processes (with the BLAS kernels pinned, simdata.blas), and so does the
nuScenes export where this process runs other kernels, so a script calls generate_dataset and export_nuscenes
under `if __name__ == "__main__":`. The names are imported on first use (PEP 562): generation
workers import simdata and must not pay for torch, which the dataset needs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from simdata.exports import lazy_exports

if TYPE_CHECKING:
    from simdata.config import DATA_PRESETS, DatasetConfig
    from simdata.dataset import SimBEVDataset, collate
    from simdata.generate import generate_dataset
    from simdata.geometry import BEVGrid

_HOME = {"SimBEVDataset": "simdata.dataset", "collate": "simdata.dataset", "BEVGrid": "simdata.geometry",
         "DatasetConfig": "simdata.config", "DATA_PRESETS": "simdata.config",
         "generate_dataset": "simdata.generate"}  # fmt: skip
__all__ = [
    "BEVGrid",
    "DATA_PRESETS",
    "DatasetConfig",
    "SimBEVDataset",
    "collate",
    "generate_dataset",
]  # = sorted(_HOME)

__getattr__ = lazy_exports("simdata", _HOME)
