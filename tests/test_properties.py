"""Property-based: random manifests and random `--set` values meet the parsers, and the only outcomes are success
or the clear error (DatasetError / ValueError, or the CLI's one line with exit code 2), never a traceback."""

import json
import string

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fiptr.cli import main
from fiptr.config import resolve_run_config
from simdata.config import DATA_PRESETS, apply_overrides, to_dict
from simdata.dataset import SimBEVDataset
from simdata.generate import make_manifest
from simdata.storage import DatasetError
from tests.helpers import make_shard, straight_episode, write_dataset

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**20), 10**20) | st.floats() | st.text(max_size=12),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=12,
)


def valid_manifest() -> dict:
    cfg = DATA_PRESETS["tiny"]
    record = {"index": 0, "seed": 0, "scenario": "highway", "split": "train", "file": "episodes/ep000000.npz",
              "sha256": "0" * 64, "bytes": 1, "frames": 8, "boxes": 2}  # fmt: skip
    # The record has no "end_reason" (the reader does not need one), so it is not a full EpisodeRecord; the
    # manifest is returned as a plain dict because the property test mutates it at any path.
    return dict(make_manifest(cfg, [record], preset="tiny"))  # type: ignore[list-item]


def paths_in(obj, prefix=()):
    """Every (path of keys) inside a nested JSON object, so a mutation can hit any field, however deep."""
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from paths_in(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from paths_in(v, (*prefix, i))


@st.composite
def manifests(draw):
    """A valid manifest with one field (any, at any depth) replaced by a random value, or a random document."""
    if draw(st.booleans()):
        return draw(json_values)
    manifest = valid_manifest()
    where = draw(st.sampled_from([p for p in paths_in(manifest) if p]))
    node = manifest
    for key in where[:-1]:
        node = node[key]
    node[where[-1]] = draw(json_values | st.sampled_from(["/etc/passwd", "../outside.npz", "episodes/../../x.npz"]))
    return manifest


@SETTINGS
@given(manifest=manifests())
def test_a_random_manifest_opens_or_is_a_dataset_error(tmp_path_factory, manifest):
    root = tmp_path_factory.mktemp("m")
    try:
        text = json.dumps(manifest, allow_nan=True)
    except ValueError:  # a float key json cannot write: not a manifest anyone could hand us
        return
    (root / "manifest.json").write_text(text)
    try:
        SimBEVDataset(root, "train", cameras=False)
    except DatasetError as e:
        assert len(str(e).splitlines()) == 1 and str(e).startswith(str(root))  # names the manifest or its shard


keys = st.sampled_from(
    ["sim.traffic_density", "sim.keyframe_s", "sim.simulation_hz", "sim.frames_per_episode", "sim.truck_fraction",
     "sim.scenario_weights", "sim.scenario_weights.highway", "camera.height_px", "camera.hfov_deg", "grid",
     "grid.resolution_m", "grid.x_min_m", "labels.past_frames", "labels.min_visible_pixels", "episodes", "seed",
     "val_fraction", "nope", "sim.nope", "sim.traffic_density.x", ""]
)  # fmt: skip
raw_values = st.one_of(
    st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999", "-1e999", "0", "-1", "1e-320", "1e308", "true", "null",
                     "[]", "{}", '"x"', "[1, 2]", '{"highway": -1}', "2.5", "3", "", "=", "1=2"]),
    st.text(string.printable, max_size=10),
    st.floats().map(repr),
    st.integers(-(10**30), 10**30).map(str),
)  # fmt: skip


@SETTINGS
@given(sets=st.lists(st.tuples(keys, raw_values).map(lambda kv: f"{kv[0]}={kv[1]}"), min_size=1, max_size=3))
def test_random_dataset_overrides_parse_or_are_a_value_error(sets):
    try:
        cfg = apply_overrides(DATA_PRESETS["tiny"], sets)
    except ValueError as e:
        assert len(str(e).splitlines()) == 1
    else:
        json.dumps(to_dict(cfg), allow_nan=False)  # whatever passes is finite: the manifest can record it


run_keys = st.sampled_from(
    ["train.lr", "train.steps", "train.batch_size", "train.val_every", "train.log_every", "train.amp", "train.workers",
     "train.patience", "train.min_lr_ratio", "model.embed_dim", "model.bev_stride", "model.mask_threshold",
     "model.decoder.queries", "model.decoder.dropout", "model.predictor.heads", "model.predictor.kind",
     "model.loss.dice", "model.matcher.mode", "model.encoder.depth_bins", "model.encoder.backbone_channels",
     "model.dense.nms_kernel", "model.kind", "model", "train.nope"]
)  # fmt: skip


@SETTINGS
@given(sets=st.lists(st.tuples(run_keys, raw_values).map(lambda kv: f"{kv[0]}={kv[1]}"), min_size=1, max_size=3))
def test_random_run_overrides_parse_or_are_a_value_error(sets):
    try:
        resolve_run_config("tiny", input="oracle-bev", sets=sets)
    except ValueError as e:
        assert len(str(e).splitlines()) == 1


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("props") / "ds"
    write_dataset(
        root, [make_shard(*straight_episode(F=8))], ["val"], DATA_PRESETS["tiny"]
    )  # no train split: never trains
    return root


@SETTINGS
@given(sets=st.lists(st.tuples(run_keys, raw_values).map(lambda kv: f"{kv[0]}={kv[1]}"), min_size=1, max_size=2))
def test_through_the_cli_every_outcome_is_one_line_and_exit_code_2(dataset, tmp_path_factory, capsys, sets):
    out = tmp_path_factory.mktemp("run") / "r"
    argv = ["train", "--data", str(dataset), "--out", str(out), "--preset", "tiny", "--input", "oracle-bev", "--quiet"]
    with pytest.raises(SystemExit) as e:
        main(argv + [f"--set={s}" for s in sets])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and err.startswith("fiptr train: error: "), err
    assert "unexpected" not in err, err  # a config that passes meets the empty train split's own error
