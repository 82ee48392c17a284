"""The simulated vehicle: highway-env's IDM/MOBIL driver with a body (class, length, width, height) and a track id.

SimVehicle re-states IDMVehicle's per-substep maths (act, acceleration, steering, step) with Python floats,
because numpy's per-call overhead on scalars dominated the simulation; the formulas are highway-env 1.12.1's
(tests/simdata/test_sim.py checks that both agree). Two changes of behaviour: the jam gap (highway-env
measures DISTANCE_WANTED centre to centre for two 5 m cars; SimVehicle bumper to bumper, so trucks and
buses keep a real gap), and SimVehicle never reverses (highway-env lets IDM drive backwards).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from highway_env.road.road import LaneIndex
from highway_env.utils import not_zero
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import RoadObject

from simdata.config import CLASSES, SimConfig
from simdata.sim.lanes import local_coordinates_1

CAR, TRUCK, BUS = (CLASSES.index(c) for c in ("car", "truck", "bus"))


@dataclass(frozen=True)
class BodyRange:
    """Uniform ranges (lo, hi) in metres of one class's body."""

    length_m: tuple[float, float]
    width_m: tuple[float, float]
    height_m: tuple[float, float]


BODIES: dict[int, BodyRange] = {
    CAR: BodyRange((3.8, 5.2), (1.7, 2.0), (1.4, 1.8)),
    TRUCK: BodyRange((7.0, 12.0), (2.4, 2.6), (3.0, 3.8)),
    BUS: BodyRange((10.0, 13.0), (2.5, 2.6), (3.0, 3.4)),
}


def draw_class(rng: np.random.Generator, cfg: SimConfig) -> int:
    """A class index (into CLASSES) with the config's truck and bus fractions."""
    u = rng.random()
    return TRUCK if u < cfg.truck_fraction else BUS if u < cfg.truck_fraction + cfg.bus_fraction else CAR


def draw_body(rng: np.random.Generator, cls_id: int) -> tuple[float, float, float]:
    """(length, width, height) in metres, uniform in the class's ranges."""
    b = BODIES[cls_id]
    return float(rng.uniform(*b.length_m)), float(rng.uniform(*b.width_m)), float(rng.uniform(*b.height_m))


