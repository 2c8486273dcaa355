"""The commands of the top-level modules: `hannes train`, `validate`, `bench` and `export`
(the training layer), `hannes eval` (evaluate), `hannes demo` and `reproduce` (the pipeline).
The packages' commands are in their own `commands.py`; `cli` assembles them all."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from .bench import DEFAULT_RUNS, EXPORT_FORMATS, format_report, installed_version, run_bench
from .control.commands import add_inference_arg, parse_latency
from .errors import HannesError
from .evaluate import DEFAULT_SEED, evaluate
from .extras import require_extra
from .pipeline import Plan, check_objects_files, machine, run_demo, run_pipeline
from .policy.config import PRESETS, PolicyConfig, preset
from .results_doc import write_results
from .sim.commands import (
    add_perturb_args,
    add_plain_share_arg,
    add_tall_share_arg,
    check_plain_share,
    check_tall_share,
)
from .tasks import parse_scenarios
from .train import train
from .validate import format_summary, validate


def _cmd_train(args) -> int:
    require_extra("policy", "train")
    if args.resume:
        if args.set or args.preset or args.init_from:
            raise HannesError(
                "--resume continues a run with its own config: drop --preset/--set/--init-from"
            )
        if args.out and Path(args.out).resolve() != Path(args.resume).resolve():
            raise HannesError("--out and --resume name different run folders")
        result = train(
            args.dataset, args.resume, resume=True, device=args.device, progress=not args.quiet
        )
    else:
        if not args.out:
            raise HannesError("--out RUN_DIR is required (or --resume RUN_DIR)")
        config = _new_run_config(args)
        result = train(
            args.dataset,
            args.out,
            config,
            device=args.device,
            progress=not args.quiet,
            init_from=args.init_from,
        )
    from accelerate import PartialState  # heavy

    state = PartialState()  # the one train() started
    if state.is_main_process:
        print(
            f"trained {result.epochs_done} epochs; best val action error "
            f"{result.best_val_action_error:.3f}; checkpoints in {result.run_dir / 'checkpoints'}"
        )
    if state.use_distributed:
        state.destroy_process_group()
    return 0


def _new_run_config(args) -> PolicyConfig:
    """A preset with `--set`, or with `--init-from` the checkpoint's own config with `--set`."""
    if not args.init_from:
        return preset(args.preset or "paper").with_overrides(args.set or [])
    if args.preset:
        raise HannesError("--init-from takes the checkpoint's config: drop --preset (use --set)")
    from .policy.checkpoint import read_metadata  # torch

    meta = read_metadata(args.init_from)
    return PolicyConfig.from_dict(meta["config"]).with_overrides(args.set or [])


def _cmd_validate(args) -> int:
    require_extra("policy", "validate")
    report = validate(
        args.checkpoint, args.dataset, args.out, args.episodes, args.seed, args.device
    )
    print(
        f"normalized |action error| on {len(report['episodes'])} episodes "
        f"(executed steps h = 0..3; baseline = constant action):"
    )
    print(format_summary(report))
    if not report["dataset_matches_checkpoint"]:
        print("note: the dataset is not the one the checkpoint was trained on")
    print(f"figures, errors.csv and errors.json in {args.out}")
    return 0


def _cmd_bench(args) -> int:
    require_extra("policy", "bench")
    if args.threads < 1 or args.runs < 1 or args.train_steps < 0:
        raise HannesError("--threads and --runs must be >= 1, --train-steps >= 0")
    # with --json, stdout holds the JSON only and progress goes to stderr
    log = (lambda line: print(line, file=sys.stderr, flush=True)) if args.json else print
    report = run_bench(args.checkpoint, args.threads, args.runs, args.train_steps, log=log)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print()
        print(format_report(report))
    return 0


