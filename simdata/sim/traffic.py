"""Who is on the road: every vehicle's id, class, body and behaviour, and keeping traffic around the ego.

highway-env's scenarios place a handful of vehicles once (highway's drive away within ~30 s). Traffic keeps
a target density of vehicles per metre of lane near the ego: it populates the network at the start, spawns
new vehicles in a ring outside the BEV (and the cameras' near range) so none pops up in view, and
despawns vehicles far from the ego, or crashed / off-road ones once they are out of sight.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import LaneIndex, Road
from highway_env.vehicle.kinematics import Vehicle

from simdata.config import SimConfig
from simdata.sim.conflicts import conflict, predict_along_route
from simdata.sim.lanes import local_coordinates
from simdata.sim.network import sample_lanes
from simdata.sim.vehicles import CAR, SimVehicle, draw_body, draw_class, footprints_overlap

HEAVY_SPEED_FACTOR = 0.85  # trucks and buses cruise slower than cars
SPAWN_TRIES = 6  # per keyframe
SAME_LANE_HEADWAY_S = 1.0  # new vehicles leave this time gap (+5 m) to same-lane neighbours
CLEARANCE_M = 1.0  # and this much free space around their footprint


@dataclass(frozen=True)
class TrafficSpec:
    """One episode's traffic: speeds, density and where vehicles appear and go."""

    speed_mps: tuple[float, float]  # target speeds of cars (uniform)
    ego_speed_mps: tuple[float, float]
    density_per_m: float  # vehicles per metre of lane within despawn_m of the ego (x cfg.traffic_density)
    spawn_ring_m: tuple[float, float] = (75.0, 100.0)  # the BEV reaches 71 m at its corners
    despawn_m: float = 110.0
    keep_stuck_m: float = 75.0  # crashed / off-road vehicles stay while this close (they are in view)
    spawn_lane: Callable[[LaneIndex], bool] | None = None  # lanes where new vehicles may appear
    # route goal of a vehicle of class cls_id on a lane (None: keep its route / follow the road)
    destination: Callable[[LaneIndex, int, np.random.Generator], str | None] | None = None
    stock_speeds: bool = False  # keep the target speeds the env gave its own vehicles
    heavy_lane_changes: bool = True  # False: trucks and buses keep their lane (a roundabout's outer ring)


