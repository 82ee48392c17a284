"""The dense baseline: targets by hand, centre NMS, offset grouping, flow-based id association on crafted heads,
and the model on the tiny preset (gradients everywhere, its loss terms fall when it overfits a batch); the
CNN and RNN future predictors."""

import dataclasses

import numpy as np
import pytest
import torch

from fiptr.baselines.dense import associate_ids, dense_targets, find_centres, group_cells, predict_dense_instances
from fiptr.config import RUN_PRESETS, DenseConfig
from fiptr.model.conv_predictors import CNNFuturePredictor, RNNFuturePredictor
from fiptr.models import build_criterion, build_model
from fiptr.train import compute_losses
from simdata.config import DATA_PRESETS
from simdata.dataset import SimBEVDataset, collate

CFG = DenseConfig()


def test_targets_match_a_hand_computed_two_cell_instance():
    instance = torch.zeros(1, 1, 6, 8, dtype=torch.int64)
    instance[0, 0, 4, 3:5] = 7  # cells (x 3, y 4) and (x 4, y 4): centre (3.5, 4)
    t = dense_targets(instance, sigma_cells=2.0)
    assert t["centres"][0, 0, 7].tolist() == [3.5, 4.0]
    assert t["offset"][0, 0, :, 4, 3].tolist() == [0.5, 0.0] and t["offset"][0, 0, :, 4, 4].tolist() == [-0.5, 0.0]
    assert t["offset"][0, 0, :, 0, 0].tolist() == [0.0, 0.0] and t["offset_mask"][0, 0].sum() == 2
    assert t["centerness"][0, 0, 4, 3].item() == pytest.approx(np.exp(-0.25 / 4))
    assert t["centerness"][0, 0, 1, 3].item() == pytest.approx(np.exp(-(0.25 + 9) / 4))


def test_centres_are_thresholded_local_maxima_in_raster_order():
    heat = torch.zeros(10, 10)
    heat[2, 2], heat[2, 3] = 0.9, 0.8  # neighbours: NMS keeps the larger
    heat[7, 1] = 0.5
    heat[5, 8] = 0.05  # below the threshold
    centres = find_centres(heat, threshold=0.1, kernel=3, max_centres=100)
    assert centres.tolist() == [[2.0, 2.0], [1.0, 7.0]]  # (x, y), row 2 before row 7
    assert find_centres(heat, threshold=0.1, kernel=3, max_centres=1).tolist() == [[2.0, 2.0]]


def test_cells_join_the_centre_their_offset_points_at():
    fg = torch.zeros(6, 6, dtype=torch.bool)
    fg[2, 1:4] = True
    offset = torch.zeros(2, 6, 6)
    offset[0, 2, 3] = 2.0  # cell (x 3) points to x 5, nearer the second centre though it lies next to the first
    ids = group_cells(fg, offset, torch.tensor([[2.0, 2.0], [5.0, 2.0]]))
    assert ids[2, 1:4].tolist() == [1, 1, 2] and ids.sum() == 4
    assert group_cells(fg, offset, torch.zeros(0, 2)).sum() == 0  # no centre: no instance


def crafted_heads(moves: list[tuple[int, int, int]], T: int, H: int = 24, W: int = 24):
    """Heads a perfect dense model would output for 3 x 3 cars; moves: (x0, y0, dx per frame) per car.
    Returns gt ids [T, H, W] (car k has id k + 1) and the outputs dict (batch of one)."""
    gt = torch.zeros(T, H, W, dtype=torch.int64)
    flow = torch.zeros(T, 2, H, W)
    for k, (x0, y0, dx) in enumerate(moves):
        for t in range(T):
            x = x0 + dx * t
            gt[t, y0 - 1 : y0 + 2, x - 1 : x + 2] = k + 1
            flow[t, 0, y0 - 1 : y0 + 2, x - 1 : x + 2] = -dx  # back to where the cell was at t - 1
    tgt = dense_targets(gt[None], sigma_cells=1.5)
    out = {"seg_logits": torch.where(gt > 0, 10.0, -10.0)[None], "centerness": tgt["centerness"],
           "offset": tgt["offset"], "pred_flow": flow[None, 1:]}  # fmt: skip
    return gt, out


