"""simdata.sim: timing, ids, bodies, determinism, traffic, roads, episode ends; fast paths vs highway-env."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from highway_env.envs.highway_env import HighwayEnv
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.envs.racetrack_env import RacetrackEnv
from highway_env.envs.roundabout_env import RoundaboutEnv
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle

from simdata.config import SCENARIOS, SimConfig
from simdata.geometry import invert_pose, transform_points, wrap_angle, yaw_of
from simdata.scene import EpisodeTrace
from simdata.sim import Episode, simulate_episode
from simdata.sim.fastroad import FastRoadNetwork, make_fast
from simdata.sim.pristine import class_attribute_drift, restore_class_attributes
from simdata.sim.road import road_geometry
from simdata.sim.traffic import footprint, footprints
from simdata.sim.vehicles import BODIES, CAR, SimVehicle, footprints_overlap


def in_bev(ego_pose: np.ndarray, boxes: np.ndarray) -> int:
    """How many box centres lie in the 100 m x 100 m square around the ego."""
    if len(boxes) == 0:
        return 0
    xy = transform_points(invert_pose(ego_pose), boxes[:, :2])
    return int((np.abs(xy) < 50.0).all(axis=1).sum())


SHORT = dataclasses.replace(SimConfig(), frames_per_episode=8)


@pytest.fixture(scope="module")
def highway_trace() -> EpisodeTrace:
    return simulate_episode(SHORT, "highway", 0)


@pytest.fixture(autouse=True)
def _pristine_classes():
    yield
    restore_class_attributes()  # tests that build intersection envs directly leave IDMVehicle edited


def inside_quad(p: np.ndarray, quads: np.ndarray) -> bool:
    """Whether point p [2] lies in any convex quad of [Q, 4, 2] (either winding)."""
    edge = np.roll(quads, -1, axis=1) - quads  # (Q, 4, 2)
    rel = p[None, None] - quads
    cross = edge[..., 0] * rel[..., 1] - edge[..., 1] * rel[..., 0]  # (Q, 4)
    return bool(((cross >= -1e-9).all(1) | (cross <= 1e-9).all(1)).any())


def car(road, lane, s: float, lateral: float = 0.0, speed: float = 0.0, crashed: bool = False) -> SimVehicle:
    """A 4.5 m car put by hand at (s, lateral) on lane."""
    v = SimVehicle(road, lane.position(s, lateral), lane.heading_at(s), speed)
    v.set_body(CAR, 4.5, 1.8, 1.5)
    v.track_id, v.crashed = 90_000 + len(road.vehicles), crashed
    road.vehicles.append(v)
    return v


def assert_same_trace(a: EpisodeTrace, b: EpisodeTrace) -> None:
    assert (a.end_reason, len(a)) == (b.end_reason, len(b))
    assert np.array_equal(a.road.quads, b.road.quads) and np.array_equal(a.road.markings, b.road.markings)
    for fa, fb in zip(a.frames, b.frames):
        for name in ("ego_pose", "boxes", "track_ids", "classes"):
            x, y = getattr(fa, name), getattr(fb, name)
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), name


def test_keyframes_are_exactly_half_a_second_apart():
    ep = Episode(SHORT, "highway", 0)
    ep.warm_up()
    assert ep.substeps == 20 and ep.substeps_per_keyframe == 5  # 2 s of warm-up, 0.5 s keyframes at 10 Hz
    for _ in range(4):
        ep.traffic.manage(ep.ego)
        start, t0, travelled = ep.ego.position.copy(), ep.time_s, 0.0
        for _ in range(ep.substeps_per_keyframe):
            travelled += ep.ego.speed * ep.dt  # each substep moves by the speed it starts with
            ep.advance(1)
        assert ep.time_s - t0 == pytest.approx(0.5, abs=1e-12)
        moved = float(np.hypot(*(ep.ego.position - start)))
        assert moved == pytest.approx(travelled, rel=5e-3)  # 7/15 s per keyframe would be 7 % short


def test_track_ids_unique_persistent_and_motion_plausible(highway_trace):
    frames = highway_trace.frames
    body: dict[int, tuple] = {}
    for f in frames:
        assert len(np.unique(f.track_ids)) == len(f.track_ids) and (f.track_ids > 0).all()  # ego (0) not a box
        assert not (np.hypot(*(f.boxes[:, :2] - f.ego_pose[:2, 3]).T) < 1.0).any()
        for tid, cls, b in zip(f.track_ids, f.classes, f.boxes):
            assert body.setdefault(int(tid), (int(cls), *b[3:6])) == (int(cls), *b[3:6])  # same vehicle
    for f0, f1 in zip(frames, frames[1:]):
        common, i0, i1 = np.intersect1d(f0.track_ids, f1.track_ids, return_indices=True)
        assert len(common) >= 5
        step = f1.boxes[i1, :2] - f0.boxes[i0, :2]
        speed = np.maximum(np.hypot(*f0.boxes[i0, 7:9].T), np.hypot(*f1.boxes[i1, 7:9].T))
        assert (np.hypot(*step.T) <= speed * 0.5 + 0.5).all()
        moving = speed > 2.0  # velocities are in world axes: they point where the boxes go
        assert ((step[moving] * f0.boxes[i0][moving, 7:9]).sum(1) > 0).all()


def test_bodies_lie_in_their_class_ranges_and_trucks_occur():
    cfg = dataclasses.replace(SHORT, truck_fraction=0.3, bus_fraction=0.15)
    trace = simulate_episode(cfg, "highway", 1)
    classes = np.concatenate([f.classes for f in trace.frames])
    boxes = np.concatenate([f.boxes for f in trace.frames])
    assert set(np.unique(classes)) == {0, 1, 2}
    for c, rng in BODIES.items():
        b = boxes[classes == c]
        for col, (lo, hi) in zip((3, 4, 5), (rng.length_m, rng.width_m, rng.height_m)):
            assert (b[:, col] >= lo).all() and (b[:, col] <= hi).all()
    assert np.allclose(boxes[:, 2], boxes[:, 5] / 2)
    cars_only = simulate_episode(dataclasses.replace(SHORT, truck_fraction=0.0, bus_fraction=0.0), "merge", 1)
    assert all((f.classes == CAR).all() for f in cars_only.frames)


def test_same_seed_is_bit_identical_even_after_an_intersection_episode_and_seeds_differ(highway_trace):
    first = simulate_episode(SHORT, "highway", 5)
    crossing = simulate_episode(SHORT, "intersection", 3)
    assert_same_trace(first, simulate_episode(SHORT, "highway", 5))
    assert_same_trace(crossing, simulate_episode(SHORT, "intersection", 3))
    assert not np.array_equal(highway_trace.frames[-1].ego_pose, first.frames[-1].ego_pose)  # seed 0 vs 5


def test_intersection_class_attribute_edits_are_undone():
    IntersectionEnv(config={"simulation_frequency": 10}).reset(seed=0)  # edits IDMVehicle's class attributes
    assert "IDMVehicle.DISTANCE_WANTED" in class_attribute_drift() and IDMVehicle.COMFORT_ACC_MAX == 6
    restore_class_attributes()
    assert class_attribute_drift() == {}
    assert (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN) == (10.0, 3.0, -5.0)


def test_dense_highway_keeps_traffic_around_the_ego():
    trace = simulate_episode(dataclasses.replace(SHORT, frames_per_episode=24), "highway", 2)
    assert len(trace) == 24 and np.mean([in_bev(f.ego_pose, f.boxes) for f in trace.frames[-6:]]) >= 8


def test_vehicles_never_spawn_overlapping():
    ep = Episode(SHORT, "highway", 3)
    fp = footprints(ep.road.vehicles)
    assert not any(footprints_overlap(tuple(fp[k]), np.delete(fp, k, axis=0)).any() for k in range(len(fp)))
    for _ in range(10):
        before = set(map(id, ep.road.vehicles))
        ep.traffic.manage(ep.ego)
        old = footprints([v for v in ep.road.vehicles if id(v) in before])
        assert not any(footprints_overlap(footprint(v), old).any() for v in ep.road.vehicles if id(v) not in before)
        ep.advance(ep.substeps_per_keyframe)


def test_stuck_vehicles_stay_while_near_and_go_when_far():
    ep = Episode(SHORT, "highway", 4)
    lane = ep.road.network.get_lane(ep.ego.lane_index)
    s = lane.local_coordinates(ep.ego.position)[0]
    near_wreck, far_wreck = car(ep.road, lane, s + 40, crashed=True), car(ep.road, lane, s + 85, crashed=True)
    near_offroad, far_offroad = car(ep.road, lane, s + 20, 40.0), car(ep.road, lane, s + 80, -40.0)
    ep.traffic.manage(ep.ego)
    kept = {id(v) for v in ep.road.vehicles}
    assert id(near_wreck) in kept and id(near_offroad) in kept
    assert id(far_wreck) not in kept and id(far_offroad) not in kept


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_every_scenario_runs_on_a_world_frame_road(scenario):
    trace = simulate_episode(dataclasses.replace(SHORT, frames_per_episode=7), scenario, 0)
    assert trace.scenario == scenario and len(trace) >= 1
    assert trace.road.quads.ndim == 3 and trace.road.quads.shape[1:] == (4, 2) and len(trace.road.quads) > 0
    assert trace.road.markings.shape[1:] == (2, 2) and len(trace.road.markings) > 0
    for f in trace.frames:
        assert f.ego_pose.shape == (4, 4) and f.boxes.shape == (len(f.track_ids), 9)
        assert f.track_ids.dtype == np.int64 and f.classes.dtype == np.int64
        assert inside_quad(f.ego_pose[:2, 3], trace.road.quads)  # the flipped road lies under the ego
    assert sum(len(f.boxes) for f in trace.frames) > 0


def test_headings_are_wrapped_and_the_ego_yaw_follows_its_motion():
    trace = simulate_episode(dataclasses.replace(SHORT, frames_per_episode=40), "racetrack", 0)
    yaws = np.array([yaw_of(f.ego_pose) for f in trace.frames])
    assert np.ptp(np.unwrap(yaws)) > np.pi and np.ptp(yaws) > np.pi  # it turned through +-pi: wrapping matters
    for f in trace.frames:
        assert ((f.boxes[:, 6] >= -np.pi) & (f.boxes[:, 6] < np.pi)).all()
    for f0, f1, y0, y1 in zip(trace.frames, trace.frames[1:], yaws, yaws[1:]):
        step = f1.ego_pose[:2, 3] - f0.ego_pose[:2, 3]
        if np.hypot(*step) > 1.0:
            mid = y0 + wrap_angle(y1 - y0) / 2
            assert abs(wrap_angle(np.arctan2(step[1], step[0]) - mid)) < 0.25  # the bicycle model slips a little


def test_ego_crash_ends_the_episode():
    ep = Episode(dataclasses.replace(SHORT, warmup_s=0.0), "highway", 0)
    lane = ep.road.network.get_lane(ep.ego.lane_index)
    car(ep.road, lane, lane.local_coordinates(ep.ego.position)[0] + 7.0)  # stopped, too close to brake for
    trace = ep.run()
    assert trace.end_reason == "ego_crashed" and 1 <= len(trace) < SHORT.frames_per_episode


def test_ego_leaving_the_road_ends_the_episode():
    ep = Episode(dataclasses.replace(SHORT, warmup_s=0.0), "highway", 0)
    ep.ego.position += np.array([0.0, 60.0])
    assert (trace := ep.run()).end_reason == "ego_offroad" and len(trace) == 1


def test_markings_follow_line_types():
    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([0, 0], [100, 0], line_types=(LineType.STRIPED, LineType.CONTINUOUS_LINE)))
    road = road_geometry(net, np.array([[50.0, 0.0]]), 150.0)
    assert len(road.quads) == 20 and np.allclose(road.quads.reshape(-1, 2).max(0), [100, 2])
    y = road.markings[:, :, 1]
    dashes, solid = road.markings[(y > 0).all(1)], road.markings[(y < 0).all(1)]  # side 0 (-w/2): y = +2
    assert len(dashes) + len(solid) == len(road.markings) and np.allclose(dashes[..., 1], 2.0)
    lengths = np.diff(dashes[:, :, 0], axis=1)[:, 0]
    assert np.allclose(lengths[:-1], 3.0) and 0 < lengths[-1] <= 3.0  # the last dash stops at the lane end
    assert np.allclose(np.diff(dashes[:, 0, 0]), 4.33) and len(dashes) == 24
    assert np.isclose(np.diff(solid[:, :, 0], axis=1).sum(), 100.0)


def _highway_scene(fast: bool) -> Road:
    env = HighwayEnv(config={"lanes_count": 4, "vehicles_count": 20, "vehicles_density": 2.0})
    env.reset(seed=7)
    cls = SimVehicle if fast else IDMVehicle
    road = env.road
    road.vehicles[:] = [
        cls(road, v.position, v.heading, 12.0, target_lane_index=v.lane_index, target_speed=13.0 + (k % 5))
        for k, v in enumerate(road.vehicles)
    ]
    return make_fast(road) if fast else road


def test_fast_road_and_sim_vehicle_agree_with_highway_env():
    stock, fast = _highway_scene(False), _highway_scene(True)
    for _ in range(40):
        for road in (stock, fast):
            road.act()
            road.step(0.1)
    assert np.allclose([v.position for v in stock.vehicles], [v.position for v in fast.vehicles], atol=1e-6)
    assert [v.crashed for v in stock.vehicles] == [v.crashed for v in fast.vehicles]


@pytest.mark.parametrize("env_cls, connected", [(RacetrackEnv, False), (RoundaboutEnv, False), (RacetrackEnv, True)])
def test_fast_neighbour_search_matches_highway_env(env_cls, connected):
    # connected lanes: highway-env's lane of the same id equals the continuing lane on the racetrack only
    env = env_cls(config={"simulation_frequency": 10})
    env.reset(seed=1)
    road = make_fast(env.road)
    road.neighbour_vehicles_connected_lanes = connected
    for _ in range(10):
        road.act()
        road.step(0.1)
    road.act()
    assert not any(v.crashed for v in road.vehicles)  # wrecks are seen more widely on purpose
    for v in road.vehicles:
        for lane_index in {v.lane_index, *road.network.side_lanes(v.lane_index)}:
            fast = road.neighbour_vehicles(v, lane_index)
            stock = Road.neighbour_vehicles(road, v, lane_index)
            assert fast[0] is stock[0] and fast[1] is stock[1]


@pytest.mark.parametrize("env_cls", [HighwayEnv, RoundaboutEnv])  # every lane tried / pruned by boxes
def test_closest_lane_matches_highway_env(env_cls):
    env = env_cls()
    env.reset(seed=0)
    fast = FastRoadNetwork(env.road.network.graph)
    rng = np.random.default_rng(0)
    lo, hi = np.array([-100.0, -100.0]), np.array([300.0, 100.0])
    for _ in range(300):
        p, h = rng.uniform(lo, hi), float(rng.uniform(-4, 4))
        for heading in (h, None):
            assert fast.get_closest_lane_index(p, heading) == RoadNetwork.get_closest_lane_index(fast, p, heading)


def test_fast_right_of_way_matches_highway_env():
    envs = [IntersectionEnv(config={"simulation_frequency": 10, "initial_vehicle_count": 14}) for _ in range(2)]
    for env in envs:
        env.reset(seed=4)
    stock, fast = envs[0].road, make_fast(envs[1].road)
    fast.refined_rules = False  # our changes to the rule; without them it is highway-env's
    yielded = 0
    for _ in range(60):  # a regulation pass every 5 substeps
        for road in (stock, fast):
            road.act()
            road.step(0.1)
        flags = [[getattr(v, "is_yielding", False) for v in road.vehicles] for road in (stock, fast)]
        assert flags[0] == flags[1]
        yielded += sum(flags[0])
    assert yielded > 0
    assert np.allclose([v.position for v in stock.vehicles], [v.position for v in fast.vehicles], atol=1e-9)


def test_ramp_car_sees_a_stopped_car_past_the_joint():
    """Regression: searching the next road's lane of the same id, a car on the merge ramp (id 0) missed the car
    stopped on the ramp's continuation (id 2) and drove into it."""
    ep = Episode(SHORT, "merge", 0)
    road = ep.road
    ramp, cont = road.network.get_lane(("k", "b", 0)), road.network.get_lane(("b", "c", 2))
    road.vehicles[:] = [ep.ego]
    stopped = car(road, cont, 8.0)  # more than highway-env's 5 m past the joint
    mover = car(road, ramp, ramp.length - 4.0, speed=9.0)
    road.act()
    assert road.neighbour_vehicles(mover)[0] is stopped
    assert Road.neighbour_vehicles(road, mover)[0] is None  # highway-env's own search misses it