def _cmd_export(args) -> int:
    require_extra("policy", "export")
    if args.format not in EXPORT_FORMATS:
        raise HannesError(
            f"unknown export format {args.format!r}; formats: {', '.join(EXPORT_FORMATS)}"
        )
    from .policy import onnx_export  # torch, onnx

    onnx_export.require_onnx("hannes export")
    t0 = time.perf_counter()
    out = onnx_export.export_checkpoint(args.checkpoint, args.out, args.format)
    files = ", ".join((onnx_export.ENCODER_FILE, onnx_export.DENOISER_FILE, onnx_export.META_FILE))
    print(f"exported {args.checkpoint} to {out} ({files}) in {time.perf_counter() - t0:.1f} s")
    if not installed_version("onnxruntime"):
        print("onnxruntime is not installed: the export was not checked against PyTorch")
        return 0
    deviation = onnx_export.check_export(args.checkpoint, out)
    print(
        f"check: ONNX Runtime vs PyTorch on a random observation, same noise: max |difference| "
        f"{deviation:.1e} (normalized action units)"
    )
    return 0


def _cmd_eval(args) -> int:
    from .sim.objects import select_objects  # mujoco

    _, objects = select_objects(args.objects, args.objects_file)
    report = evaluate(
        args.policy,
        parse_scenarios(args.scenarios),
        objects,
        args.trials,
        args.out,
        workers=args.workers,
        seed=args.seed,
        latency=parse_latency(args.latency),
        videos=args.videos,
        record=not args.no_record,
        objects_file=args.objects_file,
        inference=args.inference,
        action_steps=args.action_steps,
    )
    print(Path(args.out, "results.md").read_text())
    return 0 if report["table"]["overall"]["trials"] else 2


def _cmd_demo(args) -> int:
    return run_demo(args.out, seed=args.seed, workers=args.workers, inference=args.inference)


def _cmd_reproduce(args) -> int:
    plan = replace(
        Plan(),
        overrides=tuple(args.set or ()),
        trials=args.trials,
        seen_trials=args.seen_trials or args.trials,
        baseline_trials=args.baseline_trials,
        demos_per_object=args.demos_per_object,
        perturb_wrist=args.perturb_wrist,
        perturb_hand=args.perturb_hand,
        object_hue_jitter=args.object_hue_jitter,
        height_swap=args.height_swap,
        turn_lead_s=args.turn_lead,
        late_turn=args.late_turn,
        hand_creep=args.hand_creep,
        turn_stall=args.turn_stall,
        random_shapes=args.random_shapes,
        shape_demos=args.shape_demos,
        printed_shapes=args.printed_shapes,
        plain_share=args.plain_share,
        tall_share=args.tall_share,
        open_containers=args.open_containers,
        random_bottles=args.random_bottles,
        training_objects_file=args.training_objects,
        training_object_demos=args.training_object_demos,
        workers=args.workers,
        visual_servo=not args.no_visual_servo,
        policy=not args.baselines_only,
        latency=parse_latency(args.latency),
        inference=args.inference,
        objects_file=args.objects_file,
    )
    if min(plan.trials, plan.seen_trials, plan.baseline_trials, plan.demos_per_object) < 1:
        raise HannesError("--trials, --baseline-trials and --demos-per-object must be at least 1")
    if min(plan.random_shapes, plan.open_containers, plan.random_bottles) < 0:
        raise HannesError(
            "--random-shapes, --open-containers and --random-bottles must be 0 or more"
        )
    if plan.shape_demos < 1:
        raise HannesError("--shape-demos must be at least 1")
    check_tall_share(plan.tall_share)
    check_plain_share(plan.plain_share, plan.printed_shapes, "--printed-shapes")
    if plan.training_object_demos < 1:
        raise HannesError("--training-object-demos must be at least 1")
    check_objects_files(plan)  # a bad file is refused now, not after an hour of collection
    run_pipeline(plan, args.out)
    print(f"wrote {write_results(args.out, args.docs, machine())}")
    return 0


