"""Model speed and memory: training samples/s, inference latency per sample by stage (post-processing
included), parameters, peak memory, FLOPs per sample and the achieved FLOP/s as a fraction of a large matmul's,
measured in the same run. FipTR and the dense baseline alike.

    python -m benchmarks.model_speed --data data/small [--preset small] [--amp none bf16]
    python -m benchmarks.model_speed --data data/small --one --input cameras --set model.kind=dense  # one row, JSON

Each configuration runs in its own process (peak memory is the process's maximum resident set).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

from fiptr.config import PRESETS, RunConfig
from fiptr.model.fiptr import build_model
from fiptr.train import build_training_criterion, compute_losses
from simdata.config import apply_overrides
from simdata.dataset import SimBEVDataset, collate

# (row name, input, --set overrides): what the table mode measures
ROWS = (
    ("fiptr", "oracle-bev", ()),
    ("fiptr (bevdet4d)", "cameras", ()),
    ("fiptr (bevformer)", "cameras", ("model.encoder.kind=bevformer",)),
    ("dense", "oracle-bev", ("model.kind=dense", "model.predictor.kind=cnn")),
    ("dense (bevdet4d)", "cameras", ("model.kind=dense", "model.predictor.kind=cnn")),
)
STAGES = ("encoder", "predictor", "decoder", "post-processing", "total")


def matmul_flops_per_s(n: int = 2048, dtype: torch.dtype = torch.float32, repeats: int = 5) -> float:
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    a @ b
    t0 = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * n**3 * repeats / (time.perf_counter() - t0)


def timed(fn: Any, repeats: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def run_config(preset: str, input_: str, amp: str, overrides: list[str]) -> RunConfig:
    return apply_overrides(PRESETS[preset], [f"model.encoder.input={input_}", f"train.amp={amp}", *overrides])


def measure(run: RunConfig, data: Path, batch_size: int, steps: int) -> dict[str, Any]:
    torch.manual_seed(0)
    cameras = run.model.encoder.input == "cameras"
    ds = SimBEVDataset(data, "train", cameras=cameras, verify=False)
    model = build_model(run.model, ds.config)
    criterion = build_training_criterion(run, ds.grid)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    batch = collate([ds[i * 7 % len(ds)] for i in range(batch_size)])
    amp = run.train.amp == "bf16"

    def train_step() -> None:
        total, _ = compute_losses(model, criterion, batch, run, amp)
        optimizer.zero_grad()
        total.backward()
        optimizer.step()

    step_s = timed(train_step, steps)
    model.eval()
    one = collate([ds[0]])
    dense = run.model.kind == "dense"
    second: torch.nn.Module = getattr(model, "heads" if dense else "decoder")
    stages: dict[str, float] = {}
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
        enc = model.encoder(one)
        bev = enc["bev"] if model.bev_stride == 1 else F.avg_pool2d(enc["bev"], model.bev_stride)
        pred = model.predictor(bev)
        out = {k: v.float() if isinstance(v, torch.Tensor) else v for k, v in model(one).items()}
        stages["encoder"] = timed(lambda: model.encoder(one), steps)
        stages["predictor"] = timed(lambda: model.predictor(bev), steps)
        stages["decoder"] = timed(lambda: second(pred["features"]), steps)  # the dense heads for the dense model
        stages["post-processing"] = timed(lambda: model.instances(out, run.model.mask_threshold), steps)
        stages["total"] = timed(lambda: model.instances(model(one), run.model.mask_threshold), steps)
    # FlopCounterMode's module tracker trips over parameters that require grad inside a no_grad region (the
    # BEVFormer encoder's past frames): count with frozen parameters instead, after the timing
    model.requires_grad_(False)
    with FlopCounterMode(display=False) as counter:
        model(one)
    flops = counter.get_total_flops()
    peak = matmul_flops_per_s(dtype=torch.bfloat16 if amp else torch.float32)
    return {
        "model": run.model.kind,
        "input": run.model.encoder.input,
        "encoder": run.model.encoder.kind if cameras else "oracle",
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


def measure_in_child(data: Path, preset: str, input_: str, amp: str, overrides: list[str] | tuple[str, ...],
                     steps: int, batch_size: int | None = None) -> dict[str, Any]:  # fmt: skip
    """One configuration in its own process (its own peak memory); the JSON it prints."""
    cmd = [sys.executable, "-m", "benchmarks.model_speed", "--data", str(data), "--preset", preset, "--steps",
           str(steps), "--one", "--input", input_, "--amp", amp]  # fmt: skip
    for kv in overrides:
        cmd += ["--set", kv]
    if batch_size:
        cmd += ["--batch-size", str(batch_size)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.splitlines()[-1])


def table_header() -> list[str]:
    return ["| model | input | amp | params | train samples/s | latency ms (encoder / predictor / decoder or heads / "
            "post-processing / total) | GFLOPs/sample | achieved GFLOP/s (of matmul's) | peak RSS MiB |",
            "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip


def table_row(name: str, r: dict[str, Any]) -> str:
    lat = " / ".join(f"{r['latency_ms'][k]:.0f}" for k in STAGES[:-1]) + f" / **{r['latency_ms']['total']:.0f}**"
    return (f"| {name} | {r['input']} | {r['amp']} | {r['params_M']:.2f} M | {r['train_samples_per_s']:.2f} | {lat} | "
            f"{r['gflops_per_sample']:.1f} | {r['achieved_gflops_per_s']:.1f} of {r['matmul_gflops_per_s']:.0f} "
            f"({100 * r['fraction_of_matmul']:.0f} %) | {r['peak_rss_MiB']:.0f} |")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--preset", choices=sorted(PRESETS), default="small")
    parser.add_argument("--amp", nargs="*", default=["bf16"], choices=["none", "bf16"])
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--one", action="store_true", help="measure one configuration here and print its JSON")
    parser.add_argument("--input", choices=["oracle-bev", "cameras"], default="oracle-bev", help="with --one")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="with --one")
    args = parser.parse_args(argv)
    if args.one:
        run = run_config(args.preset, args.input, args.amp[0], args.set)
        print(json.dumps(measure(run, args.data, args.batch_size or run.train.batch_size, args.steps)))
        return 0
    print(f"preset {args.preset}; {torch.get_num_threads()} threads; one process per row\n")
    print("\n".join(table_header()))
    for name, input_, overrides in ROWS:
        for amp in args.amp:
            r = measure_in_child(args.data, args.preset, input_, amp, overrides, args.steps, args.batch_size)
            print(table_row(name, r), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
