"""Restores highway-env's class attributes before every episode, so an episode never depends on what ran before.

IntersectionEnv._make_vehicles sets *class* attributes of IDMVehicle (DISTANCE_WANTED 10 -> 7,
COMFORT_ACC_MAX 3 -> 6, COMFORT_ACC_MIN -5 -> -3); every later env in the process would inherit them. The
upper-case (constant) attributes of every vehicle and road class are snapshotted at import and put back by
restore_class_attributes(). The three known mutations are pinned to highway-env 1.12.1's values, so the
snapshot is right even if an intersection env ran before this module was imported.
"""

from __future__ import annotations

import copy
import importlib
import inspect
from typing import Any

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle

_MODULES = (
    "highway_env.vehicle.objects",
    "highway_env.vehicle.kinematics",
    "highway_env.vehicle.controller",
    "highway_env.vehicle.behavior",
    "highway_env.road.lane",
    "highway_env.road.road",
    "highway_env.road.regulation",
    "simdata.sim.vehicles",
)

_KNOWN_MUTATED: dict[type, dict[str, Any]] = {
    IDMVehicle: {
        "DISTANCE_WANTED": 5.0 + ControlledVehicle.LENGTH,
        "COMFORT_ACC_MAX": 3.0,
        "COMFORT_ACC_MIN": -5.0,
    }
}


def _constants(cls: type) -> dict[str, Any]:
    return {k: copy.deepcopy(v) for k, v in vars(cls).items() if k.isupper()}


def _snapshot() -> dict[type, dict[str, Any]]:
    snap: dict[type, dict[str, Any]] = {}
    for name in _MODULES:
        module = importlib.import_module(name)
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if cls.__module__ == name:
                snap[cls] = _constants(cls)
    for cls, values in _KNOWN_MUTATED.items():
        snap.setdefault(cls, {}).update(values)
    return snap


_PRISTINE = _snapshot()


def restore_class_attributes() -> None:
    """Put every snapshotted class's constants back and drop constants added since the snapshot."""
    for cls, values in _PRISTINE.items():
        for k in [k for k in vars(cls) if k.isupper() and k not in values]:
            delattr(cls, k)
        for k, v in values.items():
            setattr(cls, k, copy.deepcopy(v))


def class_attribute_drift() -> dict[str, tuple[Any, Any]]:
    """'Class.NAME' -> (pristine, current) for every constant that differs now (for tests and debugging)."""
    drift: dict[str, tuple[Any, Any]] = {}
    for cls, values in _PRISTINE.items():
        now = _constants(cls)
        for k in set(values) | set(now):
            a, b = values.get(k), now.get(k)
            try:
                same = bool(np.array_equal(a, np.asarray(b))) if isinstance(a, np.ndarray) else bool(a == b)
            except (TypeError, ValueError):
                same = a is b
            if not same:
                drift[f"{cls.__name__}.{k}"] = (a, b)
    return drift
