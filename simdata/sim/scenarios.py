"""The six scenarios: which highway-env env builds the scene, how it is edited, and its traffic.

Each builder makes the env, resets it with the episode seed (highway-env's own randomness) and edits the
scene with our generator: dead ends extended, the ego's lane or route chosen, and per-episode traffic
speeds drawn. highway-env's vehicles are kept (re-made as SimVehicles by Traffic.adopt).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.exit_env import ExitEnv
from highway_env.envs.highway_env import HighwayEnv
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.envs.merge_env import MergeEnv
from highway_env.envs.racetrack_env import RacetrackEnv
from highway_env.envs.roundabout_env import RoundaboutEnv
from highway_env.road.lane import CircularLane, SineLane
from highway_env.road.road import LaneIndex

from simdata.config import SimConfig
from simdata.sim.network import extend_dead_ends
from simdata.sim.traffic import TrafficSpec
from simdata.sim.vehicles import CAR

EXTENSION_M = 600.0  # dead ends continue this far: more than an episode's drive at these speeds

Builder = Callable[[SimConfig, int, np.random.Generator], tuple[AbstractEnv, TrafficSpec, bool]]


def _common(cfg: SimConfig) -> dict[str, object]:
    # only the scene is used (we step the road ourselves); the frequency matters for intersection's warm-up,
    # and the cheapest observation saves reset() a pandas table
    return {
        "simulation_frequency": cfg.simulation_hz,
        "policy_frequency": 2,
        "observation": {"type": "Kinematics", "vehicles_count": 1, "features": ["presence"]},
    }


def _place_ego(
    env: AbstractEnv, lane_index: LaneIndex, route: list[LaneIndex] | None = None, s: float | None = None
) -> None:
    """Move the env's ego onto lane_index at s (default: its current longitudinal position)."""
    ego, lane = env.vehicle, env.road.network.get_lane(lane_index)
    s = lane.local_coordinates(ego.position)[0] if s is None else s
    ego.position = lane.position(s, 0.0)
    ego.heading = lane.heading_at(s)
    ego.lane_index = ego.target_lane_index = lane_index
    ego.lane = lane
    ego.route = route


def highway(cfg: SimConfig, seed: int, rng: np.random.Generator) -> tuple[AbstractEnv, TrafficSpec, bool]:
    """Dense, slow multi-lane traffic (the reference: 5 lanes at 8-16 m/s give ~13 vehicles in the BEV).

    0.036 vehicles per lane-metre is about IDM's equilibrium spacing at 10 m/s (5 m + 1.5 s x v + a length).
    """
    lanes = int(rng.integers(4, 7))
    env = HighwayEnv(config={**_common(cfg), "lanes_count": lanes, "vehicles_count": 0})
    env.reset(seed=seed)
    flow = float(rng.uniform(8.0, 13.0))
    return env, TrafficSpec((flow - 3.0, flow + 3.0), (flow - 1.0, flow + 2.0), 0.036, despawn_m=100.0), False


def exit_(cfg: SimConfig, seed: int, rng: np.random.Generator) -> tuple[AbstractEnv, TrafficSpec, bool]:
    """Six lanes with an exit ramp; half the egos take it (from the right lane, slowly, routed to 'exit').

    Lane speed limits fall from 26 m/s (lane 0) to 12 m/s on the right.
    """
    env = ExitEnv(config={**_common(cfg), "vehicles_count": 0})
    env.reset(seed=seed)
    for lane in env.road.network.lanes_list():  # highway-env slows the right lanes to 9 and 5.6 m/s: too slow
        lane.speed_limit = max(lane.speed_limit, 12.0)
    extend_dead_ends(env.road.network, EXTENSION_M)
    if rng.random() < 0.5:
        # 20-60 m before the 100 m exit lane, which it reaches within the episode at 9-12 m/s; route[0] has
        # no lane id, so MOBIL changes lanes freely, then ("1", "2", 6) pulls it onto the exit lane
        route = [("0", "1", None), ("1", "2", 6), ("2", "exit", 0)]
        _place_ego(env, ("0", "1", 5), route, s=400.0 - float(rng.uniform(20.0, 60.0)))  # type: ignore[arg-type]
        ego_speed = (9.0, 12.0)
    else:
        _place_ego(env, ("0", "1", int(rng.integers(0, 5))))
        ego_speed = (14.0, 22.0)
    return env, TrafficSpec((12.0, 24.0), ego_speed, 0.022), False


