"""Model speed and memory: training samples/s, inference latency per sample by stage (post-processing
included), parameters, peak memory, FLOPs per sample and the achieved FLOP/s as a fraction of a large matmul's,
measured in the same run. FipTR and the dense baseline alike.

    python -m benchmarks.model_speed --data data/small [--preset small] [--amp none bf16] [--plain-step]
    python -m benchmarks.model_speed --data data/small --baseline REV --baseline-data data/small-v1  # before/after
    python -m benchmarks.model_speed --data data/paper --preset paper --device cuda  # benchmarks/gpu_check.sh
    python -m benchmarks.model_speed --data data/small --one --input cameras --set model.kind=dense  # one row, JSON

Each configuration runs in its own process (peak memory is the process's maximum resident set).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode

from benchmarks.suites import LITE0
from fiptr.config import RUN_PRESETS, RunConfig
from fiptr.errors import ChildFailed
from fiptr.model.stride import to_predictor_grid
from fiptr.models import build_criterion, build_model
from fiptr.precision import uses_bf16
from fiptr.train import build_optimizer, compute_losses, to_training_layout
from simdata.config import apply_overrides
from simdata.dataset import SimBEVDataset, collate, to_device

# (row name, input, --set overrides): what the table mode measures
ROWS = (
    ("fiptr", "oracle-bev", ()),
    ("fiptr (bevdet4d)", "cameras", ()),
    ("fiptr (bevformer)", "cameras", ("model.encoder.kind=bevformer",)),
    # the ImageNet-pretrained backbone as benchmarks.suites.PRETRAINED trains it
    ("fiptr (bevdet4d, lite0)", "cameras", LITE0),
    ("dense", "oracle-bev", ("model.kind=dense", "model.predictor.kind=cnn")),
    ("dense (bevdet4d)", "cameras", ("model.kind=dense", "model.predictor.kind=cnn")),
)
# The step as it ran before the fast-step options (TrainConfig.channels_last, fused_adamw): --plain-step measures
# it beside each row, so the ratio comes from one run on one machine
PLAIN_STEP = ("train.channels_last=false", "train.fused_adamw=false")
STAGES = ("encoder", "predictor", "decoder", "post-processing", "total")


MATMUL_SIZES = (1024, 2048, 4096)


def matmul_flops_per_s(dtype: torch.dtype = torch.float32, sizes: tuple[int, ...] = MATMUL_SIZES,
                       repeats: int = 3) -> dict[str, Any]:  # fmt: skip
    """The reference the achieved FLOP/s is a fraction of: square matmuls of `dtype` tensors (bf16 tensors for a
    bf16 row, not autocast), one warm-up product per size, then the fastest of `repeats` timed ones, best over
    `sizes` (a small matmul under-fills the cores, a cold one pays for the first allocation and packing)."""
    best = {"matmul_gflops_per_s": 0.0, "matmul_n": 0}
    for n in sizes:
        a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
        a @ b
        for _ in range(repeats):
            t0 = time.perf_counter()
            a @ b
            rate = 2 * n**3 / (time.perf_counter() - t0) / 1e9
            if rate > best["matmul_gflops_per_s"]:
                best = {"matmul_gflops_per_s": rate, "matmul_n": n}
    return {**best, "matmul_dtype": str(dtype).removeprefix("torch."), "matmul_repeats": repeats}


def with_reference(result: dict[str, Any], reference: dict[str, Any]) -> dict[str, Any]:
    """A measured row with the matmul reference and the fraction of it the model achieves."""
    fraction = result["achieved_gflops_per_s"] / reference["matmul_gflops_per_s"]
    return {**result, **reference, "fraction_of_matmul": fraction}


def reference_dtype(amp: str) -> torch.dtype:
    """The matmul reference's dtype for rows run with `train.amp = amp` here: bf16 where they autocast to it (for
    "auto": where this CPU multiplies bf16 natively, fiptr.precision), else fp32."""
    return torch.bfloat16 if uses_bf16(amp, "cpu") else torch.float32


def timed(fn: Any, repeats: int, device: torch.device | None = None) -> float:
    """Seconds per call after one warm-up call; on a GPU the queued kernels are waited for at both ends."""
    sync = torch.cuda.synchronize if device is not None and device.type == "cuda" else (lambda: None)
    fn()
    sync()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    sync()
    return (time.perf_counter() - t0) / repeats


def run_config(preset: str, input_: str, amp: str, overrides: list[str]) -> RunConfig:
    return apply_overrides(RUN_PRESETS[preset], [f"model.encoder.input={input_}", f"train.amp={amp}", *overrides])


def training_setup(run: RunConfig, data: Path, batch_size: int, dev: torch.device) -> tuple[Any, ...]:
    """What fiptr.train builds for its step, with one fixed batch of the train split:
    (dataset, model, criterion, optimizer, batch, bf16). Seeded, so every measurement starts from the same weights."""
    torch.manual_seed(0)
    ds = SimBEVDataset(data, "train", cameras=run.model.encoder.input == "cameras", verify=False)
    model = to_training_layout(build_model(run.model, ds.config).to(dev), run)
    criterion = build_criterion(run.model, ds.grid).to(dev)
    optimizer = build_optimizer(model, run)
    batch = to_device(collate([ds[i * 7 % len(ds)] for i in range(batch_size)]), dev)
    return ds, model, criterion, optimizer, batch, uses_bf16(run.train.amp, dev)


def measure(run: RunConfig, data: Path, batch_size: int, steps: int, device: str = "cpu") -> dict[str, Any]:
    dev = torch.device(device)
    cameras = run.model.encoder.input == "cameras"
    ds, model, criterion, optimizer, batch, amp = training_setup(run, data, batch_size, dev)

    def train_step() -> None:  # fiptr.train's step
        total, _ = compute_losses(model, criterion, batch, amp)
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), run.train.grad_clip)
        optimizer.step()

    step_s = timed(train_step, steps, dev)
    model.eval()
    one = to_device(collate([ds[0]]), dev)
    head = model.instance_head
    stages: dict[str, float] = {}
    with torch.no_grad(), torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
        enc = model.encoder(one)
        bev = to_predictor_grid(enc["bev"], model.bev_stride)
        pred = model.predictor(bev)
        out = {k: v.float() if isinstance(v, torch.Tensor) else v for k, v in model(one).items()}
        stages["encoder"] = timed(lambda: model.encoder(one), steps, dev)
        stages["predictor"] = timed(lambda: model.predictor(bev), steps, dev)
        stages["decoder"] = timed(lambda: head(pred["features"]), steps, dev)  # the dense heads for the dense model
        stages["post-processing"] = timed(lambda: model.instances(out, run.model.mask_threshold), steps, dev)
        stages["total"] = timed(lambda: model.instances(model(one), run.model.mask_threshold), steps, dev)
    # FlopCounterMode's module tracker trips over parameters that require grad inside a no_grad region (the
    # BEVFormer encoder's past frames): count with frozen parameters instead, after the timing
    model.requires_grad_(False)
    with FlopCounterMode(display=False) as counter:
        model(one)
    flops = counter.get_total_flops()
    return {
        "model": run.model.kind,
        "input": run.model.encoder.input,
        "encoder": run.model.encoder.kind if cameras else "oracle",
        "amp": "bf16" if amp else "fp32",  # what ran: train.amp = auto resolves per machine
        "params_M": sum(p.numel() for p in model.parameters()) / 1e6,
        "train_samples_per_s": batch_size / step_s,
        "latency_ms": {k: 1e3 * v for k, v in stages.items()},
        "gflops_per_sample": flops / 1e9,
        "achieved_gflops_per_s": flops / stages["total"] / 1e9,
        "peak_rss_MiB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "threads": torch.get_num_threads(),
        "device": torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu",
        **({"peak_gpu_MiB": torch.cuda.max_memory_allocated(dev) / 2**20} if dev.type == "cuda" else {}),
    }


def measure_in_child(data: Path, preset: str, input_: str, amp: str, overrides: list[str] | tuple[str, ...],
                     steps: int, batch_size: int | None = None, tree: Path | None = None,
                     device: str = "cpu") -> dict[str, Any]:  # fmt: skip
    """One configuration in its own process (its own peak memory); the JSON it prints (no matmul reference:
    the caller measures that once, see with_reference). With `tree`, that checkout's code measures it."""
    cmd = [sys.executable, "-m", "benchmarks.model_speed", "--data", str(Path(data).resolve()), "--preset", preset,
           "--steps", str(steps), "--one", "--input", input_, "--amp", amp]  # fmt: skip
    cmd += [] if tree else ["--no-reference"]  # an older checkout may not know the flag (and measures its own)
    cmd += [] if device == "cpu" else ["--device", device]
    for kv in overrides:
        cmd += ["--set", kv]
    if batch_size:
        cmd += ["--batch-size", str(batch_size)]
    env = {**os.environ, "PYTHONPATH": str(tree)} if tree else None
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=tree, env=env)
    if done.returncode != 0:
        raise ChildFailed(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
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
    parser.add_argument("--preset", choices=sorted(RUN_PRESETS), default="small")
    parser.add_argument(
        "--amp",
        nargs="*",
        default=["auto"],
        choices=["auto", "none", "bf16"],
        help="train.amp of the rows (auto, the presets': bf16 only where the hardware has it)",
    )
    parser.add_argument("--batch-size", type=int)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--one", action="store_true", help="measure one configuration here and print its JSON")
    parser.add_argument("--input", choices=["oracle-bev", "cameras"], default="oracle-bev", help="with --one")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="with --one")
    parser.add_argument("--device", default="cpu", help="cpu or cuda (the matmul reference stays the CPU's)")
    parser.add_argument("--no-reference", action="store_true", help="with --one: leave out the matmul reference")
    parser.add_argument("--plain-step", action="store_true", help="also measure each row with the plain step")
    parser.add_argument("--only", action="append", choices=[name for name, *_ in ROWS], help="these rows only")
    parser.add_argument("--baseline", metavar="REV", help="also measure each row with the code of this git revision "
                        "(checked out in a temporary worktree), for the ratio of one run on one machine")  # fmt: skip
    parser.add_argument("--baseline-data", type=Path, help="the dataset the baseline reads (an older storage format)")
    args = parser.parse_args(argv)
    if args.one:
        run = run_config(args.preset, args.input, args.amp[0], args.set)
        result = measure(run, args.data, args.batch_size or run.train.batch_size, args.steps, args.device)
        if not args.no_reference:
            result = with_reference(result, matmul_flops_per_s(reference_dtype(args.amp[0])))
        print(json.dumps(result))
        return 0
    references = {amp: matmul_flops_per_s(reference_dtype(amp)) for amp in args.amp}
    notes = "; ".join(reference_note(r) for r in references.values())
    print(f"preset {args.preset}; {torch.get_num_threads()} threads; one process per row; {notes}\n")
    print("\n".join(table_header()))
    for name, input_, overrides in ROWS:
        if args.only and name not in args.only:
            continue
        for amp in args.amp:
            r = measure_in_child(args.data, args.preset, input_, amp, overrides, args.steps, args.batch_size,
                                 device=args.device)  # fmt: skip
            print(table_row(name, with_reference(r, references[amp])), flush=True)
            if args.baseline:
                with baseline_tree(args.baseline) as tree:
                    base = measure_in_child(args.baseline_data or args.data, args.preset, input_, amp, overrides,
                                            args.steps, args.batch_size, tree=tree)  # fmt: skip
                ratio = r["train_samples_per_s"] / base["train_samples_per_s"]
                print(table_row(f"{name}, at {args.baseline} ({ratio:.2f}x)", with_reference(base, references[amp])),
                      flush=True)  # fmt: skip
            if args.plain_step:
                plain = measure_in_child(args.data, args.preset, input_, amp, (*overrides, *PLAIN_STEP), args.steps,
                                         args.batch_size, device=args.device)  # fmt: skip
                ratio = r["train_samples_per_s"] / plain["train_samples_per_s"]
                row = table_row(f"{name}, plain step ({ratio:.2f}x)", with_reference(plain, references[amp]))
                print(row, flush=True)
    return 0


@contextlib.contextmanager
def baseline_tree(rev: str) -> Iterator[Path]:
    """A temporary git worktree of `rev` (this checkout's repository), removed afterwards."""
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(tree), rev], check=True)
        try:
            yield tree
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], check=True)


def reference_note(r: dict[str, Any]) -> str:
    sizes = ", ".join(map(str, MATMUL_SIZES))
    return (f"{r['matmul_dtype']} matmul reference {r['matmul_gflops_per_s']:.0f} GFLOP/s (best of "
            f"{r['matmul_repeats']} after a warm-up, at n = {r['matmul_n']} of {sizes})")  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
