"""Renderer tests on hand-made scenes: visibility per camera, exact depth, occlusion, heading cues, road."""

from __future__ import annotations

import numpy as np
import pytest

from simdata.cameras import CAMERA_NAMES, build_rig
from simdata.config import CLASSES, CameraConfig
from simdata.geometry import pose_matrix
from simdata.render import Appearance, RenderedFrame, Renderer, sample_appearance
from simdata.scene import RoadGeometry

FL, F, FR, BL, B, BR = range(6)
CAR, TRUCK, BUS = (CLASSES.index(c) for c in ("car", "truck", "bus"))
FRONT_MOUNT_X = 1.7  # CAM_FRONT sits 1.7 m ahead of the ego centre, 1.6 m up
NO_ROAD = RoadGeometry(np.zeros((0, 4, 2)), np.zeros((0, 2, 2)))
APP = Appearance()
CLEAR = Appearance(fog_m=1e9)  # no fog: flat colours can be compared exactly


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(build_rig(CameraConfig(height_px=96, width_px=256)))


def box(x: float, y: float, yaw: float = 0.0, l: float = 4.5, w: float = 1.9, h: float = 1.5) -> list[float]:
    return [x, y, h / 2, l, w, h, yaw, 0.0, 0.0]


def render(
    r: Renderer,
    boxes: list[list[float]],
    classes: list[int] | None = None,
    ids: list[int] | None = None,
    road: RoadGeometry = NO_ROAD,
    pose: np.ndarray | None = None,
    app: Appearance = APP,
) -> RenderedFrame:
    n = len(boxes)
    return r.render(
        road,
        np.eye(4) if pose is None else pose,
        np.array(boxes, dtype=np.float64).reshape(n, 9),
        np.array(ids if ids is not None else range(1, n + 1)),
        np.array(classes if classes is not None else [CAR] * n),
        app,
    )


def test_output_shapes_and_types(renderer: Renderer) -> None:
    out = render(renderer, [box(20, 0)])
    assert out.images.shape == (6, 3, 96, 256) and out.images.dtype == np.uint8
    assert out.depth.shape == (6, 96, 256) and out.depth.dtype == np.float32
    assert out.instance.shape == (6, 96, 256) and out.instance.dtype == np.uint16
    assert renderer.rig.names == CAMERA_NAMES


def test_box_ahead_is_seen_by_the_front_camera_only(renderer: Renderer) -> None:
    inst = render(renderer, [box(20, 0)], ids=[7]).instance
    rows, cols = np.nonzero(inst[F] == 7)
    assert len(cols) > 100
    assert abs(cols.mean() + 0.5 - 128) < 3  # centred on the principal point
    assert not (inst[[BL, B, BR]] != 0).any()


def test_box_behind_is_seen_by_back_cameras_only(renderer: Renderer) -> None:
    inst = render(renderer, [box(-20, 0)], ids=[3]).instance
    assert (inst[B] == 3).sum() > 50
    assert not (inst[[FL, F, FR]] != 0).any()


def test_depth_of_the_rear_face_is_its_camera_z(renderer: Renderer) -> None:
    x, l = 20.0, 4.5
    out = render(renderer, [box(x, 0, l=l)])
    rear_z = x - l / 2 - FRONT_MOUNT_X  # 16.05 m
    # Rows of the body's rear face (0.1 m to 0.7 m up) at the centre column, from the rig's projection.
    uv, _, _ = renderer.rig.project(np.array([[x - l / 2, 0, 0.1], [x - l / 2, 0, 0.7]]))
    rows = np.arange(int(np.ceil(uv[F, 1, 1])), int(uv[F, 0, 1]))
    assert len(rows) >= 4
    assert np.allclose(out.depth[F, rows, 128], rear_z, atol=0.03)
    seen = out.instance[F] == 1
    assert out.depth[F][seen].min() == pytest.approx(rear_z, abs=0.03)
    assert out.depth[F][seen].max() < x + l / 2 - FRONT_MOUNT_X


def test_ground_depth_matches_the_flat_ground_hit_and_sky_is_zero(renderer: Renderer) -> None:
    out = render(renderer, [])
    f = 128 / np.tan(np.deg2rad(65 / 2))
    cy = 0.3 * 96
    row = 80
    assert out.depth[F, row, 128] == pytest.approx(1.6 * f / (row + 0.5 - cy), rel=1e-4)  # 6.22 m
    assert (out.depth[:, 0] == 0).all()  # the top row looks above the horizon
    assert (out.instance == 0).all()


