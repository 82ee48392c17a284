"""Videos: MP4 frames decode as written, the GIF fallback, and `fiptr show --episode N --video` with one frame
per keyframe and colours that follow each vehicle."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fiptr.cli import main
from simdata import video
from simdata.config import DATA_PRESETS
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
    pictures = list(video.episode_pictures(dataset_dir, 0, progress=False))
    assert len(pictures) == FRAMES - 1
    bev = [p[-400:, :400].astype(int) for p in pictures]  # the instance panel, bottom left
    assert all(np.abs(bev[i + 1] - bev[i]).sum() > 0 for i in range(len(bev) - 1))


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
