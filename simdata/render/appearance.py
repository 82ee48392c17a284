"""Per-episode look of the rendered world: colours, sun, fog, and deterministic per-vehicle paint."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RGB = tuple[int, int, int]

# Common car paints (RGB), roughly in proportion to how often they appear on roads.
_PAINTS = np.array(
    [
        (232, 232, 230),  # white
        (236, 236, 234),
        (28, 28, 32),  # black
        (168, 171, 176),  # silver
        (110, 113, 118),  # grey
        (140, 142, 146),
        (165, 28, 30),  # red
        (34, 62, 150),  # blue
        (26, 36, 70),  # dark blue
        (44, 88, 54),  # green
        (190, 176, 142),  # beige
        (214, 176, 44),  # yellow
        (206, 104, 34),  # orange
        (122, 160, 198),  # light blue
    ],
    dtype=np.float64,
)
_U64 = np.uint64


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """A bijective 64-bit mixer; numpy uint64 arrays wrap on overflow, which is what a hash wants."""
    x = x + _U64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> _U64(30))) * _U64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> _U64(27))) * _U64(0x94D049BB133111EB)
    return x ^ (x >> _U64(31))


def _check_rgb(name: str, rgb: tuple[int, ...]) -> None:
    if len(rgb) != 3 or any(not 0 <= int(c) <= 255 for c in rgb):
        raise ValueError(f"Appearance.{name} must be three ints in [0, 255], got {rgb}")


@dataclass(frozen=True)
class Appearance:
    """Colours (RGB), lighting and fog of one episode.

    light_dir points from the scene towards the sun, in the world frame (unit length, z > 0).
    Face shade = ambient + diffuse * ((n . light + 1) / 2)^2 (half-Lambert, so no two face orientations
    look the same). Fog weight at distance d is 1 - exp(-d / fog_m), blended towards horizon_rgb.
    """

    ground_rgb: RGB = (92, 118, 64)
    asphalt_rgb: RGB = (86, 87, 92)
    marking_rgb: RGB = (228, 228, 220)
    sky_rgb: RGB = (118, 158, 214)  # towards the zenith
    horizon_rgb: RGB = (196, 206, 218)  # the haze at the horizon, also the fog colour
    light_dir: tuple[float, float, float] = (0.35, 0.25, 0.9)
    ambient: float = 0.62
    diffuse: float = 0.48
    fog_m: float = 400.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("ground_rgb", "asphalt_rgb", "marking_rgb", "sky_rgb", "horizon_rgb"):
            _check_rgb(name, getattr(self, name))
        if len(self.light_dir) != 3 or self.light_dir[2] <= 0:
            raise ValueError(f"Appearance.light_dir must be a 3-vector with z > 0, got {self.light_dir}")
        if self.ambient < 0 or self.diffuse < 0 or self.fog_m <= 0:
            raise ValueError("Appearance.ambient and diffuse must be >= 0 and fog_m > 0")

    @property
    def light_unit(self) -> np.ndarray:
        """[3] unit vector towards the sun, world frame."""
        v = np.asarray(self.light_dir, dtype=np.float64)
        return v / np.linalg.norm(v)

    def vehicle_colors(self, track_ids: np.ndarray) -> np.ndarray:
        """[N, 3] float RGB body paint of [N] track ids, a pure function of (seed, track id)."""
        ids = np.atleast_1d(np.asarray(track_ids)).astype(np.int64).astype(_U64)
        key = _splitmix64(_splitmix64(np.full(ids.shape, self.seed & 0xFFFFFFFF, dtype=_U64)) ^ ids)
        paint = _PAINTS[(key % _U64(len(_PAINTS))).astype(np.int64)]
        # Brightness jitter from other bits of the hash, so two white cars are not identical.
        jitter = ((key >> _U64(32)) & _U64(0xFFFF)).astype(np.float64) / 65535.0
        return np.clip(paint * (0.85 + 0.3 * jitter[:, None]), 0, 255)

    def vehicle_color(self, track_id: int) -> RGB:
        """(r, g, b) body paint of one vehicle; deterministic in (seed, track_id)."""
        r, g, b = (int(round(c)) for c in self.vehicle_colors(np.array([track_id]))[0])
        return r, g, b

    def fog_weight(self, dist_m: np.ndarray, range_m: np.ndarray, max_range_m: float) -> np.ndarray:
        """Fog weight in [0, 1] of points at camera distance dist_m and ego range range_m (same shapes).

        Beyond 80 % of max_range_m the weight ramps to 1, so the world fades into the haze before the
        ground texture (and the depth labels) end, instead of stopping at a visible edge.
        """
        w = 1.0 - np.exp(-np.asarray(dist_m, dtype=np.float64) / self.fog_m)
        t = np.clip((np.asarray(range_m, dtype=np.float64) - 0.8 * max_range_m) / (0.2 * max_range_m), 0, 1)
        return np.maximum(w, t * t * (3.0 - 2.0 * t))


def _jitter(rng: np.random.Generator, rgb: tuple[float, float, float], amount: float) -> RGB:
    out = np.clip(np.asarray(rgb) * rng.uniform(1 - amount, 1 + amount, size=3), 0, 255)
    r, g, b = (int(round(c)) for c in out)
    return r, g, b


def sample_appearance(rng: np.random.Generator) -> Appearance:
    """Draw one episode's look: grass or dry ground, asphalt shade, clear or overcast sky, sun, fog."""
    ground = [(92, 118, 64), (74, 104, 52), (128, 128, 76), (118, 104, 74)][int(rng.integers(4))]
    grey = rng.uniform(62, 118)
    asphalt = (grey, grey, grey * rng.uniform(1.0, 1.08))
    overcast = rng.random() < 0.3
    sky = (172.0, 178.0, 186.0) if overcast else (110.0, 154.0, 214.0)
    sky_rgb = _jitter(rng, sky, 0.08)
    haze = rng.uniform(0.45, 0.8)
    r, g, b = (float(c + (225 - c) * haze) for c in sky_rgb)  # haze: the sky washed out towards grey-white
    azimuth = rng.uniform(-np.pi, np.pi)
    elevation = rng.uniform(np.deg2rad(20), np.deg2rad(75))
    light = (
        float(np.cos(elevation) * np.cos(azimuth)),
        float(np.cos(elevation) * np.sin(azimuth)),
        float(np.sin(elevation)),
    )
    return Appearance(
        ground_rgb=_jitter(rng, ground, 0.12),
        asphalt_rgb=_jitter(rng, asphalt, 0.04),
        marking_rgb=_jitter(rng, (230, 230, 222), 0.05),
        sky_rgb=sky_rgb,
        horizon_rgb=_jitter(rng, (r, g, b), 0.03),
        light_dir=light,
        ambient=float(rng.uniform(0.5, 0.7)),  # sky light: faces turned from the sun stay readable
        diffuse=float(rng.uniform(0.35, 0.6)),
        fog_m=float(np.exp(rng.uniform(np.log(150.0), np.log(900.0)))),
        seed=int(rng.integers(2**31)),
    )