def test_postprocessing_recovers_crafted_instances_with_ids_kept_across_frames_by_the_flow():
    # car 1 moves 4 cells per frame, more than match_distance_cells: only the flow can keep its id
    gt, out = crafted_heads([(4, 6, 4), (12, 16, 0), (16, 16, 0)], T=4)
    pred = predict_dense_instances(out, CFG)[0]
    assert ((pred > 0) == (gt > 0)).all()
    for k in (1, 2, 3):
        ids = {int(i) for i in pred[gt == k].unique()}
        assert len(ids) == 1, f"car {k} got ids {ids}"
    assert len({int(pred[gt == k][0]) for k in (1, 2, 3)}) == 3  # three distinct tracks
    no_flow = dict(out, pred_flow=torch.zeros_like(out["pred_flow"]))
    switched = predict_dense_instances(no_flow, CFG)[0]
    assert len({int(i) for i in switched[gt == 1].unique()}) > 1  # without the flow the fast car changes id


def test_an_instance_after_an_empty_frame_gets_a_fresh_id():
    previous = np.zeros((8, 8), dtype=np.int64)
    current = np.zeros((8, 8), dtype=np.int64)
    current[2:4, 2:4] = 1
    ids, next_id = associate_ids(previous, current, np.zeros((2, 8, 8)), max_distance=3.0, next_id=5)
    assert set(np.unique(ids)) == {0, 5} and next_id == 6


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from simdata.generate import generate_dataset

    root = tmp_path_factory.mktemp("dense") / "ds"
    generate_dataset(dataclasses.replace(DATA_PRESETS["tiny"], episodes=3), root, workers=1, progress=False)
    return SimBEVDataset(root, "train")


def dense_run(predictor="cnn"):
    run = RUN_PRESETS["tiny"]
    predictor_cfg = dataclasses.replace(run.model.predictor, kind=predictor)
    encoder = dataclasses.replace(run.model.encoder, input="oracle-bev")
    model = dataclasses.replace(run.model, kind="dense", predictor=predictor_cfg, encoder=encoder, bev_stride=2)
    return dataclasses.replace(run, model=model)


@pytest.mark.parametrize("predictor", ["cnn", "rnn"])
def test_dense_model_outputs_and_gradients_everywhere(dataset, predictor):
    torch.manual_seed(0)
    run = dense_run(predictor)
    model = build_model(run.model, dataset.config)
    criterion = build_criterion(run.model, dataset.grid)
    batch = collate([dataset[i] for i in range(2)])
    out = model(batch)  # on the label grid, though the predictor and heads run at bev_stride 2
    assert out["seg_logits"].shape == (2, 5, 80, 80) and out["offset"].shape == (2, 5, 2, 80, 80)
    assert out["pred_flow"].shape == (2, 4, 2, 80, 80) and model.instances(out).shape == (2, 5, 80, 80)
    total, _ = compute_losses(model, criterion, batch, amp=False)
    total.backward()
    assert not [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]


def test_dense_model_overfits_one_batch(dataset):
    torch.manual_seed(0)
    run = dense_run("cnn")
    model = build_model(run.model, dataset.config)
    criterion = build_criterion(run.model, dataset.grid)
    batch = collate([dataset[0]])
    _, first = compute_losses(model, criterion, batch, amp=False)
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-3)
    for _ in range(30):
        total, terms = compute_losses(model, criterion, batch, amp=False)
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
    for k in ("loss_seg", "loss_centerness", "loss_offset"):
        assert terms[k] < 0.7 * first[k], (k, float(first[k]), float(terms[k]))


@pytest.mark.parametrize("cls", [CNNFuturePredictor, RNNFuturePredictor])
def test_conv_predictors_pass_f0_through_and_keep_samples_apart(cls):
    torch.manual_seed(0)
    predictor = cls(embed_dim=8, future_frames=3).eval()
    f0 = torch.randn(2, 8, 10, 12)
    out = predictor(f0)
    assert out["features"].shape == (2, 4, 8, 10, 12) and out["flow"].shape == (2, 3, 2, 10, 12)
    assert torch.equal(out["features"][:, 0], f0)
    alone = predictor(f0[1:])
    assert torch.allclose(alone["features"][0], out["features"][1], atol=1e-5)


def test_rnn_predictor_is_one_recurrence_rolled_out():
    torch.manual_seed(0)
    rnn = RNNFuturePredictor(embed_dim=8, future_frames=3).eval()
    f0 = torch.randn(1, 8, 6, 6)
    h = prev = f0
    expected = []
    for _ in range(3):
        h = rnn.cell(prev, h)
        prev = rnn.block(h)
        expected.append(prev)
    assert torch.allclose(rnn(f0)["features"][:, 1:], torch.stack(expected, dim=1))
