"""Road-network edits and samples: extending dead ends, and points along every lane (spawn candidates).

Several scenarios end their roads in the grass (merge after 460 m, the exit ramp, roundabout and
intersection exits); vehicles, the ego included, would drive off and the episode would end early. The
intersection's exits are worse: their end node is the start of the opposite entry, so highway-env's
next_lane turns vehicles around into it. extend_dead_ends() continues such roads straight on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.road.lane import AbstractLane, StraightLane
from highway_env.road.road import LaneIndex, RoadNetwork

from simdata.geometry import wrap_angle
from simdata.sim.lanes import is_curved, positions


def _continues(lane: AbstractLane, network: RoadNetwork, end_node: str) -> bool:
    """Whether some lane leaving end_node starts near where lane ends, heading about the same way.

    "Near": roundabout entries end 4.5 m from the ring lane they join; an intersection exit ends 4 m from
    the opposite entry, which heads back (180 degrees).
    """
    end = lane.position(lane.length, 0.0)
    heading = lane.heading_at(lane.length)
    for successors in network.graph.get(end_node, {}).values():
        for nxt in successors:
            close = np.hypot(*(nxt.position(0.0, 0.0) - end)) < 8.0
            if close and abs(float(wrap_angle(nxt.heading_at(0.0) - heading))) < np.pi / 3:
                return True
    return False


def extend_dead_ends(network: RoadNetwork, length_m: float) -> list[tuple[str, str]]:
    """Continue every road none of whose lanes continues with straight lanes of length_m; returns new roads.

    Each new road keeps the lane count, widths, line types and speed limits, so lane ids carry over.
    """
    added = []
    roads = [(f, t) for f, to_dict in network.graph.items() for t in to_dict]
    for _from, _to in roads:
        lanes = network.graph[_from][_to]
        if any(_continues(lane, network, _to) for lane in lanes):
            continue
        node = f"{_from}>{_to}>ext"
        for lane in lanes:
            end = lane.position(lane.length, 0.0)
            h = lane.heading_at(lane.length)
            ext = StraightLane(
                end,
                end + length_m * np.array([np.cos(h), np.sin(h)]),
                width=lane.width_at(lane.length),
                line_types=list(lane.line_types),
                forbidden=lane.forbidden,
                speed_limit=lane.speed_limit,
                priority=lane.priority,
            )
            network.add_lane(_to, node, ext)
        added.append((_to, node))
    return added


@dataclass(frozen=True)
class LaneSamples:
    """Points every step_m along every lane centre (highway-env frame).

    xy: [P, 2]; s: [P] longitudinal coordinate; lane: [P] index into `indexes`.
    """

    xy: np.ndarray
    s: np.ndarray
    lane: np.ndarray
    indexes: list[LaneIndex]
    step_m: float


def sample_lanes(network: RoadNetwork, step_m: float = 5.0) -> LaneSamples:
    """Centre-line points of every lane, step_m apart, starting half a step in."""
    xy: list[np.ndarray] = []
    ss: list[np.ndarray] = []
    which: list[np.ndarray] = []
    indexes: list[LaneIndex] = []
    for _from, to_dict in network.graph.items():
        for _to, lanes in to_dict.items():
            for _id, lane in enumerate(lanes):
                s = np.arange(step_m / 2, lane.length, step_m)
                xy.append(positions(lane, s))
                ss.append(s)
                which.append(np.full(len(s), len(indexes)))
                indexes.append((_from, _to, _id))
    return LaneSamples(np.concatenate(xy), np.concatenate(ss), np.concatenate(which), indexes, step_m)


def sampling_step(lane: AbstractLane, straight_m: float = 5.0, curved_m: float = 1.0) -> float:
    """How finely to sample a lane's outline: coarse on straight lanes, fine on curved ones."""
    return curved_m if is_curved(lane) else straight_m