def register_pipeline(commands: argparse._SubParsersAction) -> None:
    """`hannes demo` and `hannes reproduce`."""
    demo = commands.add_parser("demo", help="run the main pipeline on embedded defaults")
    demo.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--workers", type=int, default=2, help="simulation processes (default 2)")
    add_inference_arg(demo)
    demo.set_defaults(func=_cmd_demo)

    reproduce = commands.add_parser(
        "reproduce", help="the paper's experiments in simulation; writes docs/results.md"
    )
    reproduce.add_argument("--out", default="runs/reproduce", help="stage outputs (resumable)")
    reproduce.add_argument("--docs", default="docs/results.md", help="the results page")
    reproduce.add_argument("--set", action="append", metavar="KEY=VALUE", help="training config")
    reproduce.add_argument("--demos-per-object", type=int, default=10)
    add_perturb_args(reproduce)
    reproduce.add_argument(
        "--random-shapes",
        type=int,
        default=0,
        metavar="COUNT",
        help="random primitives whose expert demos join the training store (default 0: the "
        "paper's 15 objects only); evaluations stay on the paper's objects",
    )
    reproduce.add_argument(
        "--shape-demos", type=int, default=1, help="demos per random shape and scenario"
    )
    reproduce.add_argument(
        "--printed-shapes", action="store_true", help="the random shapes wrapped in random prints"
    )
    add_plain_share_arg(reproduce)
    add_tall_share_arg(reproduce)
    reproduce.add_argument(
        "--open-containers",
        type=int,
        default=0,
        metavar="COUNT",
        help="random open cups of many sizes joined to the random shapes (default 0)",
    )
    reproduce.add_argument(
        "--random-bottles",
        type=int,
        default=0,
        metavar="COUNT",
        help="random bottles (body, shoulder, neck and cap; most stand tall) joined to the "
        "random shapes (default 0)",
    )
    reproduce.add_argument(
        "--training-objects",
        default=None,
        metavar="FILE",
        help="more objects (the JSON of `hannes sim collect --objects-file`, e.g. "
        "docs/examples/ycb_extra_objects.json) whose expert demos join the training store; "
        "none may be one of the paper's 20 or of --objects-file",
    )
    reproduce.add_argument(
        "--training-object-demos",
        type=int,
        default=3,
        help="demos per training object and scenario (default 3)",
    )
    reproduce.add_argument("--trials", type=int, default=10, help="policy trials per cell")
    reproduce.add_argument(
        "--seen-trials", type=int, default=None, help="on the seen objects (default: --trials)"
    )
    reproduce.add_argument(
        "--baseline-trials", type=int, default=10, help="expert, naive and wrong-wrist trials"
    )
    reproduce.add_argument("--workers", type=int, default=2)
    reproduce.add_argument("--latency", default=None, help="none, measured or seconds")
    reproduce.add_argument("--no-visual-servo", action="store_true")
    reproduce.add_argument(
        "--objects-file",
        default=None,
        help="user objects (the JSON of `hannes sim collect`): the policy, expert and naive are "
        "also scored on all of them",
    )
    add_inference_arg(reproduce)
    reproduce.add_argument(
        "--baselines-only",
        action="store_true",
        help="collect and evaluate the expert and the baselines, without training the policy",
    )
    reproduce.set_defaults(func=_cmd_reproduce)


def register_training(commands: argparse._SubParsersAction) -> None:
    """Add `hannes train` and `hannes validate` to the CLI's subcommands."""
    _register_train(commands)
    _register_validate(commands)


def register_bench(commands: argparse._SubParsersAction) -> None:
    """Add `hannes bench` and `hannes export` to the CLI's subcommands."""
    _register_bench(commands)
    _register_export(commands)