def test_near_box_occludes_far_box(renderer: Renderer) -> None:
    near, far = box(12, 0), box(30, 0, l=10, w=2.5, h=3.6)
    alone_near = render(renderer, [near], ids=[1])
    alone_far = render(renderer, [far], [TRUCK], ids=[2])
    for order in ([near, far], [far, near]):  # the input order must not matter
        ids = [1, 2] if order[0] is near else [2, 1]
        classes = [CAR, TRUCK] if order[0] is near else [TRUCK, CAR]
        both = render(renderer, order, classes, ids=ids)
        overlap = (alone_near.instance[F] == 1) & (alone_far.instance[F] == 2)
        assert overlap.sum() > 100
        assert (both.instance[F][overlap] == 1).all()
        assert np.allclose(both.depth[F][overlap], alone_near.depth[F][overlap], atol=1e-3)
        far_only = (alone_far.instance[F] == 2) & (alone_near.instance[F] == 0)
        assert far_only.sum() > 20 and (both.instance[F][far_only] == 2).all()


def test_truck_cab_hides_cargo_when_seen_from_the_front(renderer: Renderer) -> None:
    """Within a truck, the part on the camera's side of the cab/cargo plane must be drawn last."""
    x, l = 25.0, 10.0
    toward = render(renderer, [box(x, 0, yaw=np.pi, l=l, w=2.5, h=3.6)], [TRUCK])
    uv, _, _ = renderer.rig.project(np.array([[x - l / 2, 0, 0.3]]))  # low on the cab's front face
    r, c = int(uv[F, 0, 1]), int(uv[F, 0, 0])
    assert toward.depth[F, r, c] == pytest.approx(x - l / 2 - FRONT_MOUNT_X, abs=0.03)
    away = render(renderer, [box(x, 0, l=l, w=2.5, h=3.6)], [TRUCK])  # only the cargo's rear is visible
    seen = away.instance[F] == 1
    assert seen.sum() > 200
    assert np.allclose(away.depth[F][seen], x - l / 2 - FRONT_MOUNT_X, atol=0.03)


def _plain_id(app: Appearance) -> int:
    """A track id whose paint is a mid grey/blue: no red, no white, clearly brighter than glass."""
    for tid in range(1, 200):
        r, g, b = app.vehicle_color(tid)
        if r < 130 and max(r, g, b) < 200 and r + g + b > 240:
            return tid
    raise AssertionError("no plain paint found")


def test_front_and_rear_of_a_car_look_different(renderer: Renderer) -> None:
    tid, x, l = _plain_id(APP), 12.0, 4.5
    rear = render(renderer, [box(x, 0, yaw=0.0, l=l)], ids=[tid])  # driving away: we see its back
    front = render(renderer, [box(x, 0, yaw=np.pi, l=l)], ids=[tid])  # driving towards us

    def count(out: RenderedFrame, test: np.ndarray) -> int:
        return int((test & (out.instance[F] == tid)).sum())

    for out, rear_view in ((rear, True), (front, False)):
        r, g, b = out.images[F].astype(int)
        red = count(out, (r > 150) & (g < 80) & (b < 80))
        white = count(out, (r > 200) & (g > 200) & (b > 170))
        assert (red > 3) == rear_view and (white > 3) != rear_view  # tail lights / headlights
    # The cabin is set back: 1 m in from the nearest face, the body's top is bonnet seen from the
    # front, but under the cabin seen from behind, where the ray meets the rear window first.
    uv, _, _ = renderer.rig.project(np.array([[x - l / 2 + 1.0, 0.0, 0.52 * 1.5]]))
    row, col = int(uv[F, 0, 1]), int(uv[F, 0, 0])
    nearest, glass_ahead, glass_behind = (x - l / 2 + k * l - FRONT_MOUNT_X for k in (0.0, 0.36, 0.14))
    assert nearest < front.depth[F, row, col] < glass_ahead - 0.1  # the bonnet, before the windscreen
    assert rear.depth[F, row, col] == pytest.approx(glass_behind, abs=0.03)  # the (vertical) rear window
    assert front.images[F, :, row, col].astype(int).sum() > rear.images[F, :, row, col].astype(int).sum() + 60


