import numpy as np
import pytest

from simdata.cameras import CAMERA_NAMES, build_rig
from simdata.config import CameraConfig, GridConfig
from simdata.geometry import (
    BEVGrid,
    box_corners,
    from_highway,
    invert_pose,
    pose_matrix,
    transform_boxes,
    transform_points,
    wrap_angle,
)

FRONT = CAMERA_NAMES.index("CAM_FRONT")


def test_point_ahead_left_lands_left_of_centre_in_front_camera():
    rig = build_rig(CameraConfig(height_px=96, width_px=256))
    uv, depth, visible = rig.project(np.array([[20.0, 4.0, 0.5]]))
    assert visible[FRONT, 0]
    assert uv[FRONT, 0, 0] < 128  # left of the image centre
    assert depth[FRONT, 0] == pytest.approx(20.0 - 1.7)  # camera mounted 1.7 m ahead of the ego centre


def test_point_on_optical_axis_projects_to_principal_point():
    cfg = CameraConfig(height_px=96, width_px=256)
    rig = build_rig(cfg)
    uv, _, _ = rig.project(np.array([[20.0, 0.0, cfg.mount_height_m]]))
    assert uv[FRONT, 0] == pytest.approx([128.0, 0.3 * 96])
    # 1 m to the left at 18.3 m depth: u = cx - f * 1 / 18.3 with f = 128 / tan(32.5 deg)
    f = 128 / np.tan(np.deg2rad(32.5))
    uv, _, _ = rig.project(np.array([[20.0, 1.0, cfg.mount_height_m]]))
    assert uv[FRONT, 0, 0] == pytest.approx(128 - f / 18.3)


def test_point_behind_is_in_no_front_camera_but_in_the_back_camera():
    rig = build_rig(CameraConfig())
    _, _, visible = rig.project(np.array([[-15.0, 0.0, 0.5]]))
    for name in ("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT"):
        assert not visible[CAMERA_NAMES.index(name), 0]
    assert visible[CAMERA_NAMES.index("CAM_BACK"), 0]


def test_cam2ego_axes_are_right_down_forward():
    rig = build_rig(CameraConfig())
    R = rig.cam2ego[FRONT, :3, :3]
    assert R[:, 2] == pytest.approx([1, 0, 0])  # camera z = ego forward
    assert R[:, 0] == pytest.approx([0, -1, 0])  # camera x = ego right
    assert R[:, 1] == pytest.approx([0, 0, -1])  # camera y = down
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_world_ego_cell_round_trips():
    grid = BEVGrid.from_config(GridConfig(resolution_m=0.5))
    pose = pose_matrix(103.2, -7.5, 0.7)
    rng = np.random.default_rng(0)
    ego = rng.uniform(-49, 49, size=(50, 2))
    world = transform_points(pose, ego)
    assert transform_points(invert_pose(pose), world) == pytest.approx(ego)
    assert grid.cell_to_ego(grid.ego_to_cell(ego)) == pytest.approx(ego)
    # hand-computed: the cell whose centre is (x, y) = (0.25, -49.75) is row 0, col 100
    assert grid.ego_to_cell(np.array([0.25, -49.75])) == pytest.approx([100.0, 0.0])
    assert grid.H == grid.W == 200


def test_highway_flip_makes_the_world_right_handed():
    # highway-env heading +pi/2 points down the screen (+y there), which is -Y in our world
    x, y, yaw = from_highway(10.0, 3.0, np.pi / 2)
    assert (x, y) == (10.0, -3.0)
    assert yaw == pytest.approx(-np.pi / 2)
    assert float(wrap_angle(3 * np.pi)) == pytest.approx(-np.pi)
    assert float(wrap_angle(-23.4)) == pytest.approx(-23.4 + 8 * np.pi)


def test_transform_boxes_rotates_velocity_and_yaw():
    box = np.array([[10.0, 0.0, 0.8, 4.0, 2.0, 1.6, 0.0, 5.0, 0.0]])
    T = pose_matrix(1.0, 2.0, np.pi / 2)
    out = transform_boxes(T, box)[0]
    assert out[:2] == pytest.approx([1.0, 12.0])
    assert out[6] == pytest.approx(np.pi / 2)
    assert out[7:] == pytest.approx([0.0, 5.0])


def test_box_corners_hand_computed():
    corners = box_corners(np.array([[1.0, 2.0, 0, 4.0, 2.0, 1, np.pi / 2, 0, 0]]))[0]
    # yaw 90 deg: length along +y; front-left is (1 - 1, 2 + 2)
    assert corners == pytest.approx(np.array([[0.0, 4.0], [0.0, 0.0], [2.0, 0.0], [2.0, 4.0]]))


def test_centred_slices_are_the_fiery_crop():
    grid = BEVGrid.from_config(GridConfig(resolution_m=0.5))
    assert grid.centred_slices(30.0) == (slice(70, 130), slice(70, 130))
    assert grid.centred_slices(100.0) == (slice(0, 200), slice(0, 200))
    with pytest.raises(ValueError, match="whole number"):
        BEVGrid.from_config(GridConfig(resolution_m=2.0)).centred_slices(30.0)
