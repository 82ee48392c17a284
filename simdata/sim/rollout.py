"""The keyframe loop: build a scene, let the traffic drive, and record the ego pose and every other vehicle.

We never call env.step() (observations, rewards and its frequency truncation are not wanted): env.reset()
builds the scene, then each keyframe is exactly keyframe_s * simulation_hz substeps of road.act(); road.step().
"""

from __future__ import annotations

import numpy as np

from simdata.config import SCENARIOS, SimConfig
from simdata.geometry import from_highway, pose_matrix, wrap_angle
from simdata.scene import EpisodeTrace, FrameState
from simdata.sim.fastroad import FastRegulatedRoad, make_fast
from simdata.sim.pristine import restore_class_attributes
from simdata.sim.road import road_geometry
from simdata.sim.scenarios import build_scene
from simdata.sim.traffic import Traffic
from simdata.sim.vehicles import SimVehicle

OUR_STREAM = 0x5EED  # mixed into the seed: our generator must not replay env.np_random (the same PCG64 stream)
ROAD_RADIUS_M = 150.0


class Episode:
    """One episode in progress: the scene, the traffic and the simulated clock (in substeps)."""

    def __init__(self, cfg: SimConfig, scenario: str, seed: int) -> None:
        if scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}")
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        restore_class_attributes()  # whatever ran before in this process (intersection-v0 edits IDMVehicle)
        self.cfg, self.scenario, self.seed = cfg, scenario, seed
        self.rng = np.random.default_rng([seed, OUR_STREAM])
        env, spec, regulated = build_scene(scenario, cfg, seed, self.rng)
        self.road = make_fast(env.road, regulated=regulated)
        # look for leaders / followers across lane-segment joints too (highway-env 1.12's option): without
        # it, short curved segments (racetrack, roundabout) hide the car just behind a joint from MOBIL
        self.road.neighbour_vehicles_connected_lanes = True
        self.traffic = Traffic(self.road, spec, cfg, self.rng)
        self.ego: SimVehicle = self.traffic.adopt(env.vehicle)
        self.traffic.populate(self.ego)
        if isinstance(self.road, FastRegulatedRoad):
            self.road.enforce_road_rules()  # right of way before the first substep, not after 0.5 s
        self.dt = 1.0 / cfg.simulation_hz
        self.substeps_per_keyframe = int(round(cfg.keyframe_s * cfg.simulation_hz))
        self.substeps = 0
        self.end_reason: str | None = None

    @property
    def time_s(self) -> float:
        """Simulated time since the scene was built."""
        return self.substeps / self.cfg.simulation_hz

    def advance(self, substeps: int) -> bool:
        """Run substeps of the road (stopping early if the ego crashes or leaves the road); False once ended."""
        for _ in range(substeps):
            if self.end_reason is not None:
                return False
            self.road.act()
            self.road.step(self.dt)
            self.substeps += 1
            if self.ego.crashed:
                self.end_reason = "ego_crashed"
            elif not self.road.network.table.on_any_lane(self.ego.position)[0]:
                self.end_reason = "ego_offroad"
        return self.end_reason is None

    def keyframe(self) -> bool:
        """Manage the traffic, then simulate one keyframe interval; False if the episode ended in it."""
        self.traffic.manage(self.ego)
        return self.advance(self.substeps_per_keyframe)

    def warm_up(self) -> bool:
        """Simulate cfg.warmup_s (traffic managed every keyframe interval) before the first keyframe."""
        left = int(round(self.cfg.warmup_s * self.cfg.simulation_hz))
        while left > 0 and self.end_reason is None:
            self.traffic.manage(self.ego)
            n = min(left, self.substeps_per_keyframe)
            self.advance(n)
            left -= n
        return self.end_reason is None

    def frame(self) -> FrameState:
        """The current state: ego pose and the boxes of all other vehicles, in the world frame."""
        ego = self.ego
        pose = pose_matrix(*from_highway(ego.position[0], ego.position[1], ego.heading))
        others = [v for v in self.road.vehicles if v is not ego]
        boxes = np.zeros((len(others), 9), dtype=np.float64)  # (N, 9) x, y, z, l, w, h, yaw, vx, vy
        for i, v in enumerate(others):
            vx, vy = v.ground_velocity
            h = v.HEIGHT
            boxes[i] = (v.position[0], -v.position[1], h / 2, v.LENGTH, v.WIDTH, h, -v.heading, vx, -vy)
        boxes[:, 6] = wrap_angle(boxes[:, 6])
        ids = np.array([v.track_id for v in others], dtype=np.int64)
        classes = np.array([v.cls_id for v in others], dtype=np.int64)
        return FrameState(ego_pose=pose, boxes=boxes, track_ids=ids, classes=classes)

    def run(self) -> EpisodeTrace:
        """Warm up, then record up to cfg.frames_per_episode keyframes, keyframe_s apart, until the ego ends."""
        self.warm_up()
        # frame 0 is recorded even if the ego ended during warm-up, so that a trace is never empty
        frames = [self.frame()]
        while self.end_reason is None and len(frames) < self.cfg.frames_per_episode and self.keyframe():
            frames.append(self.frame())
        ego_xy = np.array([f.ego_pose[:2, 3] for f in frames])
        road = road_geometry(self.road.network, ego_xy, ROAD_RADIUS_M)
        return EpisodeTrace(self.scenario, self.seed, road, frames, self.end_reason or "length")


def simulate_episode(cfg: SimConfig, scenario: str, seed: int) -> EpisodeTrace:
    """One episode of `scenario`: the same (cfg, scenario, seed) gives the same trace, bit for bit."""
    return Episode(cfg, scenario, seed).run()