def test_road_marking_and_offroad_ground(renderer: Renderer) -> None:
    quads = np.array([[(-50, -6), (80, -6), (80, 6), (-50, 6)], [(10, -6), (30, -6), (30, 2), (10, 2)]], float)
    road = RoadGeometry(quads, np.array([[(0, 3), (60, 3)]], dtype=float))
    img = render(renderer, [], road=road, app=CLEAR).images[F].transpose(1, 2, 0).astype(int)  # (h, w, 3)
    asphalt, grass, paint = (np.array(c) for c in (CLEAR.asphalt_rgb, CLEAR.ground_rgb, CLEAR.marking_rgb))
    assert np.abs(img[85, 128] - asphalt).max() <= 1  # lower middle: the road under the ego
    uv, _, _ = renderer.rig.project(np.array([[20, 0, 0], [20, 3, 0], [25, 10, 0]]))
    (c0, r0), (c1, r1), (c2, r2) = uv[F].astype(int)
    assert np.abs(img[r0, c0] - asphalt).max() <= 1  # where the two quads overlap: no even-odd hole
    near_mark = img[r1 - 1 : r1 + 2, c1 - 1 : c1 + 2].reshape(-1, 3).sum(-1).max()
    assert near_mark > (asphalt.sum() + paint.sum()) / 2
    assert np.abs(img[r2, c2] - grass).max() <= 1  # off the road
    hazy = render(renderer, [], road=road).images[F].transpose(1, 2, 0).astype(int)
    assert np.abs(hazy[r2, c2] - APP.horizon_rgb).sum() < np.abs(img[r2, c2] - APP.horizon_rgb).sum()  # fog


def test_same_inputs_same_arrays_and_appearance_changes_only_pixels(renderer: Renderer) -> None:
    boxes = [box(15, 2), box(-10, -3, yaw=0.3), box(30, -4, l=10, w=2.5, h=3.6)]
    classes = [CAR, CAR, BUS]
    a, b = (render(renderer, boxes, classes) for _ in range(2))
    for name in ("images", "depth", "instance"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    other = render(renderer, boxes, classes, app=sample_appearance(np.random.default_rng(5)))
    assert not np.array_equal(a.images, other.images)
    assert np.array_equal(a.instance, other.instance) and np.array_equal(a.depth, other.depth)


def test_pixel_count_shrinks_with_distance(renderer: Renderer) -> None:
    near = (render(renderer, [box(10, 0)]).instance == 1).sum()
    far = (render(renderer, [box(40, 0)]).instance == 1).sum()
    assert near > 4 * far > 0


def test_ego_pose_moves_the_world_not_the_cameras(renderer: Renderer) -> None:
    pose = pose_matrix(100.0, -40.0, 0.7)  # ego -> world
    world = pose @ np.array([20.0, 1.0, 0.0, 1.0])
    moved = render(renderer, [box(world[0], world[1], yaw=0.7 + 0.2)], pose=pose)
    still = render(renderer, [box(20, 1, yaw=0.2)])
    assert (moved.instance == still.instance).mean() > 0.999
    assert np.allclose(moved.depth, still.depth, atol=1e-3)


def test_vehicle_beside_the_ego_is_clipped_not_dropped(renderer: Renderer) -> None:
    """A truck alongside crosses the side cameras' near planes: clipping keeps it, with positive depth."""
    out = render(renderer, [box(0, -3.2, l=10, w=2.5, h=3.6)], [TRUCK])
    seen = out.instance[FR] == 1
    assert seen.mean() > 0.5
    assert (out.depth[FR][seen] > 0).all() and np.isfinite(out.depth).all()


def test_vehicle_colour_is_deterministic_and_seeded() -> None:
    a, b = Appearance(seed=1), Appearance(seed=2)
    assert a.vehicle_color(5) == Appearance(seed=1).vehicle_color(5)
    assert any(a.vehicle_color(t) != b.vehicle_color(t) for t in range(1, 10))
    assert len({a.vehicle_color(t) for t in range(1, 40)}) > 8


def test_sample_appearance_varies_and_validates() -> None:
    looks = [sample_appearance(np.random.default_rng(s)) for s in range(6)]
    assert len({lk.asphalt_rgb for lk in looks}) == 6 and len({lk.seed for lk in looks}) == 6
    with pytest.raises(ValueError):
        Appearance(light_dir=(0.0, 0.0, -1.0))
