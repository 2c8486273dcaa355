"""The `hannes baseline` commands: train the visual servo's segmenter, check the servo in the
simulation (with the segmenter or with the true masks)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _cmd_train_segmenter(args) -> int:
    from ..train import require_policy_extra
    from .segmentation import PREVIEW_FILE, train_segmenter

    require_policy_extra("baseline train-segmenter")
    result = train_segmenter(
        args.out,
        frames=args.frames,
        epochs=args.epochs,
        seed=args.seed,
        batch_size=args.batch_size,
        device=args.device,
        threads=args.threads,
        progress=not args.quiet,
    )
    metrics = "  ".join(f"{k} {v:.3f}" for k, v in result.metrics.items())
    print(f"segmenter in {result.path} ({metrics}); preview {result.path / PREVIEW_FILE}")
    return 0


def summarize(results: list[dict]) -> dict[str, dict[str, float]]:
    """Per scenario (and overall): the share of trials that tracked, got the wrist right,
    succeeded the paper's way, and also lifted."""
    keys = ("tracking_ok", "wrist_ok", "success", "success_and_lift")
    groups: dict[str, list[dict]] = {}
    for r in results:
        groups.setdefault(r["scenario"], []).append(r)
    groups["all"] = results
    return {
        name: {"trials": len(rows), **{k: sum(r[k] for r in rows) / len(rows) for k in keys}}
        for name, rows in groups.items()
        if rows
    }


def _cmd_check(args) -> int:
    from tqdm import tqdm

    from ..errors import HannesError
    from ..sim.collect import episode_seed
    from ..tasks import parse_objects, parse_scenarios
    from .segmentation import load_segmenter
    from .visual_servo import run_sim_trial

    if not args.ground_truth and not args.segmenter:
        raise HannesError("give --segmenter DIR, or --ground-truth to servo on the true masks")
    segmenter = None if args.ground_truth else load_segmenter(args.segmenter)
    trials = [
        (scenario, name, k, episode_seed(args.seed, scenario, name, k))
        for scenario in parse_scenarios(args.scenarios)
        for name in parse_objects(args.objects)
        for k in range(args.trials)
    ]
    results = []
    for scenario, name, k, seed in tqdm(trials, disable=args.quiet, unit="trial"):
        result = run_sim_trial(scenario, name, seed, segmenter, ground_truth=args.ground_truth)
        results.append({**result, "index": k})
        tqdm.write(
            f"{scenario:8s} {name:20s} trial {k:2d}: tracked {result['tracking_ok']!s:5s} "
            f"wrist {result['wrist_ok']!s:5s} ({result['decision']} vs {result['planned']}, "
            f"palm {result['normal_error_deg']:.0f} deg off) lifted {result['lifted']}"
        )
    summary = summarize(results)
    print(f"{'':10s} trials tracking  wrist  success  +lift")
    for name, row in summary.items():
        print(
            f"{name:10s} {row['trials']:6d} {row['tracking_ok']:8.0%} {row['wrist_ok']:6.0%} "
            f"{row['success']:8.0%} {row['success_and_lift']:6.0%}"
        )
    if args.out:
        Path(args.out).write_text(json.dumps({"summary": summary, "trials": results}, indent=2))
        print(f"wrote {args.out}")
    return 0


def register(commands: argparse._SubParsersAction) -> None:
    """Add `hannes baseline` to the CLI's subcommands."""
    baseline = commands.add_parser("baseline", help="the visual-servo baseline (Table IV)")
    sub = baseline.add_subparsers(dest="baseline_command", required=True)

    train = sub.add_parser(
        "train-segmenter",
        help="train the servo's segmenter on simulated table scenes of the 5 unseen objects",
    )
    train.add_argument("--out", required=True, help="checkpoint folder to write")
    train.add_argument(
        "--frames", type=int, default=2000, help="palm frames to render (default 2000)"
    )
    train.add_argument("--epochs", type=int, default=12, help="training epochs (default 12)")
    train.add_argument("--batch-size", type=int, default=32)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--device", default="cpu", help="cpu, cuda (default: cpu)")
    train.add_argument(
        "--threads", type=int, default=None, help="torch CPU threads (default: torch's)"
    )
    train.add_argument("--quiet", action="store_true", help="no progress bar or epoch lines")
    train.set_defaults(func=_cmd_train_segmenter)

    check = sub.add_parser(
        "check",
        help="run the baseline in simulated trials, as hannes eval does, and score it the "
        "paper's way (tracking, final wrist configuration) with and without the lift",
    )
    source = check.add_mutually_exclusive_group()
    source.add_argument("--segmenter", help="segmenter checkpoint folder")
    source.add_argument(
        "--ground-truth", action="store_true", help="servo on the simulation's true masks"
    )
    check.add_argument("--scenarios", default="all", help="comma list or all (default)")
    check.add_argument("--objects", default="unseen", help="unseen (default), or YCB ids")
    check.add_argument("--trials", type=int, default=2, help="seeds per scenario x object")
    check.add_argument(
        "--seed",
        type=int,
        default=1000,
        help="base seed; trial k of a scenario x object is the scene `hannes eval` draws for "
        "it (default 1000, eval's)",
    )
    check.add_argument("--out", help="JSON file for the per-trial results and the summary")
    check.add_argument("--quiet", action="store_true", help="no progress bar")
    check.set_defaults(func=_cmd_check)
