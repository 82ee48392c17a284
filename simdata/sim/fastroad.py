"""Drop-in faster versions of highway-env's Road, RegulatedRoad and RoadNetwork, swapped in after env.reset().

highway-env's per-substep cost is O(N^2) Python: every neighbour query projects every vehicle on a lane
(`Road.neighbour_vehicles`), every pair is collision-checked (`Road.step`), every vehicle searches all lanes
for its closest one, and RegulatedRoad predicts both vehicles of every pair to find conflicts. The classes
here compute the same quantities with numpy: every object is projected on every lane once per substep
(positions only change in step()), the collision broad phase is one distance matrix (the exact polygon
test still runs in highway-env), and right-of-way conflicts are predicted once per vehicle, not per pair.
"""

from __future__ import annotations

import bisect

import numpy as np
from highway_env.road.lane import AbstractLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import LaneIndex, Road, RoadNetwork
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.objects import Landmark, RoadObject

from simdata.sim.conflicts import blocks_when_stopping, conflict, predict_along_route
from simdata.sim.lanes import local_coordinates_1
from simdata.sim.lanetable import LaneTable


class FastRoadNetwork(RoadNetwork):
    """RoadNetwork whose closest-lane search is vectorised; build it once the graph is final."""

    def __init__(self, graph: dict[str, dict[str, list[AbstractLane]]]) -> None:
        super().__init__()
        self.graph = graph
        self.table = LaneTable(self)

    def get_closest_lane_index(self, position: np.ndarray, heading: float | None = None) -> LaneIndex:
        return self.table.closest(position, heading)


