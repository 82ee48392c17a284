"""One entry point for both kinds of dataset folder: one made by `fiptr generate` (a manifest.json) or one in
nuScenes format (a version folder with the tables: the real dataset, or `fiptr export-nuscenes`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from simdata.config import DatasetConfig
from simdata.storage import MANIFEST, DatasetError


def dataset_kind(root: str | Path) -> str:
    """The kind of folder, "simbev" or "nuscenes", from what it holds; DatasetError naming it otherwise."""
    from simdata.nuscenes.reader import is_nuscenes_folder

    root = Path(root)
    if (root / MANIFEST).is_file():
        return "simbev"
    if is_nuscenes_folder(root):
        return "nuscenes"
    raise DatasetError(f"{root}: neither a dataset made by `fiptr generate` (no {MANIFEST}) nor a nuScenes-format "
                       "folder (no version folder with sample.json)")  # fmt: skip


def open_dataset(root: str | Path, split: str, *, config: DatasetConfig | None = None, verify: bool = True,
                 **kwargs: Any) -> Any:  # fmt: skip
    """SimBEVDataset or NuScenesDataset of `split` (kwargs: cameras, augment, seed). `config` is used by a
    nuScenes folder that is not an export (grid, window, image size); a generated dataset has its own."""
    if dataset_kind(root) == "simbev":
        from simdata.dataset import SimBEVDataset

        return SimBEVDataset(root, split, verify=verify, **kwargs)
    from simdata.nuscenes.reader import NuScenesDataset

    return NuScenesDataset(root, split, config=config, **kwargs)
