"""The `hannes sim` commands: collect demonstrations, render a trial, make random objects."""

from __future__ import annotations

import argparse
import json

from ..errors import HannesError
from ..tasks import parse_scenarios


def _cmd_collect(args) -> int:
    from .collect import collect  # mujoco
    from .objects import select_objects

    _, objects = select_objects(args.objects, args.objects_file)
    summary = collect(
        parse_scenarios(args.scenarios),
        objects,
        args.episodes_per_object,
        args.out,
        workers=args.workers,
        seed=args.seed,
        raw_dir=args.raw,
        keep_failures=args.keep_failures,
        overwrite=args.overwrite,
        objects_file=args.objects_file,
        perturb_wrist=args.perturb_wrist,
        perturb_hand=args.perturb_hand,
        object_hue_jitter=args.object_hue_jitter,
        height_swap=args.height_swap,
        turn_lead_s=args.turn_lead,
        late_turn=args.late_turn,
        hand_creep=args.hand_creep,
        turn_stall=args.turn_stall,
    )
    for name in summary["failed"]:
        print(f"expert failed: {name}")
    for line in summary["sim_invalid"]:
        print(f"sim_invalid: {line}")
    print(f"kept {summary['kept']} of {summary['trials']} demos -> {args.out}")
    if args.summary_json:
        print(json.dumps(summary))
    return 0


def _cmd_render(args) -> int:
    from .objects import select_objects  # mujoco
    from .render import render_trial

    (scenario,) = parse_scenarios(args.scenario)
    extra, selected = select_objects(args.object, args.objects_file)
    if len(selected) != 1:
        raise HannesError(f"--object names one object, got {args.object!r}")
    (object_name,) = selected
    print(render_trial(scenario, object_name, args.seed, args.out, extra))
    return 0


def _cmd_random_objects(args) -> int:
    from .objects import load_objects_file  # mujoco
    from .random_objects import write_random_objects

    counts = (args.count, args.containers, args.bottles)
    if min(counts) < 0 or sum(counts) < 1:
        raise HannesError(
            "--count, --containers and --bottles must be 0 or more and draw at least one "
            f"object, got {', '.join(map(str, counts))}"
        )
    check_tall_share(args.tall_share)
    check_plain_share(args.plain_share, args.printed, "--printed")
    out = write_random_objects(
        args.count,
        args.seed,
        args.out,
        printed=args.printed,
        plain_share=args.plain_share,
        tall_share=args.tall_share,
        containers=args.containers,
        bottles=args.bottles,
    )
    names = ",".join(load_objects_file(out))  # checks every object as collect will load it
    print(f"{sum(counts)} random objects -> {out}")
    print(f"collect them: hannes sim collect --objects-file {out} --objects {names} --out STORE")
    return 0


def add_tall_share_arg(parser: argparse.ArgumentParser) -> None:
    """The share of random shapes that stand tall, for every command that draws them."""
    parser.add_argument(
        "--tall-share",
        type=float,
        default=None,
        metavar="SHARE",
        help="share (0-1) of the random shapes tall enough to be taken from the side "
        "(default: the primitives' own mix, about a third)",
    )


def check_tall_share(share: float | None) -> None:
    if share is not None and not 0.0 <= share <= 1.0:
        raise HannesError(f"--tall-share must be between 0 and 1, got {share}")


def add_plain_share_arg(parser: argparse.ArgumentParser) -> None:
    """The share of printed random objects left in a plain colour, where they are drawn."""
    parser.add_argument(
        "--plain-share",
        type=float,
        default=0.0,
        metavar="SHARE",
        help="share (0-1) of the printed random objects left in their plain colour, as most "
        "household plastics are (default 0)",
    )


def check_plain_share(share: float, printed: bool, printed_flag: str) -> None:
    if not 0.0 <= share <= 1.0:
        raise HannesError(f"--plain-share must be between 0 and 1, got {share}")
    if share and not printed:
        raise HannesError(f"--plain-share leaves printed objects plain: it needs {printed_flag}")


