"""All lanes of a network as arrays: every object projected on every lane at once, and the closest-lane search.

The formulas are those of highway-env 1.12.1's StraightLane, SineLane and CircularLane (see simdata.sim.lanes);
other lane types fall back to their own methods. Lane order is the graph's iteration order, so ties resolve
as highway-env's loops do.
"""

from __future__ import annotations

import math

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.road import LaneIndex, RoadNetwork

from simdata.sim.lanes import local_coordinates, local_coordinates_1, positions, wrap_to_pi

_SMALL_NETWORK = 8  # lanes; up to this many, testing every lane beats pruning by bounding boxes


def _distance(lane: AbstractLane, x: float, y: float, heading: float | None) -> float:
    """AbstractLane.distance_with_heading in plain floats."""
    s, r = local_coordinates_1(lane, x, y)
    d = abs(r) + max(s - lane.length, 0.0) + max(-s, 0.0)
    if heading is not None:
        d += abs((heading - float(lane.heading_at(s)) + math.pi) % (2 * math.pi) - math.pi)
    return d


class LaneTable:
    """The lanes of a network (build it once the graph is final)."""

    def __init__(self, network: RoadNetwork) -> None:
        self.indexes: list[LaneIndex] = []
        self.lanes: list[AbstractLane] = []
        for _from, to_dict in network.graph.items():
            for _to, lane_list in to_dict.items():
                for _id, lane in enumerate(lane_list):
                    self.indexes.append((_from, _to, _id))
                    self.lanes.append(lane)
        self.n = len(self.lanes)
        self.row = {id(lane): i for i, lane in enumerate(self.lanes)}
        lanes = self.lanes
        self._st = [i for i, ln in enumerate(lanes) if type(ln) in (StraightLane, SineLane)]
        self._ci = [i for i, ln in enumerate(lanes) if type(ln) is CircularLane]
        self._other = [i for i in range(self.n) if i not in set(self._st) | set(self._ci)]
        st: list = [lanes[i] for i in self._st]
        ci: list = [lanes[i] for i in self._ci]
        sine = [isinstance(ln, SineLane) for ln in st]
        col = lambda values: np.array(values, dtype=np.float64)[:, None]  # noqa: E731  (n_group, 1)
        self._st_x0, self._st_y0 = col([ln.start[0] for ln in st]), col([ln.start[1] for ln in st])
        self._st_d = (col([ln.direction[0] for ln in st]), col([ln.direction[1] for ln in st]))
        self._st_l = (col([ln.direction_lateral[0] for ln in st]), col([ln.direction_lateral[1] for ln in st]))
        self._st_head = col([ln.heading for ln in st])
        self._st_amp = col([ln.amplitude if k else 0.0 for ln, k in zip(st, sine)])
        self._st_pul = col([ln.pulsation if k else 0.0 for ln, k in zip(st, sine)])
        self._st_pha = col([ln.phase if k else 0.0 for ln, k in zip(st, sine)])
        self._ci_c = (col([ln.center[0] for ln in ci]), col([ln.center[1] for ln in ci]))
        self._ci_r, self._ci_dir = col([ln.radius for ln in ci]), col([ln.direction for ln in ci])
        self._ci_phase0 = col([ln.start_phase for ln in ci])
        self.length = np.array([ln.length for ln in lanes], dtype=np.float64)
        self.half_width = np.array([ln.width_at(0.0) / 2 for ln in lanes], dtype=np.float64)
        self._bbox = np.array([self._bounds(ln) for ln in lanes], dtype=np.float64).reshape(-1, 4)

    @staticmethod
    def _bounds(lane: AbstractLane) -> tuple[float, float, float, float]:
        """Bounding box (x0, y0, x1, y1) of the lane's centre line, a hair grown (1 m samples of a curve)."""
        pts = positions(lane, np.linspace(0.0, lane.length, max(2, int(np.ceil(lane.length)) + 1)))
        lo, hi = pts.min(0) - 0.05, pts.max(0) + 0.05
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lane coordinates (s, r), each [n_lanes, K], of [K, 2] points on every lane."""
        s, r = np.empty((self.n, len(xy))), np.empty((self.n, len(xy)))
        x, y = xy[None, :, 0], xy[None, :, 1]
        if self._st:
            dx, dy = x - self._st_x0, y - self._st_y0
            ss = dx * self._st_d[0] + dy * self._st_d[1]
            s[self._st] = ss
            rr = dx * self._st_l[0] + dy * self._st_l[1]
            r[self._st] = rr - self._st_amp * np.sin(self._st_pul * ss + self._st_pha)  # 0 on straight lanes
        if self._ci:
            dx, dy = x - self._ci_c[0], y - self._ci_c[1]
            phi = self._ci_phase0 + wrap_to_pi(np.arctan2(dy, dx) - self._ci_phase0)
            s[self._ci] = self._ci_dir * (phi - self._ci_phase0) * self._ci_r
            r[self._ci] = self._ci_dir * (self._ci_r - np.sqrt(dx * dx + dy * dy))
        for i in self._other:
            s[i], r[i] = local_coordinates(self.lanes[i], xy)
        return s, r

    def heading_at(self, s: np.ndarray) -> np.ndarray:
        """Lane headings [n_lanes, K] at the [n_lanes, K] longitudinal coordinates."""
        out = np.empty_like(s)
        if self._st:
            arg = self._st_pul * s[self._st] + self._st_pha
            out[self._st] = self._st_head + np.arctan(self._st_amp * self._st_pul * np.cos(arg))
        if self._ci:
            out[self._ci] = self._ci_dir * s[self._ci] / self._ci_r + self._ci_phase0 + np.pi / 2 * self._ci_dir
        for i in self._other:
            out[i] = [self.lanes[i].heading_at(si) for si in s[i]]
        return out

    def on_lane(self, s: np.ndarray, r: np.ndarray, margin: float) -> np.ndarray:
        """AbstractLane.on_lane for [n_lanes, K] coordinates -> [n_lanes, K] bool."""
        vl = AbstractLane.VEHICLE_LENGTH
        on = (np.abs(r) <= self.half_width[:, None] + margin) & (s >= -vl) & (s < self.length[:, None] + vl)
        for i in self._other:  # lanes whose width varies
            half = np.array([self.lanes[i].width_at(si) for si in s[i]]) / 2
            on[i] = (np.abs(r[i]) <= half + margin) & (s[i] >= -vl) & (s[i] < self.length[i] + vl)
        return on

    def on_any_lane(self, xy: np.ndarray) -> np.ndarray:
        """Whether each of [K, 2] points is on some lane (AbstractLane.on_lane, which runs 5 m past lane ends).

        highway-env's `on_road` only asks the closest lane (position and heading), which is wrong in the gaps
        where lanes join: a car entering the roundabout is on its entry lane while the ring lane it already
        faces is closest, and it was declared off the road.
        """
        s, r = self.project(np.asarray(xy, dtype=np.float64).reshape(-1, 2))
        return np.asarray(self.on_lane(s, r, margin=0.0).any(axis=0))

    def closest(self, position: np.ndarray, heading: float | None = None) -> LaneIndex:
        """RoadNetwork.get_closest_lane_index: the lane minimising distance_with_heading (first of equals).

        That distance is never below the Euclidean distance to the centre line, hence to its bounding box:
        lanes are tried nearest box first and the search stops at the first box farther than the best lane.
        """
        x, y = float(position[0]), float(position[1])
        if self.n <= _SMALL_NETWORK:
            order = list(range(self.n))
            bound = [0.0] * self.n
        else:
            b = self._bbox
            gap_x = np.maximum(np.maximum(b[:, 0] - x, x - b[:, 2]), 0.0)
            gap_y = np.maximum(np.maximum(b[:, 1] - y, y - b[:, 3]), 0.0)
            lower = np.sqrt(gap_x * gap_x + gap_y * gap_y)
            order = np.argsort(lower, kind="stable").tolist()
            bound = lower.tolist()
        best, best_d = -1, math.inf
        for i in order:
            if bound[i] > best_d:
                break
            d = _distance(self.lanes[i], x, y, heading)
            if d < best_d or (d == best_d and i < best):
                best, best_d = i, d
        return self.indexes[best]
