"""FipTR speed and memory: training samples/s, inference latency per sample by stage, parameters, peak memory,
FLOPs per sample and the achieved FLOP/s as a fraction of a large matmul's, measured in the same run.

    python -m benchmarks.model_speed --data data/small [--preset small] [--input oracle-bev] [--amp bf16]
        [--encoder bevdet4d bevformer]

Each configuration runs in its own process (peak memory is the process's maximum resident set).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode

from fiptr.config import PRESETS, RunConfig
from fiptr.model.fiptr import build_model
from fiptr.model.inference import predict_instances
from fiptr.model.losses import build_criterion
from fiptr.train import compute_losses
from simdata.config import CLASSES
from simdata.dataset import SimBEVDataset, collate


def matmul_flops_per_s(n: int = 2048, dtype: torch.dtype = torch.float32, repeats: int = 5) -> float:
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    a @ b
    t0 = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * n**3 * repeats / (time.perf_counter() - t0)


def _logits_and_masks(out: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
    return out["pred_logits"].float(), out["pred_masks"].float()


def timed(fn: Any, repeats: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def measure(run: RunConfig, data: Path, batch_size: int, steps: int) -> dict[str, Any]:
    torch.manual_seed(0)
    cameras = run.model.encoder.input == "cameras"
    ds = SimBEVDataset(data, "train", cameras=cameras, verify=False)
    model = build_model(run.model, ds.config)
    criterion = build_criterion(run.model.matcher, run.model.loss, num_classes=len(CLASSES))
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    batch = collate([ds[i * 7 % len(ds)] for i in range(batch_size)])
    amp = run.train.amp == "bf16"

    def train_step() -> None:
        total, _ = compute_losses(model, criterion, batch, ds, run, amp)
        optimizer.zero_grad()
        total.backward()
        optimizer.step()

    step_s = timed(train_step, steps)
    model.eval()
    one = collate([ds[0]])
    stages: dict[str, float] = {}
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
        enc = model.encoder(one)
        bev = enc["bev"] if model.bev_stride == 1 else torch.nn.functional.avg_pool2d(enc["bev"], model.bev_stride)
        pred = model.predictor(bev)
        out = model(one)
        stages["encoder"] = timed(lambda: model.encoder(one), steps)
        stages["predictor"] = timed(lambda: model.predictor(bev), steps)
        stages["decoder"] = timed(lambda: model.decoder(pred["features"]), steps)
        stages["inference"] = timed(
            lambda: predict_instances(out["pred_logits"].float(), out["pred_masks"].float()), steps
        )
        stages["total"] = timed(lambda: predict_instances(*_logits_and_masks(model(one))), steps)
    # FlopCounterMode's module tracker trips over parameters that require grad inside a no_grad region (the
    # BEVFormer encoder's past frames): count with frozen parameters instead, after the timing
    model.requires_grad_(False)
    with FlopCounterMode(display=False) as counter:
        model(one)
    flops = counter.get_total_flops()
    peak = matmul_flops_per_s(dtype=torch.bfloat16 if amp else torch.float32)
    return {
        "input": run.model.encoder.input,
        "encoder": run.model.encoder.kind,
        "amp": run.train.amp,
        "params_M": sum(p.numel() for p in model.parameters()) / 1e6,
        "train_samples_per_s": batch_size / step_s,
        "latency_ms": {k: 1e3 * v for k, v in stages.items()},
        "gflops_per_sample": flops / 1e9,
        "achieved_gflops_per_s": flops / stages["total"] / 1e9,
        "matmul_gflops_per_s": peak / 1e9,
        "fraction_of_matmul": flops / stages["total"] / peak,
        "peak_rss_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "threads": torch.get_num_threads(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--preset", choices=sorted(PRESETS), default="small")
    parser.add_argument("--input", nargs="*", default=["oracle-bev", "cameras"], choices=["oracle-bev", "cameras"])
    parser.add_argument("--amp", nargs="*", default=["none", "bf16"], choices=["none", "bf16"])
    parser.add_argument("--encoder", nargs="*", default=["bevdet4d"], choices=["bevdet4d", "bevformer"],
                        help="camera-track encoders to measure (the oracle-bev track has none)")
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--one", help=argparse.SUPPRESS)  # internal: run one configuration, print JSON
    args = parser.parse_args(argv)
    base = PRESETS[args.preset]
    if args.one:
        input_, amp, kind = args.one.split(",")
        encoder = dataclasses.replace(base.model.encoder, input=input_, kind=kind)
        run = dataclasses.replace(
            base,
            model=dataclasses.replace(base.model, encoder=encoder),
            train=dataclasses.replace(base.train, amp=amp),
        )
        print(json.dumps(measure(run, args.data, args.batch_size or base.train.batch_size, args.steps)))
        return 0
    print(f"preset {args.preset}; {torch.get_num_threads()} threads; one process per row\n")
    print("| input | encoder | amp | params | train samples/s | latency ms (encoder / predictor / decoder / inference / total) "
          "| GFLOPs/sample | achieved GFLOP/s (of matmul's) | peak RSS MiB |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    rows = [(i, k, a) for i in args.input for k in (args.encoder if i == "cameras" else ["-"]) for a in args.amp]
    for input_, kind, amp in rows:
        cmd = [sys.executable, "-m", "benchmarks.model_speed", "--data", str(args.data), "--preset", args.preset,
               "--steps", str(args.steps), "--one", f"{input_},{amp},{kind if kind != '-' else 'bevdet4d'}"]
        if args.batch_size:
            cmd += ["--batch-size", str(args.batch_size)]
        r = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.splitlines()[-1])
        lat = r["latency_ms"]
        print(
            f"| {input_} | {kind} | {amp} | {r['params_M']:.2f} M | {r['train_samples_per_s']:.2f} | "
            f"{lat['encoder']:.0f} / {lat['predictor']:.0f} / {lat['decoder']:.0f} / {lat['inference']:.0f} / "
            f"**{lat['total']:.0f}** | {r['gflops_per_sample']:.1f} | {r['achieved_gflops_per_s']:.1f} of "
            f"{r['matmul_gflops_per_s']:.0f} ({100 * r['fraction_of_matmul']:.0f} %) | {r['peak_rss_MiB']:.0f} |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