def add_perturb_args(parser: argparse.ArgumentParser) -> None:
    """How the demonstrations are varied (recovery shares, object colours and heights), for every
    command that collects."""
    parser.add_argument(
        "--perturb-wrist",
        type=float,
        default=0.0,
        metavar="SHARE",
        help="share of demos (0..1) whose wrist is disturbed once while the expert's "
        "correction is recorded (DART-style recovery data; default 0)",
    )
    parser.add_argument(
        "--perturb-hand",
        type=float,
        default=0.0,
        metavar="SHARE",
        help="share of demos (0..1) whose hand stays open 0.2-1 s after the expert closes it, "
        "the expert's closing recorded (default 0)",
    )
    parser.add_argument(
        "--object-hue-jitter",
        type=float,
        default=0.0,
        metavar="TURNS",
        help="turn each demo's object colours by a random share of the hue circle, up to TURNS "
        "(0..0.5; 0.5: any hue) either way, so that colour does not tell the grasp (default 0)",
    )
    parser.add_argument(
        "--height-swap",
        type=float,
        default=0.0,
        metavar="SHARE",
        help="share of the demos (0..1) of flat-bottomed objects whose object is stretched or "
        "squashed across the side-grasp height, so that height, not the object, tells the grasp "
        "(default 0)",
    )
    parser.add_argument(
        "--turn-lead",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="the expert looks before turning: P/S waits until about SECONDS (0..5, +-15 %% per "
        "demo) before the user's arrival, where the palm camera shows which way (default 0: "
        "it turns after its reaction time)",
    )
    parser.add_argument(
        "--late-turn",
        type=float,
        default=0.0,
        metavar="SHARE",
        help="share of the demos (0..1) with P/S driven off its plan just before the user's "
        "arrival; the expert then closes only once the wrist is back on plan (default 0)",
    )
    parser.add_argument(
        "--hand-creep",
        type=float,
        default=0.0,
        metavar="SHARE",
        help="share of the demos (0..1) whose hand is pushed 5-15 units closed for a moment of "
        "the approach, the expert's open hand recorded (default 0)",
    )
    parser.add_argument(
        "--turn-stall",
        type=float,
        default=0.0,
        metavar="SHARE",
        help="share of the demos (0..1) whose P/S is held still for 0.2-0.6 s just after the "
        "expert starts its turn, the expert's command to turn on recorded (default 0)",
    )


def register(commands: argparse._SubParsersAction) -> None:
    sim = commands.add_parser("sim", help="the MuJoCo simulation of the prosthesis")
    sub = sim.add_subparsers(dest="sim_command", required=True)

    collect = sub.add_parser("collect", help="expert demonstrations into a dataset store")
    collect.add_argument(
        "--scenarios",
        default="table,shelf,handover",
        help="comma list of table, shelf, handover, or all",
    )
    collect.add_argument(
        "--objects", default="train", help="seen (= train), unseen, all, or a comma list of YCB ids"
    )
    collect.add_argument("--episodes-per-object", type=int, default=10)
    collect.add_argument("--out", required=True, help="dataset store to create")
    collect.add_argument("--workers", type=int, default=1, help="parallel simulation processes")
    collect.add_argument("--seed", type=int, default=0)
    collect.add_argument(
        "--raw",
        default=None,
        metavar="DIR",
        help="also write raw recordings (authors' layout) into DIR",
    )
    collect.add_argument(
        "--keep-failures",
        action="store_true",
        help="also store demos in which the expert failed (label success=false)",
    )
    add_perturb_args(collect)
    collect.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    collect.add_argument("--summary-json", action="store_true", help="print a JSON summary")
    collect.add_argument(
        "--objects-file",
        default=None,
        metavar="JSON",
        help="your own objects (see README); --objects may name them",
    )
    collect.set_defaults(func=_cmd_collect)

    render = sub.add_parser("render", help="palm and external views of an expert trial")
    render.add_argument("--scenario", required=True)
    render.add_argument("--object", required=True)
    render.add_argument("--seed", type=int, default=0)
    render.add_argument("--out", required=True, help="FILE.png (4 moments) or FILE.mp4")
    render.add_argument(
        "--objects-file",
        default=None,
        metavar="JSON",
        help="your own objects; --object may name one of them",
    )
    render.set_defaults(func=_cmd_render)

    shapes = sub.add_parser(
        "random-objects", help="random graspable shapes as an objects file, to train on"
    )
    shapes.add_argument("--count", type=int, default=30)
    shapes.add_argument("--seed", type=int, default=0)
    shapes.add_argument("--out", required=True, help="the objects file (JSON) to write")
    shapes.add_argument(
        "--printed", action="store_true", help="wrap each shape in a random print (label, text)"
    )
    add_plain_share_arg(shapes)
    add_tall_share_arg(shapes)
    shapes.add_argument(
        "--containers",
        type=int,
        default=0,
        metavar="COUNT",
        help="open cups of many sizes added after the shapes (default 0)",
    )
    shapes.add_argument(
        "--bottles",
        type=int,
        default=0,
        metavar="COUNT",
        help="bottles (body, shoulder, neck and cap) added after the cups (default 0)",
    )
    shapes.set_defaults(func=_cmd_random_objects)