class _FastRoadMixin(Road):
    """neighbour_vehicles with per-lane cached projections, and step() with a vectorised broad phase."""

    _generation: int = 0
    _cache_key: tuple[int, int] = (-1, -1)
    _cache_objs: list[RoadObject]
    _cache_s: np.ndarray  # (n_lanes, K) every object's s on every lane
    _cache_on: np.ndarray  # (n_lanes, K) whether neighbour_vehicles counts it on that lane
    _cache_views: dict[LaneIndex, tuple[list[float], list[RoadObject]]]
    _search: dict[LaneIndex, list[tuple[AbstractLane, float]]]

    def __getstate__(self) -> dict[str, object]:
        # copies (highway-env deep-copies vehicles, and with them the road) must rebuild the caches
        state = {k: v for k, v in self.__dict__.items() if not k.startswith(("_cache", "_search"))}
        state["_cache_key"] = (-1, -1)
        return state

    def invalidate(self) -> None:
        """Forget cached projections (positions or the vehicle list changed)."""
        self._generation += 1

    def _search_lanes(self, lane_index: LaneIndex) -> list[tuple[AbstractLane, float]]:
        """(lane, offset of its s) searched for neighbours of lane_index, built once per lane.

        With connected lanes, highway-env also searches the lanes of the same id on the next and previous
        roads; here it is the lane that geometrically continues (the one next_lane would take), so a car on
        the merge ramp (id 0) sees the stopped car just past the joint on its continuation (id 2).
        """
        if "_search" not in self.__dict__:
            self._search = {}
        if lane_index not in self._search:
            lane = self.network.get_lane(lane_index)
            found: list[tuple[AbstractLane, float]] = [(lane, 0.0)]
            if self.neighbour_vehicles_connected_lanes:
                _from, _to, _ = lane_index
                end, start = lane.position(lane.length, 0.0), lane.position(0.0, 0.0)
                for nxt in self.network.graph.get(_to, {}).values():
                    if nxt:
                        follow = min(nxt, key=lambda ln: float(np.hypot(*(ln.position(0.0, 0.0) - end))))
                        found.append((follow, float(lane.length)))
                for to_dict in self.network.graph.values():
                    if to_dict.get(_from):
                        prev = min(
                            to_dict[_from], key=lambda ln: float(np.hypot(*(ln.position(ln.length, 0.0) - start)))
                        )
                        found.append((prev, -float(prev.length)))
            self._search[lane_index] = found
        return self._search[lane_index]

    def _lane_view(self, lane_index: LaneIndex) -> tuple[list[float], list[RoadObject]]:
        """The objects neighbour_vehicles finds for lane_index, sorted by s on it: (s values, objects).

        An object counts on the first searched lane it is on (margin 1 m); ties in s keep the order of
        vehicles + objects, as highway-env's loop sees them.
        """
        table: LaneTable = self.network.table
        key = (self._generation, len(self.vehicles) + len(self.objects))
        if key != self._cache_key:
            self._cache_key = key
            self._cache_objs = [v for v in self.vehicles + self.objects if not isinstance(v, Landmark)]
            xy = np.array([v.position for v in self._cache_objs], dtype=np.float64).reshape(-1, 2)
            self._cache_s, r = table.project(xy)  # (n_lanes, K): every object on every lane
            self._cache_on = self._with_wrecks(table, self._cache_s, r, table.on_lane(self._cache_s, r, margin=1))
            self._cache_views = {}
        view = self._cache_views.get(lane_index)
        if view is None:
            s_all = np.full(len(self._cache_objs), np.nan)
            for lane, offset in self._search_lanes(lane_index):
                row = table.row[id(lane)]
                take = self._cache_on[row] & np.isnan(s_all)
                s_all[take] = self._cache_s[row, take] + offset
            idx = np.flatnonzero(~np.isnan(s_all))
            idx = idx[np.argsort(s_all[idx], kind="stable")]
            view = (s_all[idx].tolist(), [self._cache_objs[k] for k in idx])
            self._cache_views[lane_index] = view
        return view

    def _with_wrecks(self, table: LaneTable, s: np.ndarray, r: np.ndarray, on: np.ndarray) -> np.ndarray:
        """on [n_lanes, K], plus crashed vehicles whose footprint reaches 0.2 m into a lane.

        highway-env only sees a vehicle whose centre is on the lane; a wreck knocked between two lanes was
        invisible to both, and every follower drove into it.
        """
        wrecks = [k for k, o in enumerate(self._cache_objs) if getattr(o, "crashed", False)]
        if not wrecks:
            return on
        heading = np.array([self._cache_objs[k].heading for k in wrecks])
        length = np.array([self._cache_objs[k].LENGTH for k in wrecks])
        width = np.array([self._cache_objs[k].WIDTH for k in wrecks])
        sw, rw = s[:, wrecks], r[:, wrecks]  # (n_lanes, W)
        rel = heading[None] - table.heading_at(sw)
        half = np.abs(length / 2 * np.sin(rel)) + np.abs(width / 2 * np.cos(rel))  # lateral half-extent
        vl = AbstractLane.VEHICLE_LENGTH
        into = (np.abs(rw) < table.half_width[:, None] + half - 0.2) & (sw >= -vl) & (sw < table.length[:, None] + vl)
        on[:, wrecks] |= into
        return on

    def act(self) -> None:
        self.invalidate()
        super().act()

    def neighbour_vehicles(
        self, vehicle: RoadObject, lane_index: LaneIndex | None = None
    ) -> tuple[RoadObject | None, RoadObject | None]:
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)
        ss, objs = self._lane_view(lane_index)
        s = local_coordinates_1(lane, float(vehicle.position[0]), float(vehicle.position[1]))[0]
        i = bisect.bisect_left(ss, s)
        j = i  # front: the smallest s_v >= s (highway-env keeps the last of equal ones)
        while j < len(ss) and objs[j] is vehicle:
            j += 1
        v_front = None
        if j < len(ss):
            while j + 1 < len(ss) and ss[j + 1] == ss[j] and objs[j + 1] is not vehicle:
                j += 1
            v_front = objs[j]
        k = i - 1  # rear: the largest s_v < s (highway-env keeps the first of equal ones)
        while k >= 0 and objs[k] is vehicle:
            k -= 1
        v_rear = None
        if k >= 0:
            while k - 1 >= 0 and ss[k - 1] == ss[k] and objs[k - 1] is not vehicle:
                k -= 1
            v_rear = objs[k]
        return v_front, v_rear

    def step(self, dt: float) -> None:
        for vehicle in self.vehicles:
            vehicle.step(dt)
        self.invalidate()
        n = len(self.vehicles)
        if n == 0:
            return
        others: list[RoadObject] = list(self.vehicles) + list(self.objects)
        xy = np.array([o.position for o in others], dtype=np.float64)  # (n + m, 2)
        diag = np.array([o.diagonal for o in others], dtype=np.float64)
        speed = np.array([v.speed for v in self.vehicles], dtype=np.float64)
        dist = np.sqrt(((xy[:n, None, :] - xy[None, :, :]) ** 2).sum(-1))  # (n, n + m)
        # highway-env's own spherical pre-check, plus a hair so that no pair it would test is skipped
        near = dist <= (diag[:n, None] + diag[None, :]) / 2 + speed[:, None] * dt + 1e-6
        near[:, :n] &= np.triu(np.ones((n, n), dtype=bool), k=1)
        for i, j in zip(*np.nonzero(near)):  # row-major: the same order as highway-env's double loop
            self.vehicles[i].handle_collisions(others[j], dt)


