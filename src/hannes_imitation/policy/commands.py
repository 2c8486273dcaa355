"""The `hannes import-checkpoint` command: a checkpoint of the authors' training script into
this project's format."""

from __future__ import annotations

import argparse

from ..extras import require_extra
from .authors_checkpoint import import_authors_checkpoint


def _cmd_import_checkpoint(args) -> int:
    require_extra("policy", "import-checkpoint")
    report = import_authors_checkpoint(
        args.checkpoint,
        args.out,
        image_norm=args.image_norm,
        overrides=args.set,
        overwrite=args.overwrite,
    )
    print(report.line())
    return 0


def register(commands: argparse._SubParsersAction) -> None:
    """Add `hannes import-checkpoint` to the CLI's subcommands."""
    p = commands.add_parser(
        "import-checkpoint",
        help="convert a checkpoint of the authors' training script into this project's format",
    )
    p.add_argument("checkpoint", help="the authors' .pth (torch.save of their policy dict)")
    p.add_argument("--out", required=True, help="checkpoint folder to write")
    p.add_argument(
        "--image-norm",
        choices=("authors", "imagenet"),
        help="image normalization (default: what the checkpoint's normalizer says)",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override one config value, e.g. --set horizon=16 (for state-dict-only files)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.set_defaults(func=_cmd_import_checkpoint)
