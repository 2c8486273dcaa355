"""The `hannes baseline` commands: train the visual servo's segmenter, check the servo in the
simulation (with the segmenter or with the true masks)."""

from __future__ import annotations

import argparse

from ..extras import require_extra
from .segmentation import PREVIEW_FILE, train_segmenter


def _cmd_train_segmenter(args) -> int:
    require_extra("policy", "baseline train-segmenter")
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
