"""Right-of-way conflicts: where a vehicle will be in the next 3 s, and whether two vehicles will meet.

Used by the regulated road (simdata.sim.fastroad) and by the traffic, which never spawns a vehicle into a
conflict.
"""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.road.road import LaneIndex
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.objects import RoadObject

PREDICT_TIMES = np.arange(0.25, 3, 0.25)  # RegulatedRoad.is_conflict_possible's prediction times

Prediction = tuple[np.ndarray, np.ndarray]  # positions (T, 2), headings (T,) at PREDICT_TIMES


def conflict(v1: RoadObject, p1: Prediction, v2: RoadObject, p2: Prediction, near: np.ndarray | None = None) -> bool:
    """RegulatedRoad.is_conflict_possible on given predictions: do the grown footprints meet within 3 s?

    near: [T] highway-env's pre-check (centres closer than v1's length), if already computed.
    """
    if near is None:
        near = np.hypot(*(p2[0] - p1[0]).T) <= v1.LENGTH
    for t in np.flatnonzero(near):
        if utils.rotated_rectangles_intersect(
            (p1[0][t], 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, p1[1][t]),
            (p2[0][t], 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, p2[1][t]),
        ):
            return True
    return False


def predict_along_route(v: RoadObject, times: np.ndarray = PREDICT_TIMES, from_current: bool = True) -> Prediction:
    """Positions [T, 2] and headings [T] of v at constant speed along its route (ControlledVehicle's rule).

    highway-env's position_heading_along_route picks the lane id of a route step with no id by comparing
    the current lane id with the lane count of the *current* road, which indexes past the end when a
    two-lane ring leads to a one-lane exit (roundabout); here the count of the route step's road is used.
    from_current: highway-env measures s on the current lane but lays it along route[0], which is already
    the next road in the last metres of a lane (follow_road has popped the current one): a car about to
    enter the roundabout was predicted 17 m inside it, and yielded to cars it could never meet. True
    starts the route at the current lane (our fix); False is highway-env's behaviour.
    """
    if not isinstance(v, ControlledVehicle):
        pos, head = v.predict_trajectory_constant_speed(times)  # type: ignore[attr-defined]
        return np.array(pos, dtype=np.float64).reshape(-1, 2), np.array(head, dtype=np.float64)
    graph = v.road.network.graph
    s0 = v.lane.local_coordinates(v.position)[0]
    current = v.lane_index

    def concrete(index: LaneIndex) -> LaneIndex:
        if index[2] is not None:
            return index
        count = len(graph[index[0]][index[1]])
        return index[0], index[1], current[2] if current[2] < count else 0

    xy, heading = np.empty((len(times), 2)), np.empty(len(times))
    start = list(v.route or [current])
    if from_current and start[0][:2] != current[:2]:
        start = [current, *start]
    for k, t in enumerate(times):
        route, s = start, s0 + v.speed * t
        lane = v.road.network.get_lane(concrete(route[0]))
        while len(route) > 1 and s > lane.length:
            s -= lane.length
            route = route[1:]
            lane = v.road.network.get_lane(concrete(route[0]))
        xy[k], heading[k] = lane.position(s, 0.0), lane.heading_at(s)
    return xy, heading


def blocks_when_stopping(v: RoadObject, other_pred: Prediction, other: RoadObject) -> bool:
    """Whether v, braking now at its comfortable deceleration, would come to rest in the other's path.

    The stop is at v^2 / 2b along v's route; the footprints are grown as in is_conflict_possible.
    """
    brake = abs(float(getattr(v, "COMFORT_ACC_MIN", -5.0))) or 5.0
    xy, heading = predict_along_route(v, np.array([max(v.speed, 0.0) / (2 * brake)]))
    rest = (xy[0], 1.5 * v.LENGTH, 0.9 * v.WIDTH, heading[0])
    for t in range(len(other_pred[0])):
        if np.hypot(*(other_pred[0][t] - xy[0])) > (v.LENGTH + other.LENGTH) * 1.5:
            continue
        box = (other_pred[0][t], 1.5 * other.LENGTH, 0.9 * other.WIDTH, other_pred[1][t])
        if utils.rotated_rectangles_intersect(rest, box):
            return True
    return False
