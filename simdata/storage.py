"""The on-disk format: one compressed .npz shard per episode, a manifest.json, atomic writes and checksums.

A shard stores the per-frame camera arrays (`FRAME_KEYS`: images, depth, camera instance ids) one member per
frame, `images.0007.npy` for frame 7, because a zip member is read and inflated on its own: a training sample
decodes the 3 frames it uses, not the episode's 40 (format version 1 kept one member per array, ~18 MB of
inflating per sample at `small`; benchmarks.loader_speed). Everything else is one member per array.

Shards are written byte-deterministically (fixed zip timestamps, fixed member order), so the same seed and
config give the same SHA-256. Every write goes to a temporary name in the same folder and is renamed when
whole, so a crash never leaves a partial file under a real name.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any, TypedDict, cast

import numpy as np

FORMAT_NAME = "fiptr-simbev"
FORMAT_VERSION = 2
FRAME_KEYS = ("images", "depth", "camera_instance")  # [F, ...] arrays stored one member per frame
MANIFEST = "manifest.json"
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


class DatasetError(Exception):
    """A dataset on disk is missing, corrupt or of another format; the message names the file."""


class EpisodeRecord(TypedDict):
    """One episode of a manifest: its shard `file` (relative to the dataset folder), checksum and sizes."""

    index: int
    seed: int
    scenario: str
    split: str  # "train", "val" or "test"
    file: str
    sha256: str
    bytes: int
    frames: int
    boxes: int
    end_reason: str


class Manifest(TypedDict):
    """manifest.json: what a dataset holds (read_manifest checks it). `config` is simdata.config.to_dict of the
    DatasetConfig it was generated with; `versions` the packages that generated it."""

    format: str
    format_version: int
    preset: str | None
    base_seed: int
    config: dict[str, Any]
    versions: dict[str, str]
    counts: dict[str, Any]  # episodes, frames, boxes, bytes; samples per split
    episodes: list[EpisodeRecord]


def _atomic_target(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


@contextmanager
def atomic_file(path: Path) -> Iterator[Path]:
    """A temporary name beside `path` for the block to write; renamed over `path` when the block ends, removed
    when it fails, so `path` is always whole or absent. An OS error (a full disk, a read-only folder) names
    `path`, not the temporary name, and writes that name no file at all."""
    path = Path(path)
    tmp = _atomic_target(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as e:
        if e.filename is None or str(e.filename) == str(tmp):
            raise OSError(e.errno, e.strerror or str(e), str(path)) from e
        raise
    finally:
        with suppress(OSError):  # a read-only folder fails the unlink too, and then no temporary file exists
            tmp.unlink(missing_ok=True)


def write_npz_atomic(path: Path, arrays: dict[str, np.ndarray], compresslevel: int = 1) -> str:
    """Write arrays as a deflated .npz with deterministic bytes; return the file's SHA-256.

    zlib level 1: flat-shaded images compress 8x at 1.6 ms per 96 x 256 frame; level 6 saves 15 % of the
    bytes at 2.6 times the time, which would make compression a third of the generation cost.
    """
    with atomic_file(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=compresslevel) as zf:
            for name, arr in arrays.items():
                info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH)
                info.compress_type = zipfile.ZIP_DEFLATED
                # ZipFile.open(ZipInfo) ignores the archive's level; the attribute is private before 3.13
                setattr(info, "compress_level" if hasattr(info, "compress_level") else "_compresslevel", compresslevel)
                info.external_attr = 0o644 << 16
                with zf.open(info, "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, np.require(arr, requirements="C"), allow_pickle=False)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        digest = sha256_file(tmp)
    return digest


def write_shard(path: Path, arrays: dict[str, np.ndarray]) -> str:
    """Write an episode's arrays as a shard (`FRAME_KEYS` split into one member per frame); its SHA-256."""
    members: dict[str, np.ndarray] = {}
    for name, arr in arrays.items():
        if name in FRAME_KEYS:
            members.update((_frame_member(name, t), frame) for t, frame in enumerate(arr))
        else:
            members[name] = arr
    return write_npz_atomic(path, members)


def _frame_member(key: str, t: int) -> str:
    return f"{key}.{t:04d}"


def write_json_atomic(path: Path, obj: Any) -> None:
    write_text_atomic(path, json.dumps(obj, indent=1, sort_keys=False) + "\n")


def write_text_atomic(path: Path, text: str) -> None:
    """Write text under a temporary name in the same folder, fsync, then rename over `path`."""
    write_bytes_atomic(path, text.encode())


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write bytes under a temporary name in the same folder, fsync, then rename over `path`."""
    with atomic_file(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def dataset_digest(manifest: Manifest) -> str:
    """SHA-256 of what a dataset holds: each episode's file, split and shard checksum (not when or where it was
    generated), so the same seed and config give the same digest wherever the bytes are the same: with the same
    packages on any x86 CPU with AVX2, whose BLAS kernels the generator pins (simdata.blas, docs/conventions.md)."""
    held = [(e["file"], e["split"], e["sha256"]) for e in manifest["episodes"]]
    return hashlib.sha256(json.dumps(held).encode()).hexdigest()


SPLITS = ("train", "val", "test")
_HEX = set("0123456789abcdef")


def resolve_inside(root: Path, name: Any, *, source: Path, entry: str) -> Path:
    """`root / name` for a file name read from `source` (a manifest), refused with DatasetError unless it stays
    inside `root`: a relative name without '..', whose resolved path (symlinks followed) lies under root's.

    A dataset is downloaded and shared, so every recorded path is hostile until this says otherwise.
    """
    if not isinstance(name, str) or not name.strip():
        raise DatasetError(f"{source}: {entry} is {name!r}, expected a file name inside {root}")
    rel = PurePosixPath(name)
    if rel.is_absolute() or PureWindowsPath(name).is_absolute() or "\\" in name or ".." in rel.parts:
        raise DatasetError(f"{source}: {entry} {name!r} is not a relative path inside {root} (absolute, or '..')")
    path = Path(root) / rel
    if not path.resolve().is_relative_to(Path(root).resolve()):
        raise DatasetError(f"{source}: {entry} {name!r} resolves outside {root} (through a symlink)")
    return path


def episode_path(root: Path, record: EpisodeRecord) -> Path:
    """The shard file of a manifest's episode record, inside `root` (resolve_inside)."""
    entry = f"episode {record.get('index')!r}'s file"
    return resolve_inside(root, record.get("file"), source=Path(root) / MANIFEST, entry=entry)


