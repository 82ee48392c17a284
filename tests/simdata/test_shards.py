"""Sharded generation, its merge, and resuming a killed generation: always the unsharded dataset's bytes."""

import dataclasses
import functools
import json
from pathlib import Path

import pytest

import simdata.generate as generate_module
from fiptr.cli import main
from simdata.config import DATA_PRESETS
from simdata.generate import generate_dataset as _generate
from simdata.generate import merge_dataset
from simdata.shards import GENERATION, Shard
from simdata.storage import DatasetError

generate_dataset = functools.partial(_generate, preset="tiny")  # as `fiptr generate --preset tiny` records it
CFG = dataclasses.replace(
    DATA_PRESETS["tiny"], episodes=5, sim=dataclasses.replace(DATA_PRESETS["tiny"].sim, frames_per_episode=8)
)


def files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    root = tmp_path_factory.mktemp("whole") / "ds"
    generate_dataset(CFG, root, progress=False)
    return files(root)


def test_shards_in_their_own_folders_merge_into_the_unsharded_dataset(whole, tmp_path):
    for i in range(2):
        manifest = generate_dataset(CFG, tmp_path / f"s{i}", progress=False, shard=Shard(i, 2))
        assert [r["index"] for r in manifest["episodes"]] == list(range(i, CFG.episodes, 2))
        assert not (tmp_path / f"s{i}" / "manifest.json").exists()  # a shard is not a dataset
    assert main(["merge", "--out", str(tmp_path / "merged"), str(tmp_path / "s0"), str(tmp_path / "s1")]) == 0
    assert files(tmp_path / "merged") == whole


def test_shards_of_a_job_array_in_one_folder_merge_in_place(whole, tmp_path, capsys):
    out = tmp_path / "ds"
    for i in (2, 0, 1):  # any order, as a job array's tasks finish
        flags = ["generate", "--out", str(out), "--preset", "tiny", "--episodes", "5", "--shard", f"{i}/3", "--quiet",
                 "--set", "sim.frames_per_episode=8"]  # fmt: skip
        assert main(flags) == 0
    assert "fiptr merge" in capsys.readouterr().out
    merge_dataset(out, [out])
    assert files(out) == whole  # the bookkeeping files are gone too


def test_merge_names_a_missing_shard_and_a_damaged_episode(tmp_path):
    out = tmp_path / "ds"
    generate_dataset(CFG, out, progress=False, shard=Shard(0, 2))
    with pytest.raises(DatasetError, match=r"shard 1/2 has no manifest"):
        merge_dataset(out, [out])
    generate_dataset(CFG, out, progress=False, shard=Shard(1, 2))
    victim = out / "episodes" / "ep000003.npz"
    victim.write_bytes(victim.read_bytes()[:-10])
    with pytest.raises(DatasetError, match="ep000003.npz: SHA-256 does not match"):
        merge_dataset(out, [out])
    assert not (out / "manifest.json").exists()


def test_killed_generation_resumes_keeping_verified_episodes(whole, tmp_path, monkeypatch):
    out = tmp_path / "ds"
    real, alive = generate_module._write_episode, [False]
    made: list[int] = []

    def die_after_three(job):
        if len(made) == 3 and not alive[0]:
            raise KeyboardInterrupt
        made.append(job[1].index)
        return real(job)

    monkeypatch.setattr(generate_module, "_write_episode", die_after_three)
    with pytest.raises(KeyboardInterrupt):
        generate_dataset(CFG, out, progress=False)
    assert (out / GENERATION).exists() and not (out / "manifest.json").exists()
    # damage: a truncated episode, and an episode whose record was never written (killed in between)
    ep1 = out / "episodes" / "ep000001.npz"
    ep1.write_bytes(ep1.read_bytes()[:100])
    (out / "episodes" / "ep000002.json").unlink()
    made.clear()
    alive[0] = True
    generate_dataset(CFG, out, progress=False)
    assert sorted(made) == [1, 2, 3, 4]  # episode 0 was kept; 1 (corrupt) and 2 (no record) redone
    assert files(out) == whole


def test_a_folder_of_another_generation_or_a_finished_dataset_is_refused(tmp_path):
    out = tmp_path / "ds"
    generate_dataset(CFG, out, progress=False, shard=Shard(0, 2))
    other = dataclasses.replace(CFG, seed=7)
    with pytest.raises(FileExistsError, match=r"generation.json: an unfinished generation with another config "
                                              r"\(field 'seed' differs\)"):  # fmt: skip
        generate_dataset(other, out, progress=False, shard=Shard(1, 2))
    generate_dataset(CFG, out, progress=False, shard=Shard(1, 2))
    merge_dataset(out, [out])
    with pytest.raises(FileExistsError, match="holds a dataset"):
        generate_dataset(CFG, out, progress=False)
    with pytest.raises(FileExistsError, match="holds a dataset"):
        merge_dataset(out, [out])
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="is not empty"):
        generate_dataset(CFG, tmp_path / "junk", progress=False)
    assert (tmp_path / "junk" / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("text", ["3", "2/2", "-1/4", "a/b", "1/2/3"])
def test_shard_flag_is_checked(text, capsys):
    with pytest.raises(SystemExit) as e:
        main(["generate", "--out", "/nonexistent/x", "--shard", text])
    assert e.value.code == 2 and "--shard" in capsys.readouterr().err
    assert Shard.parse("3/8") == Shard(3, 8) and Shard(3, 8).holds(11) and not Shard(3, 8).holds(12)
    assert json.dumps(Shard(1, 2).manifest_name) == '"shards/1-of-2.json"'


def test_merge_refuses_a_shard_manifest_whose_files_leave_their_folder(tmp_path):
    out = tmp_path / "ds"
    for i in range(2):
        generate_dataset(CFG, out, progress=False, shard=Shard(i, 2))
    victim = tmp_path / "victim.json"  # what a '..' in a record would have made merge write or delete
    victim.write_text("{}")
    path = out / "shards" / "1-of-2.json"
    body = json.loads(path.read_text())
    body["episodes"][0]["file"] = "../victim.npz"
    path.write_text(json.dumps(body))
    with pytest.raises(DatasetError, match=r"1-of-2\.json: episodes\[0\]\.file '\.\./victim\.npz' is not a relative"):
        merge_dataset(out, [out])
    assert victim.read_text() == "{}" and not (out / "manifest.json").exists()
