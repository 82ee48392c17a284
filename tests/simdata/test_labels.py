import numpy as np
import pytest

from simdata.config import GridConfig, LabelConfig
from simdata.geometry import BEVGrid, pose_matrix
from simdata.labels import backward_flow, rasterise_drivable, rasterise_instances
from simdata.sample import build_labels, window_presents
from tests.helpers import make_shard, straight_episode

GRID = BEVGrid.from_config(GridConfig(resolution_m=0.5))
LABELS = LabelConfig(min_visible_pixels=10)


def box(x, y, yaw=0.0, l=4.5, w=2.0, vx=0.0, vy=0.0):
    return [x, y, 0.8, l, w, 1.6, yaw, vx, vy]


def test_axis_aligned_box_covers_the_hand_counted_cells():
    # 4 m x 2 m box centred on a cell corner at (10, 5): 8 x 4 cells of 0.5 m
    inst = rasterise_instances(GRID, np.array([box(10.0, 5.0, l=4.0, w=2.0)]), np.array([3]))
    assert (inst == 3).sum() == 32
    rows, cols = np.nonzero(inst == 3)
    centres = GRID.cell_to_ego(np.stack([cols, rows], -1))
    assert centres[:, 0].min() == pytest.approx(8.25) and centres[:, 0].max() == pytest.approx(11.75)
    assert centres[:, 1].min() == pytest.approx(4.25) and centres[:, 1].max() == pytest.approx(5.75)


@pytest.mark.parametrize("yaw", [0.3, 0.785, 1.2, -2.0])
def test_rotated_box_rasterises_to_its_area(yaw):
    l, w = 9.0, 2.5
    inst = rasterise_instances(GRID, np.array([box(-12.3, 7.1, yaw, l=l, w=w)]), np.array([1]))
    area_cells = l * w / GRID.resolution_m**2
    assert abs((inst == 1).sum() - area_cells) / area_cells < 0.08


def test_translation_flow_points_back_by_the_displacement():
    now = np.array([box(10.0, 0.0)])
    prev = np.array([box(8.0, -1.0)])
    inst = rasterise_instances(GRID, now, np.array([1]))
    flow, mask = backward_flow(GRID, inst, now, prev, np.array([1]))
    assert mask.sum() == (inst == 1).sum() > 0
    assert flow[0][mask] == pytest.approx(-4.0)  # -2 m along x = -4 cells
    assert flow[1][mask] == pytest.approx(-2.0)
    assert not flow[:, ~mask].any()


def test_rotation_flow_is_rigid():
    # the box turned by +90 deg about its centre: the point at its front (+x) came from its right side (-y)
    now = np.array([box(0.25, 20.25, 0.0, l=6.0, w=2.0)])
    prev = np.array([box(0.25, 20.25, -np.pi / 2, l=6.0, w=2.0)])
    inst = rasterise_instances(GRID, now, np.array([1]))
    flow, mask = backward_flow(GRID, inst, now, prev, np.array([1]))
    col, row = np.round(GRID.ego_to_cell(np.array([2.75, 20.25]))).astype(int)  # 2.5 m ahead of the centre
    assert mask[row, col]
    # p - c = (2.5, 0) rotated by -90 deg -> (0, -2.5): the flow is (-2.5, -2.5) m = (-5, -5) cells
    assert flow[:, row, col] == pytest.approx([-5.0, -5.0])


def test_flow_of_every_cell_lands_on_the_same_instance_one_frame_earlier():
    rng = np.random.default_rng(3)
    n = 12
    boxes = []
    for _ in range(n):
        x, y = rng.uniform(-40, 40, 2)  # unpacked: mypy cannot count the arguments of box(*array, ...)
        boxes.append(box(x, y, rng.uniform(-np.pi, np.pi), rng.uniform(4, 12)))
    now = np.array(boxes)
    prev = now.copy()
    prev[:, :2] -= rng.uniform(-3, 3, size=(n, 2))
    prev[:, 6] -= rng.uniform(-0.3, 0.3, size=n)
    ids = np.arange(1, n + 1)
    inst_now = rasterise_instances(GRID, now, ids)
    flow, mask = backward_flow(GRID, inst_now, now, prev, ids)
    rows, cols = np.nonzero(mask)
    assert len(rows) > 200
    landed = GRID.cell_to_ego(np.stack([cols + flow[0, rows, cols], rows + flow[1, rows, cols]], -1))
    k = inst_now[rows, cols] - 1
    rel = landed - prev[k, :2]
    c, s = np.cos(prev[k, 6]), np.sin(prev[k, 6])
    along, across = rel[:, 0] * c + rel[:, 1] * s, -rel[:, 0] * s + rel[:, 1] * c
    # exactly inside the same instance's footprint at t - 1 (not merely near it)
    assert (np.abs(along) <= prev[k, 3] / 2 + 1e-6).all()
    assert (np.abs(across) <= prev[k, 4] / 2 + 1e-6).all()


