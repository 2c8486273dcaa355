"""The `hannes` command. Thin: it parses, calls the library and prints.

Bad input (a `HannesError`) is reported as one `error:` line, or one line per problem, with
exit code 2; Ctrl-C exits with 130.
"""

from __future__ import annotations

import argparse
import json
import sys

from tqdm import tqdm

from . import __version__
from .errors import HannesError, InvalidStoreError
from .tasks import SCENARIOS, SEEN_OBJECTS

EXIT_BAD_INPUT = 2


def _cmd_info(args) -> int:
    from .data.info import format_info, store_info

    info = store_info(args.store)
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0 if info["valid"] else EXIT_BAD_INPUT


def _cmd_validate(args) -> int:
    from .data.store import DatasetStore

    store = DatasetStore(args.store)
    print(f"{args.store}: valid ({store.n_episodes} episodes, {store.n_steps} steps)")
    for note in store.check.notes:
        print(f"note: {note}")
    return 0


def _cmd_merge(args) -> int:
    from .data.merge import merge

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
    from .data.preview import pick_episodes, plot_preview
    from .data.store import DatasetStore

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
    from .data.synthetic import write_synthetic_demos

    paths = write_synthetic_demos(
        args.out, SCENARIOS, SEEN_OBJECTS[: args.objects], args.demos_per_pair, seed=args.seed
    )
    print(f"wrote {len(paths)} synthetic raw recordings to {args.out}")
    return 0


def _cmd_demo(args) -> int:
    from .pipeline import run_demo

    return run_demo(args.out, seed=args.seed, workers=args.workers, inference=args.inference)


def _cmd_reproduce(args) -> int:
    from dataclasses import replace

    from .control.commands import parse_latency
    from .pipeline import Plan, machine, run_pipeline
    from .results_doc import write_results

    plan = replace(
        Plan(),
        overrides=tuple(args.set or ()),
        trials=args.trials,
        seen_trials=args.seen_trials or args.trials,
        baseline_trials=args.baseline_trials,
        demos_per_object=args.demos_per_object,
        workers=args.workers,
        visual_servo=not args.no_visual_servo,
        policy=not args.baselines_only,
        latency=parse_latency(args.latency),
        inference=args.inference,
    )
    if min(plan.trials, plan.seen_trials, plan.baseline_trials, plan.demos_per_object) < 1:
        raise HannesError("--trials, --baseline-trials and --demos-per-object must be at least 1")
    run_pipeline(plan, args.out)
    print(f"wrote {write_results(args.out, args.docs, machine())}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hannes", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"hannes-imitation {__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    _register_pipeline(commands)
    _register_dataset(commands)

    from . import train, validate
    from .control import commands as control_commands
    from .policy import authors_checkpoint
    from .sim import commands as sim_commands

    authors_checkpoint.register(commands)
    train.register(commands)
    validate.register(commands)
    sim_commands.register(commands)
    __import__(f"{__package__}.bench", fromlist=["register"]).register(commands)
    __import__(f"{__package__}.bench", fromlist=["register"]).register_export(commands)
    __import__(f"{__package__}.baselines.commands", fromlist=["register"]).register(commands)
    control_commands.register(commands)
    return parser


def _register_pipeline(commands) -> None:
    """`hannes demo` and `hannes reproduce`."""
    from .control.commands import add_inference_arg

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
    add_inference_arg(reproduce)
    reproduce.add_argument(
        "--baselines-only",
        action="store_true",
        help="collect and evaluate the expert and the baselines, without training the policy",
    )
    reproduce.set_defaults(func=_cmd_reproduce)


def _register_dataset(commands) -> None:
    """`hannes dataset ...`: inspect, validate, merge, draw, synthesize, export and import."""
    from .data.merge import DEFAULT_TOLERANCE_PERIODS, DEFAULT_TOLERANCE_S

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

    merge = sub.add_parser("merge", help="merge raw recordings into a dataset store")
    merge.add_argument("raw", nargs="+", help="raw demo stores or folders of them")
    merge.add_argument("--out", required=True, help="dataset store to create")
    merge.add_argument(
        "--tolerance",
        type=float,
        default=DEFAULT_TOLERANCE_S,
        metavar="SECONDS",
        help="largest camera-to-hand time gap kept (default: "
        f"{DEFAULT_TOLERANCE_PERIODS:g} control periods = {DEFAULT_TOLERANCE_S:g} s)",
    )
    merge.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    merge.add_argument("--quiet", action="store_true", help="no progress bar")
    merge.set_defaults(func=_cmd_merge)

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

    from .data import lerobot, report

    lerobot.register(sub)
    report.register(sub)


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except InvalidStoreError as exc:
        print(f"error: {exc.path} is not a valid dataset store:", file=sys.stderr)
        for problem in exc.problems:
            print(f"  - {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except HannesError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