class SimVehicle(IDMVehicle):
    """IDM + MOBIL vehicle with a class, a body and a persistent track id (0 until the traffic assigns one)."""

    HEIGHT: float = 1.5
    cls_id: int
    track_id: int
    cruise_speed: float  # its own desired speed; target_speed drops to 0 while it yields
    speed: float
    heading: float
    impact: np.ndarray | None
    target_lane_index: LaneIndex
    route: list[LaneIndex] | None
    MIN_SPEED = 0.0  # highway-env allows reversing (-40 m/s); IDM then backs stopped cars into their followers

    def set_body(self, cls_id: int, length_m: float, width_m: float, height_m: float) -> None:
        """Per-instance size; collisions read LENGTH, WIDTH and diagonal, steering reads LENGTH."""
        self.cls_id = cls_id
        self.LENGTH, self.WIDTH, self.HEIGHT = length_m, width_m, height_m
        self.diagonal = math.hypot(length_m, width_m)

    def desired_gap(self, ego_vehicle: Vehicle, front_vehicle: RoadObject = None, projected: bool = True) -> float:
        # bumper-to-bumper jam gap: highway-env's DISTANCE_WANTED includes two 5 m half-lengths
        d0 = self.DISTANCE_WANTED - ControlledVehicle.LENGTH + (ego_vehicle.LENGTH + front_vehicle.LENGTH) / 2
        ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
        ve, he = ego_vehicle.speed, ego_vehicle.heading
        if projected:
            vf, hf = front_vehicle.speed, front_vehicle.heading
            dv = (ve * math.cos(he) - vf * math.cos(hf)) * math.cos(he)
            dv += (ve * math.sin(he) - vf * math.sin(hf)) * math.sin(he)
        else:
            dv = ve - front_vehicle.speed
        return d0 + ve * self.TIME_WANTED + ve * dv / (2 * math.sqrt(ab))

    def acceleration(
        self, ego_vehicle: ControlledVehicle, front_vehicle: Vehicle = None, rear_vehicle: Vehicle = None
    ) -> float:
        if not ego_vehicle or not isinstance(ego_vehicle, Vehicle):
            return 0.0
        target = getattr(ego_vehicle, "target_speed", 0)
        lane = ego_vehicle.lane
        if lane and lane.speed_limit is not None:
            target = min(max(target, 0.0), lane.speed_limit)
        ratio = max(ego_vehicle.speed, 0.0) / abs(not_zero(target))
        acc = self.COMFORT_ACC_MAX * (1 - ratio**self.DELTA)
        if front_vehicle:
            x, y = float(ego_vehicle.position[0]), float(ego_vehicle.position[1])
            s_front = local_coordinates_1(lane, float(front_vehicle.position[0]), float(front_vehicle.position[1]))[0]
            d = s_front - local_coordinates_1(lane, x, y)[0]  # lane_distance_to, on the ego's lane
            # That is meaningless for a leader found on another road (connected lanes, or the target lane
            # of a lane change): projected on a ring lane, a car 60 m down the exit road is "5 m ahead", and
            # s wraps on a circular lane of more than half a turn. The road distance is never shorter than
            # the straight one, less one lane of lateral offset (so neighbours on the same road keep d).
            e = math.hypot(float(front_vehicle.position[0]) - x, float(front_vehicle.position[1]) - y)
            d = e if d <= 0.0 else max(d, e - 4.0)
            acc -= self.COMFORT_ACC_MAX * (self.desired_gap(ego_vehicle, front_vehicle) / not_zero(d)) ** 2
        return acc

    def steering_control(self, target_lane_index: tuple[str, str, int]) -> float:
        lane = self.road.network.get_lane(target_lane_index)
        s, r = local_coordinates_1(lane, float(self.position[0]), float(self.position[1]))
        future_heading = float(lane.heading_at(s + self.speed * self.TAU_PURSUIT))
        speed = not_zero(self.speed)
        heading_command = math.asin(min(max(-self.KP_LATERAL * r / speed, -1.0), 1.0))
        heading_ref = future_heading + min(max(heading_command, -math.pi / 4), math.pi / 4)
        rate = self.KP_HEADING * ((heading_ref - self.heading + math.pi) % (2 * math.pi) - math.pi)
        slip = math.asin(min(max(self.LENGTH / 2 / speed * rate, -1.0), 1.0))
        steering = math.atan(2 * math.tan(slip))
        return min(max(steering, -self.MAX_STEERING_ANGLE), self.MAX_STEERING_ANGLE)

    def act(self, action: dict | str | None = None) -> None:
        if self.crashed:
            return
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        steering = self.steering_control(self.target_lane_index)
        front, rear = self.road.neighbour_vehicles(self, self.lane_index)
        acc = self.acceleration(ego_vehicle=self, front_vehicle=front, rear_vehicle=rear)
        if self.lane_index != self.target_lane_index:  # changing lane: respect both lanes' leaders
            front, rear = self.road.neighbour_vehicles(self, self.target_lane_index)
            acc = min(acc, self.acceleration(ego_vehicle=self, front_vehicle=front, rear_vehicle=rear))
        acc = min(max(acc, -self.ACC_MAX), self.ACC_MAX)
        Vehicle.act(self, {"steering": steering, "acceleration": acc})

    def step(self, dt: float) -> None:
        self.timer += dt
        self.clip_actions()
        beta = math.atan(0.5 * math.tan(self.action["steering"]))
        speed, heading = self.speed, self.heading
        self.position[0] += speed * math.cos(heading + beta) * dt
        self.position[1] += speed * math.sin(heading + beta) * dt
        if self.impact is not None:
            self.position += self.impact
            self.crashed = True
            self.impact = None
        self.heading = heading + speed * math.sin(beta) / (self.LENGTH / 2) * dt
        self.speed = max(speed + self.action["acceleration"] * dt, self.MIN_SPEED)
        self.on_state_update()

    def follow_road(self) -> None:
        here = self.target_lane_index
        if not self.road.network.get_lane(here).after_end(self.position):
            return
        network, graph = self.road.network, self.road.network.graph
        nxt = network.next_lane(here, route=self.route, position=self.position, np_random=self.road.np_random)
        width = len(graph[nxt[0]][nxt[1]])
        if self.route is not None and width < len(graph[here[0]][here[1]]) and here[2] != _lane_into(graph, here, nxt):
            # in the wrong lane for a narrower road (an exit): rather than cut across, stay on a wider road
            # (go round the roundabout again) and re-plan to the same destination
            goal = self.route[-1][1] if self.route else nxt[1]
            wider = [t for t, lanes in graph[here[1]].items() if len(lanes) > width and t != here[0]]
            if wider:
                lane_id, _ = network.next_lane_given_next_road(*here, wider[0], None, self.position)
                nxt = (here[1], wider[0], lane_id)
                path = network.shortest_path(wider[0], goal) if goal != wider[0] else []
                self.route = [nxt] + [(path[i], path[i + 1], None) for i in range(len(path) - 1)]
        self.target_lane_index = nxt

    def mobil(self, lane_index: tuple[str, str, int]) -> bool:
        goal = self._exit_lane_id()
        if goal is None:
            if not super().mobil(lane_index):
                return False
            # highway-env's MOBIL only weighs the gain, so a blocked car may swerve into a stopped one: also
            # require the change to be safe for itself
            preceding, _ = self.road.neighbour_vehicles(self, lane_index)
            return self.acceleration(ego_vehicle=self, front_vehicle=preceding) >= -self.LANE_CHANGE_MAX_BRAKING_IMPOSED
        # about to leave a multi-lane road for a narrower one (a roundabout exit): only move towards the
        # lane that leads there, if that is safe for both (highway-env's rule for a route with a lane id);
        # otherwise vehicles cut across the outer lane from the inner one at the exit
        here = self.target_lane_index[2]
        if lane_index[2] == here or (lane_index[2] > here) != (goal > here) or goal == here:
            return False
        preceding, following = self.road.neighbour_vehicles(self, lane_index)
        if self.acceleration(ego_vehicle=following, front_vehicle=self) < -self.LANE_CHANGE_MAX_BRAKING_IMPOSED:
            return False
        return self.acceleration(ego_vehicle=self, front_vehicle=preceding) >= -self.LANE_CHANGE_MAX_BRAKING_IMPOSED

    def _exit_lane_id(self, lookahead: int = 3) -> int | None:
        """The lane id of the current road that leads into a narrower road within `lookahead` roads, if any."""
        if not self.route:
            return None
        graph = self.road.network.graph
        here = self.lane_index
        count = len(graph[here[0]][here[1]])
        prev = here
        for road in [r for r in self.route if r[:2] != here[:2]][:lookahead]:
            lanes = len(graph[road[0]][road[1]])
            if lanes < count:
                return _lane_into(graph, prev, road)
            if lanes != count:
                return None
            prev = road
        return None

    @property
    def ground_velocity(self) -> tuple[float, float]:
        """(vx, vy) of the body in highway-env's frame, including the bicycle model's slip angle."""
        beta = math.atan(0.5 * math.tan(float(self.action["steering"])))
        return self.speed * math.cos(self.heading + beta), self.speed * math.sin(self.heading + beta)