def check_episode_records(episodes: Any, root: Path, source: Path) -> None:
    """The schema of a manifest's `episodes`: a list of records whose index, file, sha256, split and frames
    the code reads have the right types and ranges, every file inside `root`; DatasetError names the entry."""
    if not isinstance(episodes, list):
        raise DatasetError(f"{source}: field 'episodes' is {type(episodes).__name__}, expected a list of records")
    for k, rec in enumerate(episodes):
        where = f"episodes[{k}]"
        if not isinstance(rec, dict):
            raise DatasetError(f"{source}: {where} is {type(rec).__name__}, expected an object")
        for key, ok, expected in (
            ("index", lambda v: type(v) is int and v >= 0, "an integer >= 0"),
            ("frames", lambda v: type(v) is int and v >= 1, "an integer >= 1"),
            ("split", lambda v: v in SPLITS, f"one of {', '.join(SPLITS)}"),
            ("sha256", lambda v: isinstance(v, str) and len(v) == 64 and set(v) <= _HEX, "64 hex digits"),
        ):
            if not ok(rec.get(key)):
                raise DatasetError(f"{source}: {where}.{key} is {rec.get(key)!r}, expected {expected}")
        resolve_inside(root, rec.get("file"), source=source, entry=f"{where}.file")


def read_manifest(root: Path) -> Manifest:
    """Load and validate DIR/manifest.json; raise DatasetError naming what is wrong."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise DatasetError(f"{path}: no manifest; is {root} a dataset made by `fiptr generate`?")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(manifest, dict):
        raise DatasetError(f"{path}: expected a JSON object, got {type(manifest).__name__}")
    if manifest.get("format") != FORMAT_NAME:
        raise DatasetError(f"{path}: field 'format' is {manifest.get('format')!r}, expected {FORMAT_NAME!r}")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise DatasetError(
            f"{path}: field 'format_version' is {manifest.get('format_version')!r}, this fiptr reads version "
            f"{FORMAT_VERSION}; regenerate the dataset with this version: `fiptr generate --out NEW_DIR --preset "
            f"{manifest.get('preset') or 'PRESET'}` (and the --set flags it was made with, in its field 'config')"
        )
    for key in ("config", "episodes"):
        if key not in manifest:
            raise DatasetError(f"{path}: missing field {key!r}")
    check_episode_records(manifest["episodes"], Path(root), path)
    return cast(Manifest, manifest)  # its shape was checked above


def verify_shard(root: Path, record: EpisodeRecord) -> Path:
    """Check that an episode's shard exists and matches its manifest checksum; return its path."""
    path = episode_path(root, record)
    if not path.is_file():
        raise DatasetError(f"{path}: shard of episode {record['index']} is missing")
    digest = sha256_file(path)
    if digest != record["sha256"]:
        raise DatasetError(
            f"{path}: SHA-256 {digest[:12]}... does not match the manifest's {record['sha256'][:12]}...; "
            "the shard is corrupt or was changed (regenerate it)"
        )
    return path


def load_shard(
    path: Path, keys: tuple[str, ...] | None = None, frames: Sequence[int] | None = None
) -> dict[str, np.ndarray]:
    """Arrays of one shard (all, or only `keys`), decompressed; an unreadable shard raises DatasetError.

    A `FRAME_KEYS` array comes back as [len(frames), ...] with only those frames read (all frames when
    `frames` is None); the other arrays whole.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            counts = {k: sum(1 for m in z.files if m.startswith(k + ".")) for k in FRAME_KEYS}
            framed = {k for k, n in counts.items() if n}
            held = [m for m in z.files if m.split(".", 1)[0] not in framed] + sorted(framed)
            missing = [k for k in keys or () if k not in held]
            if missing:
                raise DatasetError(f"{path}: shard has no array {missing[0]!r}")
            out = {}
            for k in keys or held:
                if k not in framed:  # a whole array (a frame key written whole is sliced like one)
                    out[k] = z[k] if frames is None or k not in FRAME_KEYS else z[k][list(frames)]
                    continue
                wanted = range(counts[k]) if frames is None else frames
                bad = [t for t in wanted if not 0 <= t < counts[k]]
                if bad:
                    raise DatasetError(f"{path}: frame {bad[0]} of {k!r} asked for, the shard holds {counts[k]}")
                out[k] = np.stack([z[_frame_member(k, t)] for t in wanted])
            return out
    except (OSError, ValueError, KeyError, IndexError, zipfile.BadZipFile, EOFError) as e:
        raise DatasetError(f"{path}: cannot read shard ({e})") from e
