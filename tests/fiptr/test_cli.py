"""Bad input to the command line: a one-line error naming the problem, exit code 2, nothing lost."""

import pytest

from fiptr.cli import main
from simdata.config import PRESETS
from tests.helpers import make_shard, straight_episode, write_dataset


def run(capsys, *argv):
    with pytest.raises(SystemExit) as e:
        main(list(argv))
    err = capsys.readouterr().err.strip()
    return e.value.code, err


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["generate", "--out", "x", "--preset", "huge"], "--preset: invalid choice: 'huge'"),
        (["generate", "--out", "x", "--episodes", "0"], "--episodes: expected a positive integer, got 0"),
        (["generate", "--out", "x", "--workers", "two"], "--workers: expected a positive integer"),
        (["generate", "--out", "x", "--set", "sim.scenario_weights.parking=1"], "unknown scenario 'parking'"),
        (["generate", "--out", "x", "--set", "sim.speed=1"], "--set sim.speed: unknown key 'speed'"),
        (["generate", "--out", "x", "--set", "sim.frames_per_episode=3"], "frames_per_episode must be >= 7"),
        (["eval", "--data", "nowhere", "--predictor", "static", "--out", "r.json"], "no manifest"),
        (["eval", "--data", "d", "--predictor", "magic", "--out", "r.json"], "--predictor: invalid choice"),
    ],
)
def test_bad_flags_are_one_line_errors_with_exit_code_2(capsys, tmp_path, monkeypatch, argv, needle):
    monkeypatch.chdir(tmp_path)
    code, err = run(capsys, *argv)
    assert code == 2
    assert needle in err
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "x").exists()  # nothing was started


def test_generate_refuses_a_folder_that_holds_a_dataset(capsys, tmp_path):
    root = tmp_path / "ds"
    write_dataset(root, [make_shard(*straight_episode())], ["train"], PRESETS["tiny"])
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    code, err = run(capsys, "generate", "--out", str(root), "--preset", "tiny")
    assert code == 2 and "holds a dataset" in err
    assert {p: p.read_bytes() for p in root.rglob("*") if p.is_file()} == before
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    code, err = run(capsys, "generate", "--out", str(tmp_path / "other"), "--preset", "tiny")
    assert code == 2 and "not empty" in err
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"


def test_eval_names_a_corrupt_shard(capsys, tmp_path):
    root = tmp_path / "ds"
    write_dataset(root, [make_shard(*straight_episode())], ["test"], PRESETS["tiny"])
    shard = root / "episodes" / "ep000000.npz"
    shard.write_bytes(shard.read_bytes()[:-10])
    code, err = run(capsys, "eval", "--data", str(root), "--predictor", "static", "--out", str(tmp_path / "r.json"))
    assert code == 2 and "ep000000.npz" in err and "SHA-256" in err
    assert not (tmp_path / "r.json").exists()
