"""The step profiler and the loader benchmark run and report what they claim (no timings are asserted)."""

import torch

from benchmarks import loader_speed, profile_step
from simdata.dataset import IMAGE_MEAN, IMAGE_STD, RAGGED_KEYS


def test_the_step_profile_names_the_models_parts_and_the_steps_phases(data, tmp_path, capsys):
    out = tmp_path / "profile.md"
    argv = ["--data", str(data), "--preset", "tiny", "--input", "cameras", "--steps", "1", "--depth", "1"]
    argv += ["--out", str(out)]
    assert profile_step.main(argv) == 0
    text = out.read_text()
    assert text == capsys.readouterr().out.rstrip("\n") + "\n"
    modules = [line.split("`")[1] for line in text.split("## By operator")[0].splitlines() if line.startswith("| `")]
    assert modules == ["encoder", "predictor", "decoder", "loss", "backward", "clip+optimizer"]
    ops = [line for line in text.split("## By operator")[1].splitlines() if line.startswith("| `")]
    assert len(ops) == 25 and len({line.split("`")[1] for line in ops}) == 25  # one row per operator
    assert not any(line.startswith(("| `autograd::", "| `profiler::")) for line in ops)  # no wrappers
    assert any("convolution_backward" in line for line in ops)


def test_the_loader_benchmark_reads_frames_and_whole_episodes_alike(data, capsys):
    ds = loader_speed.WholeEpisodeDataset(data, "train", verify=False)
    old = loader_speed.Float32Dataset(data, "train", verify=False)
    plain = loader_speed.SimBEVDataset(data, "train", verify=False)
    for i in (0, len(ds) - 1):  # the baselines load more, or in float32, not something else
        a, b, c = ds[i], old[i], plain[i]
        assert a.keys() == b.keys() == c.keys() and all((a[k] == b[k]).all() for k in a if k not in RAGGED_KEYS)
        assert all((a[k] == c[k]).all() for k in a if k not in RAGGED_KEYS + ("images",))
        assert a["images"].dtype == torch.float32 and c["images"].dtype == torch.uint8
        mean, std = (torch.from_numpy(v)[:, None, None] for v in (IMAGE_MEAN, IMAGE_STD))
        torch.testing.assert_close(a["images"], (c["images"].float() - mean) / std)
    assert loader_speed.main(["--data", str(data), "--samples", "6", "--batch-size", "3"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ds |")]
    assert [row.split(" | ")[2] for row in rows] == ["frames", "frames, augmented", "frames, float32", "whole episode"]
    assert all(float(row.split(" | ")[3]) > 0 for row in rows)
