"""highway-env road network -> RoadGeometry (drivable quads and painted markings) in the right-handed world frame.

Every lane becomes a strip of convex quads between its borders at lateral -w/2 and +w/2, sampled every 5 m
on straight lanes and every 1 m on curved ones. Each lane paints its own line_types: side 0 at -w/2, side
1 at +w/2 (highway-env builds adjacent lanes so that a shared border is painted by one of them only).
STRIPED lines are 3 m dashes every 4.33 m from the lane start, as highway-env's road/graphics.py;
CONTINUOUS and CONTINUOUS_LINE are solid lines split at the same samples as the quads.
"""

from __future__ import annotations

import numpy as np
from highway_env.road.graphics import LaneGraphics
from highway_env.road.lane import AbstractLane, LineType
from highway_env.road.road import RoadNetwork

from simdata.scene import RoadGeometry
from simdata.sim.lanes import local_coordinates, positions
from simdata.sim.network import sampling_step

LONG_LANE_M = 1000.0  # longer lanes (highway: 10 km) are only built near the ego's path


def _flip(xy: np.ndarray) -> np.ndarray:
    """highway-env (y down) -> world (y up) points, [..., 2]."""
    return xy * np.array([1.0, -1.0])


def _s_range(lane: AbstractLane, centres: np.ndarray, radius_m: float, step: float) -> tuple[float, float]:
    """The part [s0, s1] of the lane worth building for centres [P, 2] (highway-env frame)."""
    if lane.length <= LONG_LANE_M or len(centres) == 0:
        return 0.0, float(lane.length)
    s, _ = local_coordinates(lane, centres)
    lo = np.floor((s.min() - radius_m) / step) * step
    hi = np.ceil((s.max() + radius_m) / step) * step
    return float(np.clip(lo, 0.0, lane.length)), float(np.clip(hi, 0.0, lane.length))


def _grid(s0: float, s1: float, step: float) -> np.ndarray:
    """Sample positions s0, s0 + step, ..., s1 (s1 always included)."""
    n = max(1, int(np.ceil((s1 - s0) / step - 1e-9)))
    return np.minimum(s0 + step * np.arange(n + 1), s1)


def lane_quads(lane: AbstractLane, s: np.ndarray) -> np.ndarray:
    """Quads [K - 1, 4, 2] (highway-env frame) of the lane strip between consecutive samples s [K]."""
    half = np.array([lane.width_at(si) for si in s]) / 2
    left, right = positions(lane, s, -half), positions(lane, s, half)
    return np.stack([left[:-1], left[1:], right[1:], right[:-1]], axis=1)


def lane_markings(lane: AbstractLane, s: np.ndarray, s0: float, s1: float) -> np.ndarray:
    """Marking segments [M, 2, 2] (highway-env frame) of both sides of the lane within [s0, s1]."""
    segments = []
    for side in range(2):
        kind = lane.line_types[side]
        if kind == LineType.STRIPED:
            spacing, dash = LaneGraphics.STRIPE_SPACING, LaneGraphics.STRIPE_LENGTH
            k = np.arange(np.floor(s0 / spacing), np.ceil(s1 / spacing) + 1)
            starts = k * spacing  # anchored at s = 0, so dashes do not depend on the crop
            ends = np.minimum(starts + dash, lane.length)
            keep = (starts >= 0) & (starts < min(s1, lane.length)) & (ends > starts)
            a, b = starts[keep], ends[keep]
        elif kind in (LineType.CONTINUOUS, LineType.CONTINUOUS_LINE):
            a, b = s[:-1], s[1:]
        else:
            continue
        if len(a) == 0:
            continue
        lat_a = (side - 0.5) * np.array([lane.width_at(x) for x in a])
        lat_b = (side - 0.5) * np.array([lane.width_at(x) for x in b])
        segments.append(np.stack([positions(lane, a, lat_a), positions(lane, b, lat_b)], axis=1))
    return np.concatenate(segments) if segments else np.zeros((0, 2, 2))


def road_geometry(network: RoadNetwork, ego_xy_world: np.ndarray, radius_m: float = 150.0) -> RoadGeometry:
    """The network's road surface and markings within radius_m of the ego positions [P, 2] (world frame)."""
    centres = _flip(np.asarray(ego_xy_world, dtype=np.float64).reshape(-1, 2))  # back to highway-env's frame
    quads, marks = [np.zeros((0, 4, 2))], [np.zeros((0, 2, 2))]
    for lane in network.lanes_list():
        step = sampling_step(lane)
        s0, s1 = _s_range(lane, centres, radius_m + 10.0, step)
        if s1 - s0 < 1e-6:
            continue
        s = _grid(s0, s1, step)
        quads.append(lane_quads(lane, s))
        marks.append(lane_markings(lane, s, s0, s1))
    road = RoadGeometry(_flip(np.concatenate(quads)), _flip(np.concatenate(marks)))
    return road.cropped(np.asarray(ego_xy_world, dtype=np.float64).reshape(-1, 2), radius_m)
