"""Videos: MP4 frames decode as written, the GIF fallback, and `fiptr show --episode N --video` with one frame
per keyframe and colours that follow each vehicle."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fiptr.cli import main
from simdata import video
from simdata.config import DATA_PRESETS
from simdata.dataset import SimBEVDataset
from tests.helpers import make_shard, straight_episode, write_dataset

FRAMES = 9


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("video") / "ds"
    shards = [make_shard(*straight_episode(F=FRAMES)), make_shard(*straight_episode(F=FRAMES, car_speed=4.0))]
    write_dataset(root, shards, ["train", "test"], DATA_PRESETS["tiny"])
    return root


def grey_frames(n: int, h: int, w: int) -> list[np.ndarray]:
    return [np.full((h, w, 3), 20 + 25 * i, np.uint8) for i in range(n)]


def decode(path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    frames: list[np.ndarray] = []
    while True:
        ok, frame = capture.read()
        if not ok:
            return frames
        frames.append(frame)


def test_an_mp4_decodes_to_the_frames_written(tmp_path):
    out = video.write_video(tmp_path / "v.mp4", grey_frames(6, 30, 41), fps=2.0)
    assert out == tmp_path / "v.mp4" and not list(tmp_path.glob(".*tmp*"))
    frames = decode(out)
    assert len(frames) == 6 and frames[0].shape == (30, 42, 3)  # an odd side is padded to even
    levels = [float(f[:, :40].mean()) for f in frames]
    assert np.allclose(levels, [20 + 25 * i for i in range(6)], atol=4)  # lossy, but each frame is its own


def test_without_an_mp4_encoder_an_animated_gif_is_written(tmp_path, monkeypatch):
    monkeypatch.setattr(video, "_write_mp4", lambda *a: False)
    out = video.write_video(tmp_path / "v.mp4", grey_frames(4, 16, 20), fps=4.0)
    assert out == tmp_path / "v.gif" and not (tmp_path / "v.mp4").exists()
    ok, animation = cv2.imreadanimation(str(out))
    assert ok and len(animation.frames) == 4 and animation.frames[0].shape[:2] == (16, 20)
    assert list(animation.durations) == [250] * 4


def test_bad_frames_are_refused(tmp_path):
    with pytest.raises(ValueError, match="at least one frame"):
        video.write_video(tmp_path / "v.mp4", [], fps=1.0)
    with pytest.raises(ValueError, match="differ in size"):
        video.write_video(tmp_path / "v.mp4", grey_frames(1, 8, 8) + grey_frames(1, 10, 8), fps=1.0)


def test_a_vehicle_keeps_its_colour_whatever_its_instance_id():
    # frame A's instances are tracks 3 and 7 (ids 1, 2), frame B's only track 7 (id 1)
    a, b = video.track_colours(np.array([3, 7])), video.track_colours(np.array([7]))
    assert (a[0] == 0).all() and np.array_equal(a[2], b[1]) and not np.array_equal(a[1], a[2])


def test_the_episode_video_has_a_frame_per_keyframe(dataset_dir, tmp_path, capsys):
    main(["show", str(dataset_dir), "--episode", "1", "--video", str(tmp_path / "ep.mp4"), "--quiet"])
    assert capsys.readouterr().out.strip() == f"wrote {tmp_path / 'ep.mp4'}"
    frames = decode(tmp_path / "ep.mp4")
    first = next(video.episode_pictures(dataset_dir, 1, progress=False))
    assert len(frames) == FRAMES - 1  # the last keyframe has no labels (they need the frame after it)
    assert frames[0].shape == (first.shape[0] + first.shape[0] % 2, first.shape[1] + first.shape[1] % 2, 3)


def test_the_episode_pictures_move_with_the_car(dataset_dir):
    # episode 0 (straight_episode): the ego drives at 10 m/s, car 7 at 14 m/s from x = 12 m in the lane to the left
    # (y = 3.5 m), car 9 is parked at x = 30 m, y = -8 m; keyframes are 0.5 s apart, so in the present ego frame
    # car 7 is at x = 12 + 2f and car 9 at x = 30 - 5f. Tiny's grid is 80 x 80 cells of 1.25 m centred on the ego,
    # drawn on a 400-px panel with forward up: 4 px a metre, the ego at pixel (200, 200).
    ds = SimBEVDataset(dataset_dir, "train", cameras=False)
    assert (ds.grid.H, ds.grid.W, ds.grid.resolution_m) == (80, 80, 1.25)
    pictures = list(video.episode_pictures(dataset_dir, 0, progress=False))
    assert len(pictures) == FRAMES - 1
    colours = video.track_colours(np.array([7, 9]))
    for f, picture in enumerate(pictures):
        panel = picture[-400:, :400]  # the instance panel, bottom left
        for colour, (x, y) in zip(colours[1:], [(12 + 2 * f, 3.5), (30 - 5 * f, -8.0)]):
            rows, cols = np.nonzero((panel == colour).all(-1))
            assert len(rows) > 30, f"frame {f}: no vehicle drawn in {colour}"
            # within 3 px (0.75 m, less than a cell): the box outline drawn over the mask shifts its centroid
            assert rows.mean() == pytest.approx(200 - 4 * x, abs=3) and cols.mean() == pytest.approx(200 - 4 * y, abs=3)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--episode", "5", "--video", "v.mp4"], "--episode 5: "),
        (["--video", "v.mp4"], "--video needs --episode"),
        ([], "give --out PNG"),
        (["--episode", "0", "--video", "v.mp4", "--fps", "0"], "--fps: expected a positive number"),
    ],
)
def test_bad_video_flags_are_one_line_errors(dataset_dir, tmp_path, monkeypatch, capsys, argv, needle):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        main(["show", str(dataset_dir), *argv])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and needle in err and len(err.splitlines()) == 1
    assert not (tmp_path / "v.mp4").exists()