class Traffic:
    """The vehicles of one episode on `road`; all our random draws come from `rng`."""

    def __init__(self, road: Road, spec: TrafficSpec, cfg: SimConfig, rng: np.random.Generator) -> None:
        self.road, self.spec, self.cfg, self.rng = road, spec, cfg, rng
        self._ids = itertools.count(1)  # track ids; 0 is the ego (never labelled)
        self.samples = sample_lanes(road.network)
        ok = [spec.spawn_lane is None or spec.spawn_lane(idx) for idx in self.samples.indexes]
        self._spawnable = np.array(ok, dtype=bool)[self.samples.lane]

    # ---- vehicles ----
    def _behave(self, v: SimVehicle, target_speed: float) -> None:
        """Per-vehicle IDM/MOBIL parameters (randomize_behavior's DELTA range, plus a few more)."""
        heavy = v.cls_id != CAR
        v.target_speed = v.cruise_speed = target_speed * (HEAVY_SPEED_FACTOR if heavy else 1.0)
        v.DELTA = float(self.rng.uniform(*SimVehicle.DELTA_RANGE))
        v.TIME_WANTED = float(self.rng.uniform(1.0, 2.0)) + (0.3 if heavy else 0.0)
        v.POLITENESS = float(self.rng.uniform(0.0, 0.5))
        v.LANE_CHANGE_MIN_ACC_GAIN = float(self.rng.uniform(0.1, 0.3)) + (0.3 if heavy else 0.0)
        if heavy:
            v.COMFORT_ACC_MAX = type(v).COMFORT_ACC_MAX * 0.6
            v.enable_lane_change = self.spec.heavy_lane_changes

    def _make(
        self, like: Vehicle | None, cls_id: int, lane_index: LaneIndex | None = None, s: float = 0.0
    ) -> SimVehicle:
        """A SimVehicle in like's state (or at rest at s on the lane), with a body of class cls_id.

        The body is set here, before any placement check reads it.
        """
        if like is None:
            assert lane_index is not None
            lane = self.road.network.get_lane(lane_index)
            v = SimVehicle(self.road, lane.position(s, 0.0), float(lane.heading_at(s)), 0.0, lane_index)
        else:
            v = SimVehicle(
                self.road,
                np.array(like.position, dtype=np.float64),
                heading=float(like.heading),
                speed=float(like.speed),
                target_lane_index=getattr(like, "target_lane_index", None) or like.lane_index,
                target_speed=float(getattr(like, "target_speed", like.speed)),
                route=list(like.route) if getattr(like, "route", None) else None,
                timer=getattr(like, "timer", None),
            )
        v.set_body(cls_id, *draw_body(self.rng, cls_id))
        return v

    def adopt(self, env_ego: Vehicle) -> SimVehicle:
        """Replace the env's vehicles by SimVehicles (the ego first); drop any that a body makes overlap."""
        ego = self._make(env_ego, CAR)
        ego.track_id = 0
        ego.target_speed = ego.cruise_speed = float(self.rng.uniform(*self.spec.ego_speed_mps))
        ego.speed = min(ego.speed, ego.target_speed)
        new_of: dict[int, SimVehicle] = {id(env_ego): ego}
        accepted: list[SimVehicle] = [ego]
        for old in self.road.vehicles:
            if old is env_ego:
                continue
            for cls_id in (draw_class(self.rng, self.cfg), CAR):  # a long body may not fit: retry as a car
                v = self._make(old, cls_id)
                if not footprints_overlap(footprint(v), footprints(accepted), CLEARANCE_M).any():
                    break
            else:
                continue  # even a car overlaps: leave this vehicle out
            stock = float(getattr(old, "target_speed", old.speed))
            self._behave(v, stock if self.spec.stock_speeds else float(self.rng.uniform(*self.spec.speed_mps)))
            v.speed = min(v.speed, v.target_speed)
            if self.spec.destination is not None and v.cls_id != CAR and v.route:  # the env routed a car
                goal = self.spec.destination(v.lane_index, v.cls_id, self.rng)
                if goal is not None:
                    v.plan_route_to(goal)
            v.track_id = next(self._ids)
            accepted.append(v)
            new_of[id(old)] = v
        vehicles = [new_of[id(o)] for o in self.road.vehicles if id(o) in new_of]  # highway-env's order
        self.road.vehicles[:] = vehicles if ego in vehicles else [ego, *vehicles]
        return ego

    def try_spawn(self, lane_index: LaneIndex, s: float) -> SimVehicle | None:
        """Add a new vehicle at s on the lane if it has room; None if it does not."""
        lane = self.road.network.get_lane(lane_index)
        v = self._make(None, draw_class(self.rng, self.cfg), lane_index, s)
        self._behave(v, float(self.rng.uniform(*self.spec.speed_mps)))
        if self.spec.destination is not None:
            goal = self.spec.destination(lane_index, v.cls_id, self.rng)
            if goal is not None:
                v.plan_route_to(goal)
        speed = self._clearance(v, lane_index, s, min(v.target_speed, lane.speed_limit or np.inf))
        if speed is None:
            return None
        v.speed = speed
        if isinstance(self.road, RegulatedRoad) and self._conflicts(v):  # crossing traffic: not into its path
            return None
        v.track_id = next(self._ids)
        self.road.vehicles.append(v)
        return v

    def _clearance(self, v: SimVehicle, lane_index: LaneIndex, s: float, speed: float) -> float | None:
        """The speed v may start with at s (no faster than its leader), or None if there is no room."""
        others = list(self.road.vehicles) + list(self.road.objects)
        if not others:
            return speed
        fp = footprints(others)  # (K, 5)
        dist = np.hypot(fp[:, 0] - v.position[0], fp[:, 1] - v.position[1])
        touching = dist < (np.hypot(fp[:, 3], fp[:, 4]) + v.diagonal) / 2 + 2 * CLEARANCE_M
        if touching.any() and footprints_overlap(footprint(v), fp[touching], CLEARANCE_M).any():
            return None
        near = dist < 120.0
        lane = self.road.network.get_lane(lane_index)
        s_o, r_o = local_coordinates(lane, fp[near, :2])
        same = np.abs(r_o) < 0.75 * lane.width_at(s)
        speeds = np.array([o.speed for o, n in zip(others, near) if n], dtype=np.float64)
        gaps = np.abs(s_o - s) - (fp[near, 3] + v.LENGTH) / 2  # bumper to bumper
        ahead, behind = same & (s_o >= s), same & (s_o < s)
        if ahead.any():
            k = np.flatnonzero(ahead)[np.argmin(gaps[ahead])]
            if gaps[k] < 80.0:
                speed = min(speed, max(float(speeds[k]), 0.0))
            if gaps[k] < 5.0 + SAME_LANE_HEADWAY_S * speed:
                return None
        if behind.any():
            k = np.flatnonzero(behind)[np.argmin(gaps[behind])]
            if gaps[k] < 5.0 + SAME_LANE_HEADWAY_S * max(float(speeds[k]), 0.0):
                return None
        return speed

    def _conflicts(self, v: SimVehicle) -> bool:
        """Whether v would meet a vehicle within 3 s, driving on at constant speeds (right-of-way test)."""
        mine = predict_along_route(v)
        for o in self.road.vehicles:
            if _dist(o, v) < 60.0:
                theirs = predict_along_route(o)
                if conflict(v, mine, o, theirs) or conflict(o, theirs, v, mine):
                    return True
        return False

    # ---- keeping the density ----
    def _ego_distances(self, ego: Vehicle) -> np.ndarray:
        return np.hypot(self.samples.xy[:, 0] - ego.position[0], self.samples.xy[:, 1] - ego.position[1])

    def target_count(self, ego: Vehicle) -> int:
        """How many vehicles (ego excluded) should be within despawn_m of the ego."""
        lane_m = float((self._ego_distances(ego) <= self.spec.despawn_m).sum()) * self.samples.step_m
        return int(round(self.spec.density_per_m * self.cfg.traffic_density * lane_m))

    def _count(self, ego: Vehicle) -> int:
        return sum(1 for v in self.road.vehicles if v is not ego and _dist(v, ego) <= self.spec.despawn_m)

    def _fill(self, ego: Vehicle, lo_m: float, hi_m: float, tries: int) -> None:
        d = self._ego_distances(ego)
        pool = np.flatnonzero(self._spawnable & (d >= lo_m) & (d <= hi_m))
        missing = self.target_count(ego) - self._count(ego)
        for _ in range(tries):
            if missing <= 0 or len(pool) == 0:
                return
            p = int(self.rng.choice(pool))
            lane_index = self.samples.indexes[self.samples.lane[p]]
            length = self.road.network.get_lane(lane_index).length
            s = float(np.clip(self.samples.s[p] + self.rng.uniform(-0.5, 0.5) * self.samples.step_m, 0.0, length))
            if self.try_spawn(lane_index, s) is not None:
                missing -= 1

    def populate(self, ego: Vehicle) -> None:
        """Fill the whole neighbourhood of the ego up to the target count (episode start)."""
        self._fill(ego, 0.0, self.spec.despawn_m, tries=4 * self.target_count(ego) + 10)

    def manage(self, ego: Vehicle) -> None:
        """Despawn far / stuck-and-out-of-sight vehicles, then spawn in the ring up to the target count."""
        keep = []
        on_road = self.road.network.table.on_any_lane(np.array([v.position for v in self.road.vehicles]))
        for v, on in zip(self.road.vehicles, on_road):
            d = _dist(v, ego)
            stuck = v.crashed or not on
            if v is ego or (d <= self.spec.despawn_m and not (stuck and d > self.spec.keep_stuck_m)):
                keep.append(v)
        self.road.vehicles[:] = keep
        self._fill(ego, *self.spec.spawn_ring_m, tries=SPAWN_TRIES)


def _dist(a: Vehicle, b: Vehicle) -> float:
    return float(np.hypot(a.position[0] - b.position[0], a.position[1] - b.position[1]))


def footprint(v: Vehicle) -> tuple[float, float, float, float, float]:
    return float(v.position[0]), float(v.position[1]), float(v.heading), float(v.LENGTH), float(v.WIDTH)


def footprints(objs: list) -> np.ndarray:
    """(x, y, heading, length, width) of every object, [K, 5]."""
    return np.array([footprint(o) for o in objs], dtype=np.float64).reshape(-1, 5)
