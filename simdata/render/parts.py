"""Vehicle shapes: per-class templates of boxes and coplanar details (glass, lights, tyres) as quads.

Template coordinates are fractions of the box: x of l and y of w in [-0.5, 0.5] (x forward, y left),
z of h in [0, 1] above the box bottom. Faces that can never be seen (bottoms, faces inside another part)
are left out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simdata.config import CLASSES

# Materials. BODY and CARGO take the vehicle's paint; the others have fixed colours.
BODY, CARGO, GLASS, HEADLIGHT, TAILLIGHT, TYRE = range(6)
MATERIAL_RGB = np.array(
    [(0, 0, 0), (0, 0, 0), (26, 30, 38), (242, 240, 218), (210, 24, 20), (20, 20, 22)], dtype=np.float64
)
EMISSIVE = np.array([False, False, False, True, True, False])  # lights ignore the sun

_CORNER_SIGNS = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)  # as geometry.box_corners


def footprints(boxes: np.ndarray) -> np.ndarray:
    """Footprint corners [N, 4, 2] of [N, >=7] boxes, in geometry.box_corners' order, without its einsum
    (which costs ~0.1 ms a call at these sizes; the renderer calls this every frame)."""
    local = _CORNER_SIGNS[None] * (boxes[:, None, 3:5] / 2)  # (N, 4, 2): l, w halves
    c, s = np.cos(boxes[:, 6, None]), np.sin(boxes[:, 6, None])  # (N, 1)
    x = c * local[..., 0] - s * local[..., 1] + boxes[:, 0, None]
    y = s * local[..., 0] + c * local[..., 1] + boxes[:, 1, None]
    return np.stack([x, y], axis=-1)


# Outward normals of the five drawable faces of a box.
_NORMALS = {"front": (1, 0, 0), "rear": (-1, 0, 0), "left": (0, 1, 0), "right": (0, -1, 0), "top": (0, 0, 1)}


@dataclass(frozen=True)
class Template:
    """F faces of one class, in drawing order within a part (each detail after its face).

    verts (F, 4, 3) fractions; normals (F, 3); material, part (F,) int; detail (F,) bool: a coplanar
    decal drawn over its face, which the face-index image skips (its face already covers those pixels).
    Two-part vehicles are split by a plane: part 1 lies where coord[split_axis] > split_frac (fractions);
    the part on the camera's side of that plane is drawn last. split_axis = -1: one part.
    """

    verts: np.ndarray
    normals: np.ndarray
    material: np.ndarray
    part: np.ndarray
    detail: np.ndarray
    split_axis: int
    split_frac: float


def _quad(face: str, fixed: float, s0: float, s1: float, t0: float, t1: float) -> list[list[float]]:
    """A quad in a face plane: front/rear span (s=y, t=z), left/right (s=x, t=z), top (s=x, t=y)."""
    st = [(s0, t0), (s1, t0), (s1, t1), (s0, t1)]
    if face in ("front", "rear"):
        return [[fixed, s, t] for s, t in st]
    if face in ("left", "right"):
        return [[s, fixed, t] for s, t in st]
    return [[s, t, fixed] for s, t in st]


class _Builder:
    def __init__(self) -> None:
        self.faces: list[tuple[list[list[float]], str, int, int, bool]] = []

    def box(self, part: int, ext: tuple[float, ...], materials: dict[str, int]) -> None:
        """Faces of the box ext = (x0, x1, y0, y1, z0, z1) named in materials (others are hidden)."""
        x0, x1, y0, y1, z0, z1 = ext
        spans = {
            "front": (x1, y0, y1, z0, z1),
            "rear": (x0, y0, y1, z0, z1),
            "left": (y1, x0, x1, z0, z1),
            "right": (y0, x0, x1, z0, z1),
            "top": (z1, x0, x1, y0, y1),
        }
        for face, material in materials.items():
            self.faces.append((_quad(face, *spans[face]), face, material, part, False))

    def detail(
        self, part: int, face: str, fixed: float, span: tuple[float, float, float, float], material: int
    ) -> None:
        self.faces.append((_quad(face, fixed, *span), face, material, part, True))

    def mirrored(
        self, part: int, face: str, fixed: float, span: tuple[float, float, float, float], material: int
    ) -> None:
        """A detail and its mirror image: across y for front/rear faces, across x for the sides."""
        s0, s1, t0, t1 = span
        self.detail(part, face, fixed, span, material)
        self.detail(part, face, fixed, (-s1, -s0, t0, t1), material)

    def build(self, split_axis: int = -1, split_frac: float = 0.0) -> Template:
        return Template(
            verts=np.array([f[0] for f in self.faces], dtype=np.float64),
            normals=np.array([_NORMALS[f[1]] for f in self.faces], dtype=np.float64),
            material=np.array([f[2] for f in self.faces], dtype=np.int64),
            part=np.array([f[3] for f in self.faces], dtype=np.int64),
            detail=np.array([f[4] for f in self.faces], dtype=bool),
            split_axis=split_axis,
            split_frac=split_frac,
        )


def _car() -> Template:
    """Body, then a glass cabin set back from the front (long bonnet ahead, short boot behind)."""
    b = _Builder()
    all_faces = {"front": BODY, "rear": BODY, "left": BODY, "right": BODY, "top": BODY}
    b.box(0, (-0.5, 0.5, -0.5, 0.5, 0.0, 0.52), all_faces)
    b.mirrored(0, "front", 0.5, (0.26, 0.45, 0.28, 0.4), HEADLIGHT)
    b.detail(0, "front", 0.5, (-0.2, 0.2, 0.16, 0.32), TYRE)  # grille
    b.mirrored(0, "rear", -0.5, (0.26, 0.46, 0.3, 0.42), TAILLIGHT)
    for face, y in (("left", 0.5), ("right", -0.5)):
        b.mirrored(0, face, y, (0.22, 0.38, 0.0, 0.26), TYRE)
    glass = {"front": GLASS, "rear": GLASS, "left": GLASS, "right": GLASS, "top": BODY}
    b.box(1, (-0.36, 0.14, -0.43, 0.43, 0.52, 1.0), glass)
    return b.build(split_axis=2, split_frac=0.52)


def _truck() -> Template:
    """A cab in front (lower, windscreen and headlights) and a taller cargo box behind (tail lights)."""
    b = _Builder()
    cargo = {"front": CARGO, "rear": CARGO, "left": CARGO, "right": CARGO, "top": CARGO}
    b.box(0, (-0.5, 0.27, -0.5, 0.5, 0.0, 1.0), cargo)
    b.mirrored(0, "rear", -0.5, (0.28, 0.46, 0.06, 0.12), TAILLIGHT)
    b.detail(0, "rear", -0.5, (-0.5, 0.5, 0.0, 0.05), TYRE)  # under-run bar
    for face, y in (("left", 0.5), ("right", -0.5)):
        b.detail(0, face, y, (-0.42, -0.3, 0.0, 0.17), TYRE)
        b.detail(0, face, y, (-0.28, -0.16, 0.0, 0.17), TYRE)
    b.box(1, (0.27, 0.5, -0.5, 0.5, 0.0, 0.78), {"front": BODY, "left": BODY, "right": BODY, "top": BODY})
    b.detail(1, "front", 0.5, (-0.44, 0.44, 0.46, 0.74), GLASS)
    b.mirrored(1, "front", 0.5, (0.3, 0.45, 0.1, 0.17), HEADLIGHT)
    for face, y in (("left", 0.5), ("right", -0.5)):
        b.detail(1, face, y, (0.36, 0.47, 0.46, 0.72), GLASS)
        b.detail(1, face, y, (0.33, 0.44, 0.0, 0.17), TYRE)
    return b.build(split_axis=0, split_frac=0.27)


def _bus() -> Template:
    """One long box: dark windscreen band in front, window bands along the sides, red lights behind."""
    b = _Builder()
    b.box(0, (-0.5, 0.5, -0.5, 0.5, 0.0, 1.0), {"front": BODY, "rear": BODY, "left": BODY, "right": BODY, "top": BODY})
    b.detail(0, "front", 0.5, (-0.46, 0.46, 0.4, 0.9), GLASS)
    b.mirrored(0, "front", 0.5, (0.3, 0.45, 0.08, 0.15), HEADLIGHT)
    b.detail(0, "rear", -0.5, (-0.38, 0.38, 0.6, 0.86), GLASS)
    b.mirrored(0, "rear", -0.5, (0.28, 0.46, 0.08, 0.2), TAILLIGHT)
    for face, y in (("left", 0.5), ("right", -0.5)):
        b.detail(0, face, y, (-0.44, 0.42, 0.5, 0.86), GLASS)
        b.detail(0, face, y, (0.26, 0.36, 0.0, 0.16), TYRE)
        b.detail(0, face, y, (-0.38, -0.26, 0.0, 0.16), TYRE)
    return b.build()


TEMPLATES: dict[str, Template] = {"car": _car(), "truck": _truck(), "bus": _bus()}


@dataclass(frozen=True)
class TemplateTable:
    """Every class's template padded to the same F faces, so all vehicles are placed in one pass.

    Indexed by class (CLASSES order): verts (C, F, 4, 3), normals (C, F, 3), material, part (C, F) int,
    detail, valid (C, F) bool (False on padding), split_axis (C,) int, split_frac (C,) float.
    """

    verts: np.ndarray
    normals: np.ndarray
    material: np.ndarray
    part: np.ndarray
    detail: np.ndarray
    valid: np.ndarray
    split_axis: np.ndarray
    split_frac: np.ndarray


def _stack(templates: list[Template]) -> TemplateTable:
    F = max(len(t.verts) for t in templates)

    def pad(a: np.ndarray) -> np.ndarray:
        return np.concatenate([a, np.zeros((F - len(a),) + a.shape[1:], dtype=a.dtype)])

    return TemplateTable(
        verts=np.stack([pad(t.verts) for t in templates]),
        normals=np.stack([pad(t.normals) for t in templates]),
        material=np.stack([pad(t.material) for t in templates]),
        part=np.stack([pad(t.part) for t in templates]),
        detail=np.stack([pad(t.detail) for t in templates]),
        valid=np.stack([np.arange(F) < len(t.verts) for t in templates]),
        split_axis=np.array([t.split_axis for t in templates]),
        split_frac=np.array([t.split_frac for t in templates]),
    )


TABLE = _stack([TEMPLATES[name] for name in CLASSES])
