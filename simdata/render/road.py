"""The road of one episode prepared for painting: lane strips as outlines, and culling by distance.

A lane is a strip of convex quads sharing edges (simdata.sim.road lays each quad out as left[k], left[k+1],
right[k+1], right[k]). Drawing a run of such quads as one polygon, its outline, takes one cv2 call instead
of one per quad (curved lanes have a quad every metre), and is exact: a strip is a simple polygon. Quads
that do not chain are drawn alone. Separate strips are separate calls, so where lanes overlap nothing is
lost to fillPoly's even-odd rule.
"""

from __future__ import annotations

import numpy as np

from simdata.scene import RoadGeometry

MAX_RUN = 32  # quads per outline: short enough that a strip never winds onto itself (ring lanes)


def _circles(points: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Bounding circles (centres [K, 2], radii [K]) of K point sets."""
    if not points:
        return np.zeros((0, 2)), np.zeros(0)
    centres = np.stack([p.mean(axis=0) for p in points])
    radii = np.array([np.linalg.norm(p - c, axis=1).max() for p, c in zip(points, centres)])
    return centres, radii


class RoadLayout:
    """Outlines (world [V_k, 2] each) of the road's strips and its marking segments, with bounding circles."""

    def __init__(self, road: RoadGeometry) -> None:
        quads = np.asarray(road.quads, dtype=np.float64).reshape(-1, 4, 2)
        self.markings = np.asarray(road.markings, dtype=np.float64).reshape(-1, 2, 2)
        self.source = (road, road.quads, road.markings)  # what this layout was built from
        chained = np.zeros(len(quads), dtype=bool)  # quad i continues quad i - 1
        if len(quads) > 1:
            same = lambda a, b: (np.abs(a - b) < 1e-6).all(axis=-1)  # noqa: E731
            chained[1:] = same(quads[:-1, 1], quads[1:, 0]) & same(quads[:-1, 2], quads[1:, 3])
        self.outlines: list[np.ndarray] = []
        start = 0
        for i in range(1, len(quads) + 1):
            if i == len(quads) or not chained[i] or i - start == MAX_RUN:
                run = quads[start:i]  # (k, 4, 2)
                left = np.concatenate([run[:1, 0], run[:, 1]])  # (k + 1, 2)
                right = np.concatenate([run[:1, 3], run[:, 2]])
                self.outlines.append(np.concatenate([left, right[::-1]]))
                start = i
        self._outline_circles = _circles(self.outlines)
        self._mark_circles = _circles(list(self.markings))

    def built_from(self, road: RoadGeometry) -> bool:
        return self.source[0] is road and self.source[1] is road.quads and self.source[2] is road.markings

    def near(self, xy: np.ndarray, reach_m: float) -> tuple[list[np.ndarray], np.ndarray]:
        """Outlines and markings [M, 2, 2] that come within reach_m of the world point xy [2]."""
        (oc, orad), (mc, mrad) = self._outline_circles, self._mark_circles
        keep_o = np.hypot(oc[:, 0] - xy[0], oc[:, 1] - xy[1]) < reach_m + orad
        keep_m = np.hypot(mc[:, 0] - xy[0], mc[:, 1] - xy[1]) < reach_m + mrad
        return [self.outlines[i] for i in np.flatnonzero(keep_o)], self.markings[keep_m]
