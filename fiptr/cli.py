"""The `fiptr` command: a table from command names to plain functions. Flags are checked before any work; any
failure, a wrong value or a fault met later (fiptr.errors), is a one-line error and exit code 2."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from fiptr.baselines.reference import REFERENCE_PREDICTORS
from fiptr.cli_args import ArgumentParser, device_name, fail, non_negative_int, positive_float, positive_int
from fiptr.config import ENCODERS, INPUTS, RUN_PRESETS
from fiptr.demo import DEMO_STEPS
from simdata.config import DATA_PRESETS

if TYPE_CHECKING:  # torch-heavy; imported by the commands that use them
    from fiptr.checkpoint import Checkpoint
    from simdata.dataset import SimBEVDataset


def cmd_generate(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import dataclasses

    from simdata.config import apply_overrides
    from simdata.generate import generate_dataset
    from simdata.shards import Shard
    from simdata.storage import DatasetError

    try:
        cfg = DATA_PRESETS[args.preset]
        cfg = apply_overrides(cfg, args.set)
        changes = {k: v for k, v in (("episodes", args.episodes), ("seed", args.seed)) if v is not None}
        cfg = dataclasses.replace(cfg, **changes)
        shard = Shard.parse(args.shard) if args.shard else Shard()
        manifest = generate_dataset(cfg, args.out, workers=args.workers, preset=args.preset,
                                    progress=not args.quiet, shard=shard)  # fmt: skip
    except (ValueError, FileExistsError, DatasetError) as e:
        fail(parser, str(e))
    if shard.count > 1:
        print(f"wrote shard {shard.index}/{shard.count} ({len(manifest['episodes'])} episodes) to {args.out}; "
              f"when every shard is done: fiptr merge --out DATASET SHARD_FOLDERS...")  # fmt: skip
        return 0
    c = manifest["counts"]
    print(
        f"wrote {c['episodes']} episodes, {c['frames']} frames, samples {c['samples']}, "
        f"{c['bytes'] / 2**20:.1f} MiB to {args.out}"
    )
    return 0


def cmd_merge(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from simdata.generate import merge_dataset
    from simdata.storage import DatasetError

    try:
        manifest = merge_dataset(args.out, args.shards or [args.out])
    except (FileExistsError, DatasetError) as e:
        fail(parser, str(e))
    c = manifest["counts"]
    print(f"merged {c['episodes']} episodes, samples {c['samples']}, into {args.out}")
    return 0


def wrote_message(path: Path, asked: Path | None) -> str:
    """What a command wrote; a video written as a GIF because MP4 could not be encoded says so."""
    if asked is not None and path.suffix != Path(asked).suffix:
        return f"no MP4 encoder in this OpenCV: wrote an animated GIF instead, {path}"
    return f"wrote {path}"


def check_out_or_video(args: argparse.Namespace, parser: argparse.ArgumentParser, out: str, video: str,
                       episode: str) -> None:  # fmt: skip
    """Exactly one of --out and --video, and --video with its --episode; else a one-line error."""
    if (args.video is None) == (args.out is None):
        fail(parser, f"give {out} or --episode N --video OUT.mp4 ({video})")
    if args.video is not None and args.episode is None:
        fail(parser, f"--video needs --episode N ({episode})")


def cmd_show(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from simdata.show import show_sample
    from simdata.storage import DatasetError
    from simdata.video import write_episode_video

    check_out_or_video(args, parser, "--out PNG (one sample)", "a whole episode", "the episode's index in the manifest")
    try:
        if args.video is not None:
            path = write_episode_video(args.dir, args.episode, args.video, fps=args.fps, progress=not args.quiet)
        else:
            path = show_sample(args.dir, args.index, args.out, split=args.split)
    except (DatasetError, IndexError) as e:
        fail(parser, str(e))
    print(wrote_message(path, args.video))
    return 0


def open_checkpoint(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Checkpoint:
    """The checkpoint of --checkpoint (fiptr.checkpoint.Checkpoint), or a one-line error naming the flag."""
    from fiptr.checkpoint import load_checkpoint

    try:
        return load_checkpoint(args.checkpoint)
    except (FileNotFoundError, ValueError) as e:
        fail(parser, f"--checkpoint: {e}")


def open_split(args: argparse.Namespace, parser: argparse.ArgumentParser, ckpt: Checkpoint | None) -> SimBEVDataset:
    """--split of --data (a generated dataset or a nuScenes-format folder), with images when the checkpoint's
    model reads cameras; a one-line error if it is empty. A nuScenes folder that is not an export takes its grid,
    window and image size from the checkpoint (or --preset)."""
    from simdata.conventions import LabelConvention
    from simdata.datasets import open_dataset
    from simdata.storage import DatasetError

    cameras = ckpt is not None and ckpt.cameras
    convention = LabelConvention(newborns=getattr(args, "newborns", False),
                                 min_visibility=2 if getattr(args, "drop_invisible", False) else 1)  # fmt: skip
    preset = getattr(args, "preset", None) or "small"
    config = ckpt.data if ckpt is not None else DATA_PRESETS[preset]
    try:
        ds = open_dataset(args.data, args.split, config=config, cameras=cameras, convention=convention)
    except (DatasetError, ValueError) as e:
        fail(parser, str(e))
    if len(ds) == 0:
        fail(parser, f"--split {args.split}: {args.data} has no samples in this split")
    return ds  # type: ignore[no-any-return]


def check_fits(args: argparse.Namespace, parser: argparse.ArgumentParser, ckpt: Checkpoint, ds: SimBEVDataset) -> None:
    """The checkpoint runs on the split's data (grid, window, cameras), or a one-line error naming the flag."""
    try:
        ckpt.check_data(ds.manifest["config"], args.data)
    except ValueError as e:
        fail(parser, f"--checkpoint: {e}")


