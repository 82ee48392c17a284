"""Lane coordinates for highway-env's lane types, vectorised or in plain floats: the simulation's hot path.

highway-env evaluates `lane.local_coordinates` one point at a time; the simulation spends most of its time
there. The formulas below are the same as highway-env 1.12.1's StraightLane, SineLane and CircularLane; any
other lane type falls back to highway-env's own per-point method.
"""

from __future__ import annotations

import math

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane


def wrap_to_pi(a: np.ndarray) -> np.ndarray:
    return ((a + np.pi) % (2 * np.pi)) - np.pi  # highway_env.utils.wrap_to_pi, on arrays


def local_coordinates(lane: AbstractLane, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lane coordinates (s, r), each [K], of [K, 2] world points (highway-env frame)."""
    kind = type(lane)
    if kind is StraightLane or kind is SineLane:
        assert isinstance(lane, StraightLane)
        dx, dy = xy[:, 0] - lane.start[0], xy[:, 1] - lane.start[1]
        s = dx * lane.direction[0] + dy * lane.direction[1]
        r = dx * lane.direction_lateral[0] + dy * lane.direction_lateral[1]
        if isinstance(lane, SineLane):
            r = r - lane.amplitude * np.sin(lane.pulsation * s + lane.phase)
        return s, r
    if kind is CircularLane:
        assert isinstance(lane, CircularLane)
        dx, dy = xy[:, 0] - lane.center[0], xy[:, 1] - lane.center[1]
        phi = lane.start_phase + wrap_to_pi(np.arctan2(dy, dx) - lane.start_phase)
        s = lane.direction * (phi - lane.start_phase) * lane.radius
        r = lane.direction * (lane.radius - np.sqrt(dx * dx + dy * dy))
        return s, r
    coords = np.array([lane.local_coordinates(p) for p in xy], dtype=np.float64).reshape(-1, 2)
    return coords[:, 0], coords[:, 1]


def _params(lane: AbstractLane) -> tuple[float, ...]:
    """The lane's geometry as Python floats, computed once and kept on the lane (lanes are immutable)."""
    p: tuple[float, ...] | None = lane.__dict__.get("_simdata_params")
    if p is None:
        if isinstance(lane, StraightLane):
            sine = isinstance(lane, SineLane)
            p = (
                *map(float, (*lane.start, *lane.direction, *lane.direction_lateral)),
                float(lane.amplitude) if sine else 0.0,
                float(lane.pulsation) if sine else 0.0,
                float(lane.phase) if sine else 0.0,
            )
        elif isinstance(lane, CircularLane):
            p = (*map(float, lane.center), float(lane.start_phase), float(lane.direction), float(lane.radius))
        else:
            p = ()
        lane.__dict__["_simdata_params"] = p
    return p


def local_coordinates_1(lane: AbstractLane, x: float, y: float) -> tuple[float, float]:
    """Lane coordinates (s, r) of one world point, with Python floats (no numpy call overhead)."""
    kind = type(lane)
    if kind is StraightLane or kind is SineLane:
        x0, y0, dx_, dy_, lx, ly, amp, pul, pha = _params(lane)
        dx, dy = x - x0, y - y0
        s = dx * dx_ + dy * dy_
        r = dx * lx + dy * ly
        if amp:
            r -= amp * math.sin(pul * s + pha)
        return s, r
    if kind is CircularLane:
        cx, cy, phase0, direction, radius = _params(lane)
        dx, dy = x - cx, y - cy
        phi = phase0 + ((math.atan2(dy, dx) - phase0 + math.pi) % (2 * math.pi) - math.pi)
        return direction * (phi - phase0) * radius, direction * (radius - math.sqrt(dx * dx + dy * dy))
    s_, r_ = lane.local_coordinates(np.array([x, y]))
    return float(s_), float(r_)


def positions(lane: AbstractLane, s: np.ndarray, lateral: float | np.ndarray = 0.0) -> np.ndarray:
    """World points [K, 2] (highway-env frame) of lane coordinates s [K] at the given lateral offset."""
    s = np.asarray(s, dtype=np.float64)
    lat = np.broadcast_to(np.asarray(lateral, dtype=np.float64), s.shape)
    kind = type(lane)
    if kind is StraightLane or kind is SineLane:
        assert isinstance(lane, StraightLane)
        if isinstance(lane, SineLane):
            lat = lat + lane.amplitude * np.sin(lane.pulsation * s + lane.phase)
        return lane.start[None] + s[:, None] * lane.direction[None] + lat[:, None] * lane.direction_lateral[None]
    if kind is CircularLane:
        assert isinstance(lane, CircularLane)
        phi = lane.direction * s / lane.radius + lane.start_phase
        rho = lane.radius - lat * lane.direction
        return lane.center[None] + rho[:, None] * np.stack([np.cos(phi), np.sin(phi)], -1)
    return np.array([lane.position(si, li) for si, li in zip(s, lat)], dtype=np.float64).reshape(-1, 2)


def is_curved(lane: AbstractLane) -> bool:
    """Whether the lane's centre line bends (sampled finely) or is straight (sampled coarsely)."""
    return type(lane) is not StraightLane
