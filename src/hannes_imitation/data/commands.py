"""The `hannes dataset` commands: inspect, validate, merge, concatenate, draw, synthesize,
report, export and import dataset stores."""

from __future__ import annotations

import argparse
import json

from tqdm import tqdm

from ..errors import HannesError
from ..tasks import SCENARIOS, SEEN_OBJECTS, STORED_SCENARIO
from .concat import concat_stores
from .info import format_info, store_info
from .lerobot import CODECS, DEFAULT_CODEC
from .lerobot_export import export_lerobot
from .merge import DEFAULT_TOLERANCE_PERIODS, DEFAULT_TOLERANCE_S, merge
from .report import FRAMES_PER_STRIP, build_report
from .store import DatasetStore

EXIT_BAD_INPUT = 2


def _cmd_info(args) -> int:
    info = store_info(args.store)
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0 if info["valid"] else EXIT_BAD_INPUT


def _cmd_validate(args) -> int:
    store = DatasetStore(args.store)
    print(f"{args.store}: valid ({store.n_episodes} episodes, {store.n_steps} steps)")
    for note in store.check.notes:
        print(f"note: {note}")
    return 0


def _cmd_merge(args) -> int:
    report = merge(
        args.raw,
        args.out,
        tolerance_s=args.tolerance,
        overwrite=args.overwrite,
        on_demo=lambda demo: tqdm.write(demo.line()),
        progress=not args.quiet,
    )
    print(report.summary())
    return 0


def _cmd_preview(args) -> int:
    from .preview import pick_episodes, plot_preview  # matplotlib

    store = DatasetStore(args.store)
    if store.n_episodes == 0:
        raise HannesError(f"{args.store} holds no episodes to preview")
    episodes = args.episode or pick_episodes(store, args.count)
    for e in episodes:
        if not 0 <= e < store.n_episodes:
            raise HannesError(f"episode {e} out of range (store has {store.n_episodes})")
    print(plot_preview(store, args.out, episodes))
    return 0


def _cmd_synth(args) -> int:
    from .synthetic import write_synthetic_demos  # cv2

    paths = write_synthetic_demos(
        args.out, SCENARIOS, SEEN_OBJECTS[: args.objects], args.demos_per_pair, seed=args.seed
    )
    print(f"wrote {len(paths)} synthetic raw recordings to {args.out}")
    return 0


def _cmd_report(args) -> int:
    report = build_report(
        args.store,
        args.out,
        max_episodes=args.episodes,
        frames=args.frames,
        progress=not args.quiet,
    )
    print(report.line())
    return 0


def _cmd_export(args) -> int:
    summary = export_lerobot(
        args.store,
        args.out_dir,
        codec=args.codec,
        overwrite=args.overwrite,
        progress=not args.quiet,
    )
    print(summary.line())
    return 0


def _cmd_concat(args) -> int:
    n = concat_stores(args.stores, args.out, overwrite=args.overwrite, progress=not args.quiet)
    print(f"{n} episodes from {len(args.stores)} stores -> {args.out}")
    return 0


def _cmd_import(args) -> int:
    from .lerobot_import import import_lerobot  # cv2

    summary = import_lerobot(
        args.dir,
        args.out,
        scenario=args.scenario,
        overwrite=args.overwrite,
        progress=not args.quiet,
    )
    print(summary.line())
    return 0


def register(commands: argparse._SubParsersAction) -> None:
    """Add `hannes dataset ...` to the CLI's subcommands."""
    dataset = commands.add_parser("dataset", help="inspect, validate and build dataset stores")
    sub = dataset.add_subparsers(dest="dataset_command", required=True)

    info = sub.add_parser("info", help="what a store holds and what is wrong with it")
    info.add_argument("store")
    info.add_argument("--json", action="store_true", help="machine-readable output")
    info.set_defaults(func=_cmd_info)

    validate = sub.add_parser(
        "validate", help="exit 0 if the store is valid, 2 with reasons if not"
    )
    validate.add_argument("store")
    validate.set_defaults(func=_cmd_validate)

    p = sub.add_parser("merge", help="merge raw recordings into a dataset store")
    p.add_argument("raw", nargs="+", help="raw demo stores or folders of them")
    p.add_argument("--out", required=True, help="dataset store to create")
    p.add_argument(
        "--tolerance",
        type=float,
        default=DEFAULT_TOLERANCE_S,
        metavar="SECONDS",
        help="largest camera-to-hand time gap kept (default: "
        f"{DEFAULT_TOLERANCE_PERIODS:g} control periods = {DEFAULT_TOLERANCE_S:g} s)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_merge)

    preview = sub.add_parser("preview", help="draw frames and action traces of a few episodes")
    preview.add_argument("store")
    preview.add_argument("--out", required=True, help="PNG file to write")
    preview.add_argument("--count", type=int, default=3, help="episodes to show (default 3)")
    preview.add_argument("--episode", type=int, action="append", help="show this episode")
    preview.set_defaults(func=_cmd_preview)

    synth = sub.add_parser("synth", help="write synthetic raw recordings (test and demo data)")
    synth.add_argument("--out", required=True, help="folder to write the recordings into")
    synth.add_argument("--objects", type=int, default=3, help="first N seen objects (default 3)")
    synth.add_argument(
        "--demos-per-pair", type=int, default=2, help="recordings per scenario x object (default 2)"
    )
    synth.add_argument("--seed", type=int, default=0)
    synth.set_defaults(func=_cmd_synth)

    _register_lerobot(sub)
    _register_report(sub)

    p = sub.add_parser("concat", help="one store from several, episodes and labels in order")
    p.add_argument("stores", nargs="+", help="the stores to join, in order")
    p.add_argument("--out", required=True, help="dataset store to create")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_concat)


def _register_lerobot(sub) -> None:
    """`hannes dataset export-lerobot` and `import-lerobot`."""
    p = sub.add_parser("export-lerobot", help="write a store as a LeRobot v3.0 dataset")
    p.add_argument("store")
    p.add_argument("out_dir", help="dataset folder to create")
    p.add_argument(
        "--codec",
        choices=sorted(CODECS),
        default=DEFAULT_CODEC,
        help="palm video codec: h264 (default) or av1, both lossy; lossless gives back every "
        "pixel (RGB H.264 at qp 0)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT_DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("import-lerobot", help="build a store from a LeRobot v3.0 dataset")
    p.add_argument("dir", help="LeRobot dataset folder (meta/info.json, data/, videos/)")
    p.add_argument("--out", required=True, help="dataset store to create")
    p.add_argument(
        "--scenario",
        choices=sorted(STORED_SCENARIO),
        help="scenario of episodes whose task names none",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_import)


def _register_report(sub) -> None:
    """`hannes dataset report`."""
    p = sub.add_parser("report", help="an offline HTML page: counts, lengths, traces, flags")
    p.add_argument("store")
    p.add_argument("--out", required=True, help="folder for index.html and report.json")
    p.add_argument(
        "--episodes",
        type=int,
        metavar="N",
        help="draw cards for the first N episodes only (flags always cover all)",
    )
    p.add_argument(
        "--frames",
        type=int,
        default=FRAMES_PER_STRIP,
        help=f"palm frames per episode strip (default {FRAMES_PER_STRIP})",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_report)