def merge(cfg: SimConfig, seed: int, rng: np.random.Generator) -> tuple[AbstractEnv, TrafficSpec, bool]:
    """Two lanes with an on-ramp joining from the right; the road continues past its end."""
    env = MergeEnv(config=_common(cfg))
    env.reset(seed=seed)
    extend_dead_ends(env.road.network, EXTENSION_M)
    return env, TrafficSpec((11.0, 17.0), (12.0, 17.0), 0.032), False


_ROUNDABOUT_EXITS = ("exr", "sxr", "nxr", "wxr")


def _roundabout_goal(index: LaneIndex, cls_id: int, rng: np.random.Generator) -> str | None:
    if index[1].endswith(("xs", "xr", "ext")):
        return None  # on an exit already
    side = index[0][0]  # s / e / n / w: do not go back where it came from
    return str(rng.choice([x for x in _ROUNDABOUT_EXITS if x[0] != side]))


def roundabout(cfg: SimConfig, seed: int, rng: np.random.Generator) -> tuple[AbstractEnv, TrafficSpec, bool]:
    """Two-lane roundabout. highway-env gives it no right of way (so IDM cars crash); here the ring has
    priority over the entries and the road is regulated like the intersection, at realistic speed limits.
    """
    env = RoundaboutEnv(config=_common(cfg))
    env.reset(seed=seed)
    for _from, to_dict in env.road.network.graph.items():
        for _to, lanes in to_dict.items():
            for lane in lanes:
                lane.priority = 0 if _from.endswith(("er", "es")) else 1  # entries give way
                ring, ramp = isinstance(lane, CircularLane), isinstance(lane, SineLane)
                lane.speed_limit = 9.0 if ring else 10.0 if ramp else 14.0  # ~4 m/s^2 in the ring
    extend_dead_ends(env.road.network, EXTENSION_M)
    env.vehicle.plan_route_to(str(rng.choice(["exr", "nxr", "wxr"])))
    # long bodies sweep the neighbouring ring lane, so trucks and buses keep the outer lane they enter on
    spec = TrafficSpec((7.0, 11.0), (7.0, 10.0), 0.024, destination=_roundabout_goal, heavy_lane_changes=False)
    return env, spec, True


def _intersection_spawn(index: LaneIndex) -> bool:
    return index[1].startswith("ir")  # the four entries, as highway-env's own spawning


def _intersection_goal(index: LaneIndex, cls_id: int, rng: np.random.Generator) -> str | None:
    if not index[1].startswith("ir"):
        return None  # not on an entry: keep its route / follow the road
    k = int(index[0][1:])
    if cls_id != CAR:
        return f"o{(k + 2) % 4}"  # 7-13 m bodies do not fit the 9 m and 13 m turn radii: trucks go straight
    return "o" + str(rng.choice([j for j in range(4) if j != k]))


def intersection(cfg: SimConfig, seed: int, rng: np.random.Generator) -> tuple[AbstractEnv, TrafficSpec, bool]:
    """Four-way intersection with right of way (RegulatedRoad); the ego's destination is random."""
    n0 = max(2, int(round(10 * cfg.traffic_density)))
    env = IntersectionEnv(config={**_common(cfg), "initial_vehicle_count": n0, "destination": None})
    env.reset(seed=seed)  # sets IDMVehicle class attributes; restored before the next episode
    extend_dead_ends(env.road.network, EXTENSION_M)
    spec = TrafficSpec(
        (7.0, 9.0),
        (8.0, 10.0),
        0.02,
        spawn_lane=_intersection_spawn,
        destination=_intersection_goal,
        stock_speeds=True,
    )
    return env, spec, False


def racetrack(cfg: SimConfig, seed: int, rng: np.random.Generator) -> tuple[AbstractEnv, TrafficSpec, bool]:
    """A closed two-lane circuit of constant-curvature turns."""
    env = RacetrackEnv(config={**_common(cfg), "other_vehicles": 1})
    env.reset(seed=seed)
    return env, TrafficSpec((6.0, 10.0), (7.0, 10.0), 0.028), False


BUILDERS: dict[str, Builder] = {
    "highway": highway,
    "exit": exit_,
    "merge": merge,
    "roundabout": roundabout,
    "intersection": intersection,
    "racetrack": racetrack,
}


def build_scene(
    scenario: str, cfg: SimConfig, seed: int, rng: np.random.Generator
) -> tuple[AbstractEnv, TrafficSpec, bool]:
    """(env after reset and edits, its traffic, whether its road must be regulated) for a scenario name."""
    if scenario not in BUILDERS:
        raise ValueError(f"unknown scenario {scenario!r}; known: {', '.join(BUILDERS)}")
    return BUILDERS[scenario](cfg, seed, rng)