def _lane_into(graph: dict, road: tuple, nxt: tuple) -> int:
    """The id of road's lane whose end is nearest the start of the next road (its lane 0)."""
    start = graph[nxt[0]][nxt[1]][0].position(0.0, 0.0)
    ends = [np.hypot(*(ln.position(ln.length, 0.0) - start)) for ln in graph[road[0]][road[1]]]
    return int(np.argmin(ends))


def footprints_overlap(
    box: tuple[float, float, float, float, float], others: np.ndarray, margin_m: float = 0.0
) -> np.ndarray:
    """Whether a footprint (x, y, heading, length, width) overlaps any of [K, 5] others, each grown by margin.

    Separating-axis test on oriented rectangles -> [K] bool.
    """
    if len(others) == 0:
        return np.zeros(0, dtype=bool)
    o = np.asarray(others, dtype=np.float64)
    a = np.broadcast_to(np.asarray(box, dtype=np.float64), o.shape)
    half = np.stack([a[:, 3:5], o[:, 3:5]]) / 2 + margin_m  # (2, K, 2): half length, half width
    axes = np.stack([np.cos(a[:, 2]), np.sin(a[:, 2]), np.cos(o[:, 2]), np.sin(o[:, 2])], -1)  # (K, 4)
    ux = np.stack([axes[:, 0:2], axes[:, 2:4]])  # (2, K, 2) length axes
    uy = np.stack([-ux[..., 1], ux[..., 0]], -1)  # (2, K, 2) width axes
    d = o[:, :2] - a[:, :2]  # (K, 2)
    separated = np.zeros(len(o), dtype=bool)
    for axis in (ux[0], uy[0], ux[1], uy[1]):  # each (K, 2)
        reach = np.zeros(len(o))
        for k in range(2):  # both rectangles' projections on this axis
            reach += half[k, :, 0] * np.abs((ux[k] * axis).sum(-1)) + half[k, :, 1] * np.abs((uy[k] * axis).sum(-1))
        separated |= np.abs((d * axis).sum(-1)) > reach
    return ~separated