def cmd_export_nuscenes(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import time

    from simdata.nuscenes.export import export_nuscenes
    from simdata.storage import DatasetError

    start = time.perf_counter()
    try:
        summary = export_nuscenes(args.data, args.out, version=args.version, progress=not args.quiet)
    except (DatasetError, FileExistsError, ValueError) as e:
        fail(parser, str(e))
    size = sum(p.stat().st_size for p in args.out.rglob("*") if p.is_file())
    print(f"wrote {len(summary['scenes'])} scenes to {args.out} ({size / 2**20:.1f} MiB, "
          f"{time.perf_counter() - start:.0f} s); open it with nuscenes.NuScenes({args.version!r}, "
          f"dataroot={str(args.out)!r})")  # fmt: skip
    return 0


def cmd_eval(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from fiptr.evaluate import evaluate, evaluate_checkpoint, format_scores
    from simdata.storage import write_json_atomic

    check_out_or_video(args, parser, "--out JSON (scores)", "one episode's predictions",
                       "an episode of --split, by its index in the manifest")  # fmt: skip
    ckpt = open_checkpoint(args, parser) if args.checkpoint is not None else None
    ds = open_split(args, parser, ckpt)
    if ckpt is not None:
        check_fits(args, parser, ckpt, ds)
    if args.video is not None:
        return write_eval_video(args, parser, ckpt, ds)
    if ckpt is not None:
        result = evaluate_checkpoint(ckpt, ds, args.out, device=args.device, pictures=args.pictures,
                                     progress=not args.quiet)  # fmt: skip
        print(format_scores(args.checkpoint.parent.name or str(args.checkpoint), result))
        return 0
    from fiptr.baselines.reference import build_reference_predictor

    predict = build_reference_predictor(args.predictor, grid=ds.grid, dt_s=ds.config.sim.keyframe_s)
    result = evaluate(ds, predict, ds.grid, progress=not args.quiet)
    result = {**result, "predictor": args.predictor, "data": str(args.data), "split": args.split}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out, result)
    print(format_scores(args.predictor, result))
    return 0


def write_eval_video(args: argparse.Namespace, parser: argparse.ArgumentParser, ckpt: Checkpoint | None,
                     ds: SimBEVDataset) -> int:  # fmt: skip
    from fiptr.baselines.reference import build_reference_predictor
    from fiptr.evaluate import model_predictor, trained_precision
    from fiptr.prediction_video import write_prediction_video
    from simdata.storage import DatasetError

    if ckpt is not None:
        model = ckpt.model(args.device)
        predict = model_predictor(model, args.device, ckpt.run.model.mask_threshold,
                                  trained_precision(ckpt, args.device))  # fmt: skip
        name = f"{ckpt.run.model.kind} ({args.checkpoint.parent.name or args.checkpoint}, step {ckpt.step})"
    else:
        predict = build_reference_predictor(args.predictor, grid=ds.grid, dt_s=ds.config.sim.keyframe_s)
        name = args.predictor
    try:
        path = write_prediction_video(predict, ds, args.episode, args.video, name, fps=args.fps,
                                      progress=not args.quiet)  # fmt: skip
    except DatasetError as e:
        fail(parser, str(e))
    print(wrote_message(path, args.video))
    return 0


def cmd_diagnose(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from fiptr.baselines.reference import build_reference_predictor
    from fiptr.diagnose import OUTCOMES, diagnose_model, diagnose_predictor
    from fiptr.diagnose_picture import diagnosis_picture
    from fiptr.evaluate import format_scores, trained_precision
    from simdata.show import write_png
    from simdata.storage import write_json_atomic

    if args.predictor is not None and args.out is None:
        fail(parser, "--predictor needs --out JSON (a checkpoint's diagnosis goes beside it by default)")
    ckpt = open_checkpoint(args, parser) if args.checkpoint is not None else None
    ds = open_split(args, parser, ckpt)
    if ckpt is not None:
        check_fits(args, parser, ckpt, ds)
        out = args.out or args.checkpoint.with_name(f"diagnosis_{args.split}.json")
        result = diagnose_model(ckpt.model(args.device), ds, threshold=ckpt.run.model.mask_threshold,
                                device=args.device, limit=args.limit, amp=trained_precision(ckpt, args.device),
                                progress=not args.quiet)  # fmt: skip
        name = Path(args.checkpoint).parent.name or str(args.checkpoint)
        result = {**result, "checkpoint": str(args.checkpoint), "step": ckpt.step}
        title = f"{args.checkpoint} (step {ckpt.step}), {args.split} split"
    else:
        out, name = args.out, args.predictor
        predict = build_reference_predictor(args.predictor, grid=ds.grid, dt_s=ds.config.sim.keyframe_s)
        result = {**diagnose_predictor(predict, ds, limit=args.limit, progress=not args.quiet),
                  "predictor": args.predictor}  # fmt: skip
        title = f"{args.predictor}, {args.split} split"
    result = {**result, "data": str(args.data), "split": args.split}
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out, result)
    write_png(out.with_suffix(".png"), diagnosis_picture(result, title))
    far = result["outcomes"]["far"]
    shares = {o: sum(far[t][o] for t in far) / max(sum(far[t]["instances"] for t in far), 1) for o in OUTCOMES}
    print(format_scores(name, {**result["scores"], "samples": result["samples"]}))
    print("far, all frames: " + ", ".join(f"{o.replace('_', ' ')} {100 * v:.1f} %" for o, v in shares.items()))
    last = max(result["matched_by_present_speed"]["far"], key=int)
    print(f"far, t = {last}, matched by speed at t = 0: " + ", ".join(
        f"{b} m/s {100 * c['matched'] / c['instances']:.1f} % of {c['instances']}"
        for b, c in result["matched_by_present_speed"]["far"][last].items()))  # fmt: skip
    print(f"far, t = {last}, the ids matched at t = 0: " + ", ".join(
        f"{b} m/s {100 * c['iou_over_half'] / c['instances']:.1f} % still IoU > 0.5, "
        f"{100 * c['gone'] / c['instances']:.1f} % gone"
        for b, c in result["followed_to_last_frame"]["far"].items()))  # fmt: skip
    if "preferred_threshold" in result:
        print(f"preferred mask threshold {result['preferred_threshold']:g} (used {result['threshold']:g})")
    print(f"wrote {out} and {out.with_suffix('.png')}")
    return 0


def cmd_train(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from fiptr.config import read_run_config, resolve_run_config
    from fiptr.evaluate import format_scores
    from fiptr.train import CHECKPOINT, train
    from simdata.config import apply_overrides
    from simdata.datasets import dataset_kind
    from simdata.nuscenes.export import read_export_record
    from simdata.storage import DatasetError, read_manifest

    flags = {"--preset": args.preset, "--input": args.input, "--encoder": args.encoder, "--steps": args.steps}
    try:
        kind = dataset_kind(args.data)
        # a run config holds no grid: a nuScenes folder that is not an export takes it from --preset
        raw_nuscenes = kind == "nuscenes" and read_export_record(args.data) is None
        if args.config is not None:
            given = [f for f, v in flags.items() if v is not None and not (f == "--preset" and raw_nuscenes)]
            if given:
                fail(parser, f"--config {args.config}: holds the whole run config; {given[0]} would be ignored "
                             "(use --set KEY=VALUE to change a field)")  # fmt: skip
            if raw_nuscenes and args.preset is None:
                fail(parser, f"--data {args.data}: a nuScenes folder that is not an export; with --config, pass "
                             "--preset to name its grid, window and image size")  # fmt: skip
            run = apply_overrides(read_run_config(args.config), args.set)
        else:
            chosen = {k: v for k, v in (("input", args.input), ("encoder", args.encoder)) if v is not None}
            run = resolve_run_config(args.preset or "small", steps=args.steps, sets=args.set, **chosen)
        if kind == "simbev":
            read_manifest(args.data)  # a broken manifest is a one-line error before any work
    except (ValueError, DatasetError) as e:
        fail(parser, str(e))
    if (args.out / CHECKPOINT).exists() and not args.resume:
        fail(parser, f"--out {args.out}: holds a run ({CHECKPOINT}); pass --resume to continue it or choose another")
    if args.tensorboard:
        from fiptr.metrics_log import require_tensorboard

        try:
            require_tensorboard()
        except ImportError as e:
            fail(parser, str(e))
    try:
        result = train(run, args.data, args.out, device=args.device, resume=args.resume, progress=not args.quiet,
                       tensorboard=args.tensorboard, data_config=DATA_PRESETS[args.preset or "small"])  # fmt: skip
    except ValueError as e:
        fail(parser, str(e))
    if result:  # empty on the ranks other than 0 under torchrun
        print(format_scores("val", result))
    return 0


def cmd_demo(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from fiptr.demo import run_demo

    return run_demo(args.out, workers=args.workers, steps=args.steps)


def build_parser() -> tuple[ArgumentParser, dict[str, ArgumentParser]]:
    parser = ArgumentParser(prog="fiptr", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)
    subs: dict[str, ArgumentParser] = {}

    p = subs["generate"] = sub.add_parser("generate", help="simulate and render a dataset")
    p.add_argument("--out", type=Path, required=True,
                   help="new or empty folder; an unfinished generation there (same flags) is resumed")  # fmt: skip
    p.add_argument("--preset", choices=sorted(DATA_PRESETS), default="small")
    p.add_argument("--episodes", type=positive_int, help="number of episodes (default: the preset's)")
    p.add_argument("--seed", type=non_negative_int, help="base seed; episode i uses seed + i")
    p.add_argument("--workers", type=positive_int, default=1, help="worker processes")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config field, e.g. sim.traffic_density=1.5 (repeatable)",
    )
    p.add_argument("--shard", metavar="i/N", help="only episodes i, i + N, i + 2N, ... (a job array's task i)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_generate)

    p = subs["merge"] = sub.add_parser("merge", help="join the shards of fiptr generate --shard i/N into a dataset")
    p.add_argument("--out", type=Path, required=True, help="the dataset folder (may be the shards' own folder)")
    p.add_argument("shards", type=Path, nargs="*", help="folders the shards were written to (default: --out)")
    p.set_defaults(func=cmd_merge)

    p = subs["show"] = sub.add_parser("show", help="draw one sample (PNG) or a whole episode (video)")
    p.add_argument("dir", type=Path, help="dataset folder")
    p.add_argument("--index", type=non_negative_int, default=0)
    p.add_argument("--split", choices=("train", "val", "test"), default="train")
    p.add_argument("--out", type=Path, help="PNG file to write (one sample: cameras, BEV labels, flow)")
    p.add_argument("--episode", type=non_negative_int, help="with --video: the episode's index in the manifest")
    p.add_argument("--video", type=Path, help="MP4 file to write (an animated GIF where MP4 cannot be encoded)")
    p.add_argument("--fps", type=positive_float, default=1.0, help="video frames per second (keyframes: 2 Hz)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_show)

    p = subs["eval"] = sub.add_parser("eval", help="score a checkpoint or a reference predictor (IoU, VPQ near/far)")
    p.add_argument("--data", type=Path, required=True)
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--checkpoint", type=Path, help="RUN/checkpoint.pt written by fiptr train")
    what.add_argument("--predictor", choices=REFERENCE_PREDICTORS)
    p.add_argument("--device", type=device_name, default="cpu", help="cpu, cuda, cuda:1, ...")
    p.add_argument("--pictures", type=non_negative_int, default=3, help="prediction pictures to write beside --out")
    p.add_argument("--split", choices=("train", "val", "test"), default="test")
    p.add_argument("--out", type=Path, help="metrics JSON to write")
    p.add_argument("--episode", type=non_negative_int, help="with --video: an episode of --split (manifest index)")
    p.add_argument("--video", type=Path, help="MP4 of the episode's predictions beside the ground truth, instead of "
                   "scores (an animated GIF where MP4 cannot be encoded)")  # fmt: skip
    p.add_argument("--fps", type=positive_float, default=1.0, help="video frames (windows) per second")
    p.add_argument("--newborns", action="store_true", help="also count vehicles that first enter the range, "
                   "visible, in a future frame (FIERY's convention; default: those of the present frame)")  # fmt: skip
    p.add_argument("--drop-invisible", action="store_true", help="drop vehicles of nuScenes visibility level 1, "
                   "0-40 %% visible, until seen better (FIERY's and PowerBEV's convention)")  # fmt: skip
    p.add_argument("--preset", choices=sorted(DATA_PRESETS), help="with --predictor on a nuScenes folder that is "
                   "not an export: its grid, window and image size (default: small)")  # fmt: skip
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_eval)

    p = subs["diagnose"] = sub.add_parser(
        "diagnose",
        help="why a checkpoint (or a reference predictor) scores what it scores: per frame and range, matched / "
        "merged / fragmented / missed instances, false positives, scores, centre error, the best mask threshold, "
        "the matched share by speed (JSON and PNG)",
    )
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--checkpoint", type=Path, help="RUN/checkpoint.pt written by fiptr train")
    what.add_argument("--predictor", choices=REFERENCE_PREDICTORS, help="a reference predictor (needs --out)")
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--split", choices=("train", "val", "test"), default="val")
    p.add_argument("--limit", type=positive_int, help="the first N samples of the split (default: all)")
    p.add_argument("--device", type=device_name, default="cpu", help="cpu, cuda, cuda:1, ... (a checkpoint's)")
    p.add_argument("--out", type=Path, help="JSON to write, the PNG beside it (default for --checkpoint: "
                   "RUN/diagnosis_SPLIT.json)")  # fmt: skip
    p.add_argument("--preset", choices=sorted(DATA_PRESETS), help="with --predictor on a nuScenes folder that is "
                   "not an export: its grid, window and image size (default: small)")  # fmt: skip
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_diagnose)

    p = subs["export-nuscenes"] = sub.add_parser(
        "export-nuscenes", help="write a dataset in nuScenes format (tables, images, maps) for nuscenes-devkit"
    )
    p.add_argument("data", type=Path, help="dataset folder (fiptr generate)")
    p.add_argument("--out", type=Path, required=True, help="new or empty folder")
    p.add_argument("--version", choices=("v1.0-mini", "v1.0-trainval"), default="v1.0-trainval",
                   help="the tables' folder name, which the peers' configs name")  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_export_nuscenes)

    p = subs["train"] = sub.add_parser("train", help="train FipTR or the dense baseline (model.kind)")
    p.add_argument("--data", type=Path, required=True,
                   help="dataset folder (fiptr generate) or a nuScenes-format folder (read with --preset's grid, "
                   "window and image size unless it is an export)")  # fmt: skip
    p.add_argument("--out", type=Path, required=True, help="run folder: metrics.jsonl, checkpoint.pt")
    p.add_argument("--preset", choices=sorted(RUN_PRESETS), help="the config's preset (default: small); with "
                   "--config, only the grid of a nuScenes folder that is not an export")  # fmt: skip
    p.add_argument("--steps", type=positive_int)
    p.add_argument("--device", type=device_name, default="cpu", help="cpu, cuda, cuda:1, ...")
    p.add_argument("--input", choices=INPUTS, help="default: cameras")
    p.add_argument("--encoder", choices=ENCODERS, help="default: bevdet4d")
    p.add_argument("--config", type=Path, metavar="FILE",
                   help="the whole run config as JSON (what fiptr-bench writes for a run), instead of "
                   "--preset/--input/--encoder/--steps")  # fmt: skip
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--tensorboard", action="store_true", help="also log to --out/tensorboard (needs tensorboard)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config field, e.g. train.amp=bf16 or model.decoder.queries=40 (repeatable)",
    )
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_train)

    p = subs["demo"] = sub.add_parser("demo", help="the main job: generate tiny, evaluate, draw")
    p.add_argument("--out", type=Path, default=Path("runs/demo"))
    p.add_argument("--workers", type=positive_int, default=2)
    p.add_argument("--steps", type=positive_int, default=DEMO_STEPS, help="FipTR training steps")
    p.set_defaults(func=cmd_demo)

    debug = "show the traceback of a failure, not its one line (or set FIPTR_DEBUG=1)"
    parser.add_argument("--debug", action="store_true", help=debug)
    for p in subs.values():  # after the command too; SUPPRESS keeps the top-level's value when absent here
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=debug)
    return parser, subs


def main(argv: list[str] | None = None) -> int:
    parser, subs = build_parser()
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["bench"]:  # the subcommand it used to be
        parser.error("bench: the benchmark suites have their own command: fiptr-bench (or python -m benchmarks)")
    args = parser.parse_args(argv)
    command = subs[args.command]
    return reporting_failures(command, lambda: int(args.func(args, command)), debug=args.debug)


def reporting_failures(parser: argparse.ArgumentParser, call: Callable[[], int], *, debug: bool) -> int:
    """`call()`, any exception it raises turned into one line and exit code 2 (its traceback with `debug` or
    FIPTR_DEBUG=1), an interrupt into exit code 130."""
    from fiptr.errors import debug_wanted, one_line

    try:
        return call()
    except KeyboardInterrupt:
        parser.exit(130, f"{parser.prog}: interrupted\n")
    except Exception as e:
        if debug_wanted(debug):
            raise
        fail(parser, one_line(e))


if __name__ == "__main__":
    sys.exit(main())
