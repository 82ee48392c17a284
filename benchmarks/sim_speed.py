"""Measures the simulation per scenario: time per keyframe, vehicles simulated and inside the BEV, crashes.

Run: python -m benchmarks.sim_speed [--seeds N] [--frames F] [--scenario NAME ...]
A measurement script, not a test: it prints one line per scenario.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from simdata.config import SCENARIOS, SimConfig
from simdata.geometry import invert_pose, transform_points
from simdata.sim.road import road_geometry
from simdata.sim.rollout import Episode

BEV_HALF_M = 50.0


def in_bev(ego_pose: np.ndarray, boxes: np.ndarray) -> int:
    """How many box centres lie in the 100 m x 100 m square around the ego (ego frame)."""
    if len(boxes) == 0:
        return 0
    xy = transform_points(invert_pose(ego_pose), boxes[:, :2])
    return int((np.abs(xy) < BEV_HALF_M).all(axis=1).sum())


def measure(cfg: SimConfig, scenario: str, seeds: range) -> dict[str, float]:
    """Mean figures over episodes: keyframe time (traffic + 5 substeps), and per-episode setup (scene,
    population, warm-up and road geometry)."""
    sim_s, setup_s, keyframes, total, bev, crashed_ids, ends = 0.0, 0.0, 0, [], [], 0, []
    for seed in seeds:
        t = time.perf_counter()
        ep = Episode(cfg, scenario, seed)
        ep.warm_up()
        setup_s += time.perf_counter() - t
        crashed: set[int] = set()
        n = 0
        while n < cfg.frames_per_episode:
            frame = ep.frame()
            total.append(len(frame.boxes))
            bev.append(in_bev(frame.ego_pose, frame.boxes))
            crashed |= {v.track_id for v in ep.road.vehicles if v.crashed}
            n += 1
            t = time.perf_counter()
            alive = n < cfg.frames_per_episode and ep.keyframe()
            sim_s += time.perf_counter() - t
            keyframes += int(n < cfg.frames_per_episode)
            if not alive:
                break
        crashed_ids += len(crashed)
        ends.append(ep.end_reason or "length")
        t = time.perf_counter()
        road_geometry(ep.road.network, np.array([[ep.ego.position[0], -ep.ego.position[1]]]))
        setup_s += time.perf_counter() - t
    return {
        "ms_per_keyframe": 1000 * sim_s / max(keyframes, 1),
        "setup_ms_per_episode": 1000 * setup_s / len(seeds),
        "vehicles": float(np.mean(total)),
        "in_bev": float(np.mean(bev)),
        "crashed_per_episode": crashed_ids / len(seeds),
        "ego_ended_early": sum(e != "length" for e in ends) / len(seeds),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--scenario", nargs="*", default=list(SCENARIOS))
    args = parser.parse_args(argv)
    cfg = dataclasses.replace(SimConfig(), frames_per_episode=args.frames)
    print(
        f"{'scenario':<13} {'ms/kf':>6} {'setup ms':>8} {'veh':>5} {'inBEV':>6} {'crashed/ep':>10} {'ended early':>11}"
    )
    for name in args.scenario:
        r = measure(cfg, name, range(args.seeds))
        print(
            f"{name:<13} {r['ms_per_keyframe']:6.1f} {r['setup_ms_per_episode']:8.0f} {r['vehicles']:5.1f} "
            f"{r['in_bev']:6.1f} {r['crashed_per_episode']:10.2f} {r['ego_ended_early']:11.0%}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