def test_absent_previous_box_gives_no_flow():
    now = np.array([box(5.0, 5.0)])
    inst = rasterise_instances(GRID, now, np.array([1]))
    flow, mask = backward_flow(GRID, inst, now, np.full((1, 9), np.nan), np.array([1]))
    assert not mask.any() and not flow.any()


def test_drivable_area_of_a_road_strip_in_a_rotated_ego_frame():
    quads = np.array([[[-200, 4], [-200, -4], [200, -4], [200, 4]]], dtype=np.float64)  # 8 m wide road along X
    ego_pose = pose_matrix(50.0, 0.0, np.pi / 2)  # the ego faces +Y: the road runs along the ego's y axis
    drivable = rasterise_drivable(GRID, quads, np.linalg.inv(ego_pose))
    xs = GRID.cell_centres()[..., 0]
    assert drivable[np.abs(xs) < 3.5].all()
    assert not drivable[np.abs(xs) > 4.5].any()


def test_parked_car_has_zero_flow_while_the_ego_drives():
    shard = make_shard(*straight_episode())
    labels = build_labels(shard, 3, GRID, LABELS)
    parked_id = labels["instance_ids"][list(labels["track_ids"]).index(9)]
    for t in range(5):
        cells = labels["instance"][t] == parked_id
        assert cells.sum() > 20
        assert labels["flow_mask"][t][cells].all()
        assert np.abs(labels["flow"][t][:, cells]).max() < 1e-9


def test_moving_car_flow_is_its_displacement_and_ids_persist():
    shard = make_shard(*straight_episode(car_speed=14.0))
    labels = build_labels(shard, 3, GRID, LABELS)
    car_id = labels["instance_ids"][list(labels["track_ids"]).index(7)]
    centres_x = []
    for t in range(5):
        cells = labels["instance"][t] == car_id
        assert cells.sum() > 20  # the same id in every frame
        assert labels["flow"][t][0][cells] == pytest.approx(-14.0 * 0.5 / 0.5)  # 7 m back = 14 cells
        centres_x.append(GRID.cell_centres()[cells][:, 0].mean())
    # in the present ego frame the car advances by its own 7 m per frame, not by its speed relative to the ego
    assert np.diff(centres_x) == pytest.approx(7.0, abs=0.3)
    # car at 12 + 7 f in the world, ego at 5 f; present frame f = 3
    assert labels["future_boxes"][:, 0, 0] == pytest.approx(12.0 + 7.0 * (3 + np.arange(5)) - 15.0, abs=1e-5)


def test_ego_motion_is_each_frames_pose_in_the_present_frame():
    shard = make_shard(*straight_episode(ego_speed=10.0))
    labels = build_labels(shard, 3, GRID, LABELS)
    assert labels["ego_motion"].shape == (7, 4, 4)
    assert labels["ego_motion"][2] == pytest.approx(np.eye(4), abs=1e-6)  # t = 0
    assert labels["ego_motion"][:, 0, 3] == pytest.approx(5.0 * np.arange(-2, 5), abs=1e-5)


def test_invisible_and_out_of_range_instances_are_not_targets():
    poses, boxes, ids = straight_episode()
    boxes = [np.vstack([b, box(80.0 + 5 * f, 0.0)]) for f, b in enumerate(boxes)]  # track 11 beyond 50 m
    ids = [i + [11] for i in ids]
    shard = make_shard(poses, boxes, ids)
    shard["box_visible_px"][shard["box_track_id"] == 9] = 3  # the parked car is barely seen
    labels = build_labels(shard, 3, GRID, LABELS)
    assert labels["track_ids"].tolist() == [7]
    assert labels["instance_ids"].tolist() == [1]
    assert set(np.unique(labels["instance"])) == {0, 1}
    assert labels["boxes"].shape == (1, 9)


def test_instance_that_leaves_has_nan_future_boxes_and_no_cells():
    poses, boxes, ids = straight_episode()
    boxes = [b if f < 5 else b[1:] for f, b in enumerate(boxes)]  # track 7 despawned from frame 5
    ids = [i if f < 5 else i[1:] for f, i in enumerate(ids)]
    labels = build_labels(make_shard(poses, boxes, ids), 3, GRID, LABELS)
    k = list(labels["track_ids"]).index(7)
    assert np.isnan(labels["future_boxes"][2:, k]).all() and not np.isnan(labels["future_boxes"][:2, k]).any()
    assert not (labels["instance"][2:] == labels["instance_ids"][k]).any()


def test_windows_need_three_past_and_four_future_frames():
    assert list(window_presents(8, LABELS)) == [2, 3]
    assert len(window_presents(6, LABELS)) == 0
