"""The tables of a nuScenes-format folder as a reader needs them: loaded, checked and indexed by token.

A folder is downloaded and shared, so its tables are hostile until checked: every field the reader uses must
be there with the right type and length, and every token it follows must name a record. A table that fails
gives a DatasetError naming the file, the record and the field; file names are checked when they are opened
(storage.resolve_inside).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from simdata.storage import DatasetError, resolve_inside

TABLES = ("scene", "sample", "sample_data", "ego_pose", "calibrated_sensor", "sensor", "sample_annotation",
          "instance", "category", "log", "map")  # fmt: skip


def _text(v: Any) -> bool:
    return isinstance(v, str)


def _numbers(n: int, nonzero: bool = False) -> Callable[[Any], bool]:
    def check(v: Any) -> bool:
        ok = isinstance(v, list) and len(v) == n and all(type(x) in (int, float) and math.isfinite(x) for x in v)
        return ok and (not nonzero or any(x != 0 for x in v))

    return check


def _count(v: Any) -> bool:
    return type(v) is int and v >= 0


def _texts(v: Any) -> bool:
    return isinstance(v, list) and all(isinstance(x, str) for x in v)


def _intrinsic(v: Any) -> bool:
    return v == [] or (isinstance(v, list) and len(v) == 3 and all(_numbers(3)(row) for row in v))


# table -> field -> (check, what is expected); optional fields are checked when present
FIELDS: dict[str, dict[str, tuple[Callable[[Any], bool], str]]] = {
    "scene": {"name": (_text, "a name"), "log_token": (_text, "a token"), "first_sample_token": (_text, "a token")},
    "sample": {"timestamp": (_count, "microseconds"), "next": (_text, "a token or ''")},
    "sample_data": {
        "sample_token": (_text, "a token"),
        "ego_pose_token": (_text, "a token"),
        "calibrated_sensor_token": (_text, "a token"),
        "is_key_frame": (lambda v: type(v) is bool, "a bool"),
        "filename": (_text, "a file name"),
    },  # fmt: skip
    "ego_pose": {
        "translation": (_numbers(3), "3 numbers"),
        "rotation": (_numbers(4, True), "a quaternion (w, x, y, z)"),
    },
    "calibrated_sensor": {
        "sensor_token": (_text, "a token"),
        "translation": (_numbers(3), "3 numbers"),
        "rotation": (_numbers(4, True), "a quaternion (w, x, y, z)"),
        "camera_intrinsic": (_intrinsic, "a 3 x 3 matrix or []"),
    },  # fmt: skip
    "sensor": {"channel": (_text, "a channel name")},
    "sample_annotation": {
        "sample_token": (_text, "a token"),
        "instance_token": (_text, "a token"),
        "translation": (_numbers(3), "3 numbers"),
        "size": (_numbers(3), "3 numbers (w, l, h)"),
        "rotation": (_numbers(4, True), "a quaternion (w, x, y, z)"),
        "prev": (_text, "a token or ''"),
        "next": (_text, "a token or ''"),
    },  # fmt: skip
    "instance": {"category_token": (_text, "a token")},
    "category": {"name": (_text, "a name")},
    "log": {},
    "map": {"filename": (_text, "a file name"), "log_tokens": (_texts, "a list of tokens")},
}
OPTIONAL = {
    "sample_annotation": {"visibility_token": (lambda v: v in ("", "1", "2", "3", "4"), "one of '1'..'4'"),
                          "num_lidar_pts": (_count, "an integer >= 0"), "num_radar_pts": (_count, "an integer >= 0")},
    "log": {"location": (_text, "a name")},
}  # fmt: skip
# table, field, table it names ('' allowed where the field ends a chain)
LINKS = (
    ("scene", "log_token", "log", False), ("scene", "first_sample_token", "sample", False),
    ("sample", "next", "sample", True),
    ("sample_data", "sample_token", "sample", False), ("sample_data", "ego_pose_token", "ego_pose", False),
    ("sample_data", "calibrated_sensor_token", "calibrated_sensor", False),
    ("calibrated_sensor", "sensor_token", "sensor", False),
    ("sample_annotation", "sample_token", "sample", False), ("sample_annotation", "instance_token", "instance", False),
    ("sample_annotation", "prev", "sample_annotation", True), ("sample_annotation", "next", "sample_annotation", True),
    ("instance", "category_token", "category", False),
)  # fmt: skip


class NuScenesTables:
    """The checked tables of one version folder: `rows[table]`, `by_token[table][token]`, the keyframe
    sample_data of each sample by channel, the annotations of each sample and the map of each log."""

    def __init__(self, root: Path, version: str) -> None:
        self.root, self.version = Path(root), version
        self.rows = {name: self.load(name) for name in TABLES}
        self.by_token = {name: {r["token"]: r for r in rows} for name, rows in self.rows.items()}
        self.check_links()
        channel_of = {s["token"]: s["channel"] for s in self.rows["sensor"]}
        self.channel = {c["token"]: channel_of[c["sensor_token"]] for c in self.rows["calibrated_sensor"]}
        self.keyframe_data: dict[str, dict[str, dict]] = {}  # sample -> channel -> sample_data
        for sd in self.rows["sample_data"]:
            if sd["is_key_frame"]:
                self.keyframe_data.setdefault(sd["sample_token"], {})[self.channel[sd["calibrated_sensor_token"]]] = sd
        self.annotations: dict[str, list[dict]] = {}
        for a in self.rows["sample_annotation"]:
            self.annotations.setdefault(a["sample_token"], []).append(a)
        self.map_of_log = {log: m for m in self.rows["map"] for log in m["log_tokens"]}
        self.instance_index = {r["token"]: k + 1 for k, r in enumerate(self.rows["instance"])}

    def file(self, table: str) -> Path:
        return self.root / self.version / f"{table}.json"

    def load(self, name: str) -> list[dict[str, Any]]:
        """A table's records, each with a token and the fields FIELDS (and OPTIONAL, where present) asks for."""
        path = self.file(name)
        try:
            rows = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise DatasetError(f"{path}: cannot read table {name!r} ({e})") from e
        if not isinstance(rows, list):
            raise DatasetError(f"{path}: expected a list of records, got {type(rows).__name__}")
        for k, r in enumerate(rows):
            if not isinstance(r, dict) or not isinstance(r.get("token"), str):
                raise DatasetError(f"{path}: record {k} is not an object with a string 'token'")
            for field, (ok, expected) in FIELDS[name].items():
                if not ok(r.get(field)):
                    raise DatasetError(f"{path}: {name} {r['token']}: field {field!r} is {r.get(field)!r}, "
                                       f"expected {expected}")  # fmt: skip
            for field, (ok, expected) in OPTIONAL.get(name, {}).items():
                if field in r and not ok(r[field]):
                    raise DatasetError(f"{path}: {name} {r['token']}: field {field!r} is {r[field]!r}, "
                                       f"expected {expected}")  # fmt: skip
        return rows

    def check_links(self) -> None:
        for table, field, target, may_end in LINKS:
            known = self.by_token[target]
            for r in self.rows[table]:
                if not (r[field] in known or (may_end and r[field] == "")):
                    raise DatasetError(f"{self.file(table)}: {table} {r['token']}: field {field!r} names "
                                       f"{r[field]!r}, which {target}.json does not hold")  # fmt: skip

    def path(self, name: str, table: str, token: str) -> Path:
        """root/name for a file named by a record, refused unless it stays inside root (storage.resolve_inside)."""
        return resolve_inside(self.root, name, source=self.file(table), entry=f"{table} {token}'s filename")

    def scene_samples(self, scene: dict) -> list[dict]:
        """The samples of a scene in time order, following the next links (a cycle is an error)."""
        out: list[dict] = []
        tok = scene["first_sample_token"]
        while tok:
            if len(out) > len(self.rows["sample"]):
                raise DatasetError(f"{self.file('sample')}: scene {scene['name']!r}: its chain of samples loops")
            out.append(self.by_token["sample"][tok])
            tok = out[-1]["next"]
        return out