class FastRoad(_FastRoadMixin, Road):
    """highway-env's Road with the fast paths."""


class FastRegulatedRoad(_FastRoadMixin, RegulatedRoad):
    """RegulatedRoad (intersection right of way) with the fast paths and one conflict prediction per vehicle.

    highway-env predicts both vehicles again for every pair; the prediction (constant speed along the route)
    does not depend on anything the pair loop changes, so predicting each vehicle once gives the same result.

    refined_rules (ours; False is highway-env's rule):
    - predictions start on the current lane (see predict_along_route);
    - a vehicle released from yielding gets its own cruise speed back, not the lane's speed limit;
    - pairs on the same road, or where one road leads into the other, are left to IDM car-following and
      MOBIL; highway-env stopped the car behind (target speed 0), so a busy roundabout ring crawled and
      its entries starved;
    - the vehicle told to yield is the one without right of way, unless it could not stop short of the
      other's path any more (it is in the junction already); then the other one waits. highway-env
      stopped such cars in the middle, and they were hit.
    """

    refined_rules: bool = True

    def step(self, dt: float) -> None:
        self.steps += 1
        if self.steps % int(1 / dt / self.REGULATION_FREQUENCY) == 0:
            self.enforce_road_rules()
        _FastRoadMixin.step(self, dt)

    def enforce_road_rules(self) -> None:
        for v in self.vehicles:  # unfreeze previous yielding vehicles (as highway-env)
            if getattr(v, "is_yielding", False):
                if v.yield_timer >= self.YIELD_DURATION * self.REGULATION_FREQUENCY:
                    cruise = getattr(v, "cruise_speed", None) if self.refined_rules else None
                    v.target_speed = v.lane.speed_limit if cruise is None else cruise
                    delattr(v, "color")
                    v.is_yielding = False
                else:
                    v.yield_timer += 1
        n = len(self.vehicles)
        if n < 2:
            return
        preds = [predict_along_route(v, from_current=self.refined_rules) for v in self.vehicles]
        xy = np.stack([p[0] for p in preds])  # (n, T, 2)
        dist = np.sqrt(((xy[:, None] - xy[None, :]) ** 2).sum(-1))  # (n, n, T)
        length = np.array([v.LENGTH for v in self.vehicles])
        near = dist <= length[:, None, None]  # highway-env's pre-check uses the first vehicle's length
        for i in range(n - 1):
            for j in range(i + 1, n):
                vi, vj = self.vehicles[i], self.vehicles[j]
                if self.refined_rules and _following(vi.lane_index, vj.lane_index):
                    continue
                if near[i, j].any() and conflict(vi, preds[i], vj, preds[j], near[i, j]):
                    yielding = self.respect_priorities(vi, vj)
                    if self.refined_rules:
                        other = vj if yielding is vi else vi
                        if blocks_when_stopping(yielding, preds[j if yielding is vi else i], other):
                            if not blocks_when_stopping(other, preds[i if yielding is vi else j], yielding):
                                yielding = other
                    if isinstance(yielding, ControlledVehicle) and not isinstance(yielding, MDPVehicle):
                        yielding.color = self.YIELDING_COLOR
                        yielding.target_speed = 0
                        yielding.is_yielding = True
                        yielding.yield_timer = 0


def _following(a: LaneIndex, b: LaneIndex) -> bool:
    """Whether two lanes are on one road, or one road leads into the other."""
    return a[:2] == b[:2] or a[1] == b[0] or b[1] == a[0]


def make_fast(road: Road, regulated: bool = False) -> Road:
    """A fast copy of road sharing its lanes, vehicles and objects; every object is re-pointed to it.

    regulated: give a plain Road intersection-style right of way (RegulatedRoad) as well.
    """
    network = FastRoadNetwork(road.network.graph)
    cls = FastRegulatedRoad if regulated or isinstance(road, RegulatedRoad) else FastRoad
    # positional: RegulatedRoad names its third argument `obstacles`, Road names it `road_objects`
    fast = cls(network, road.vehicles, road.objects, road.np_random, road.record_history)
    fast.neighbour_vehicles_connected_lanes = road.neighbour_vehicles_connected_lanes
    if isinstance(road, RegulatedRoad) and isinstance(fast, RegulatedRoad):
        fast.steps = road.steps
    for obj in list(road.vehicles) + list(road.objects):
        obj.road = fast
    return fast