def _register_train(commands) -> None:
    """Add `hannes train` to the CLI's subcommands."""
    p = commands.add_parser("train", help="train the Diffusion Policy on a dataset store")
    p.add_argument("--dataset", help="dataset store (default on --resume: the run's own)")
    p.add_argument("--out", help="run folder to create")
    p.add_argument("--preset", choices=sorted(PRESETS), help="configuration (default: paper)")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override one config value (JSON), e.g. --set epochs=10 --set ema=true",
    )
    p.add_argument("--resume", metavar="RUN_DIR", help="continue an interrupted run")
    p.add_argument(
        "--init-from",
        metavar="CHECKPOINT",
        help="fine-tune: start from this checkpoint's weights and config (--set still applies)",
    )
    p.add_argument("--device", default="auto", help="cpu, cuda, cuda:1 (default: auto)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or epoch lines")
    p.set_defaults(func=_cmd_train)


def _register_validate(commands) -> None:
    """Add `hannes validate` to the CLI's subcommands."""
    p = commands.add_parser("validate", help="offline validation of a policy checkpoint")
    p.add_argument("--checkpoint", required=True, help="checkpoint folder (run/checkpoints/best)")
    p.add_argument("--dataset", required=True, help="dataset store")
    p.add_argument("--out", required=True, help="folder for figures and tables")
    p.add_argument("--episodes", default="val", help="val (default), all, or indices 0,4,7")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    p.add_argument("--device", default="auto", help="cpu, cuda (default: auto)")
    p.set_defaults(func=_cmd_validate)


def _register_bench(commands) -> None:
    """Add `hannes bench` to the CLI's subcommands."""
    p = commands.add_parser("bench", help="inference latency of every path, training speed")
    p.add_argument("--checkpoint", help="policy checkpoint (default: random paper-size weights)")
    p.add_argument("--threads", type=int, default=2, help="CPU threads (default 2)")
    p.add_argument(
        "--runs",
        type=int,
        default=DEFAULT_RUNS,
        help=f"timed calls per path (default {DEFAULT_RUNS})",
    )
    p.add_argument("--train-steps", type=int, default=2, help="timed training steps (0: skip)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_cmd_bench)


def _register_export(commands) -> None:
    """Add `hannes export` to the CLI's subcommands."""
    p = commands.add_parser("export", help="export a policy checkpoint (ONNX) for deployment")
    p.add_argument("--checkpoint", required=True, help="checkpoint folder (run/checkpoints/best)")
    p.add_argument("--format", default="onnx", help="onnx (the default and only format)")
    p.add_argument("--out", required=True, help="folder to write the graphs and their JSON into")
    p.set_defaults(func=_cmd_export)


def register_eval(commands: argparse._SubParsersAction) -> None:
    """Add `hannes eval` to the CLI's subcommands."""
    ev = commands.add_parser("eval", help="closed-loop success in the simulation (Tables II-IV)")
    ev.add_argument(
        "--policy",
        required=True,
        help="a checkpoint, expert, replay, naive (no wrist motion), wrong-wrist (the opposite "
        "preset), random (uniform commands), or visual-servo[:SEGMENTER]",
    )
    ev.add_argument("--scenarios", default="table,shelf,handover")
    ev.add_argument(
        "--objects", default="seen", help="seen, unseen, all or ids (of --objects-file too)"
    )
    ev.add_argument(
        "--objects-file",
        help="JSON list of user objects (the format of `hannes sim collect --objects-file`)",
    )
    ev.add_argument("--trials", type=int, default=10, help="per object and scenario")
    ev.add_argument("--workers", type=int, default=1)
    ev.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ev.add_argument("--latency", default=None, help="none, measured, or seconds of inference")
    ev.add_argument("--videos", type=int, default=2, help="trials to film (palm + external)")
    ev.add_argument("--no-record", action="store_true", help="skip the trial store")
    add_inference_arg(ev)
    ev.add_argument(
        "--action-steps",
        type=int,
        default=None,
        help="a checkpoint's actions executed per chunk (default: its config's, the paper's 4)",
    )
    ev.add_argument("--out", required=True)
    ev.set_defaults(func=_cmd_eval)
