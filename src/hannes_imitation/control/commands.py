"""The `hannes record` and `hannes deploy` commands, and the options they share with `hannes
eval`, `demo` and `reproduce` (`--latency`, `--inference`)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..device import CAMERA
from ..errors import HannesError
from ..tasks import STORED_SCENARIO, parse_objects, parse_scenarios
from .controller import ControllerOptions
from .hardware import hannes_device
from .interfaces import PolicyObservation
from .policies import INFERENCE_MODES, DiffusionPolicyRunner
from .session import raw_recorder, run_session
from .trial_store import TrialStore

HANDS = ("sim", "hannes")


def parse_latency(text: str | None) -> float | str | None:
    if text in (None, "none"):
        return None
    if text == "measured":
        return text
    try:
        value = float(text)
    except ValueError:
        raise HannesError(f"--latency takes none, measured or seconds, got {text!r}") from None
    if value < 0:
        raise HannesError("--latency must not be negative")
    return value


def _device(args, *, raw_frames: bool, keys_default: str, closes_hand=False, end_after=None):
    (scenario,) = parse_scenarios(args.scenario)
    if args.hand == "sim":
        from ..sim.backend import sim_device  # mujoco

        return sim_device(
            scenario,
            list(parse_objects(args.objects)),
            args.seed,
            args.keys or keys_default,
            raw_frames=raw_frames,
            closes_hand=closes_hand,
            end_after_success_s=end_after,
        )
    label = {"scenario": STORED_SCENARIO[scenario], "object": args.objects}
    camera = CAMERA.opencv_device_index if args.camera is None else args.camera
    return hannes_device(camera, label, module=args.hannes_module, raw_frames=raw_frames)


def _options(args, threaded: bool):
    return ControllerOptions(
        episode_s=args.episode_seconds, threaded=threaded, latency=parse_latency(args.latency)
    )


def _cmd_record(args) -> int:
    device = _device(args, raw_frames=True, keys_default="expert")
    start, end = raw_recorder(Path(args.out))
    report = run_session(device, None, args.episodes, _options(args, False), start, end)
    print(f"recorded {len(report.trials)} demos into {args.out}")
    return 0


def _cmd_deploy(args) -> int:
    runner = DiffusionPolicyRunner.from_checkpoint(
        args.checkpoint, seed=args.seed, inference=args.inference
    )
    print(f"inference path: {runner.inference}")
    device = _device(args, raw_frames=args.raw_frames, keys_default="enter", end_after=0.5)
    warm = warm_up(runner, device)
    print(f"warm-up: policy {warm['policy_ms']:.1f} ms, camera {warm['camera_ms']:.1f} ms per call")
    store = TrialStore(Path(args.out) / "trials.zarr", raw_frames=args.raw_frames)
    writers = {}

    def start(index, label):
        writers[index] = store.begin({**label, "checkpoint": str(args.checkpoint)})
        return writers[index].add_tick, writers[index].add_chunk

    def end(index, label, result):
        writers.pop(index).close(result.summary(), result.intervention_log)
        print(f"trial {index}: {json.dumps(result.summary())}")

    threaded = args.hand == "hannes"
    run_session(device, runner, args.trials, _options(args, threaded), start, end)
    print(f"trials recorded in {store.path}")
    return 0


def warm_up(runner, device, calls: int = 10) -> dict:
    """The authors' start-up: timed predictions on zero inputs, then timed camera reads."""
    to = runner.obs_steps
    zeros = PolicyObservation(
        np.zeros((to, *CAMERA.policy_shape), np.uint8),
        np.zeros((to, 2)),
        np.arange(to) * 0.05,
        ps_turn_deg=np.zeros(to),
    )
    begin = time.perf_counter()
    for _ in range(calls):
        runner.predict(zeros)
    policy_ms = (time.perf_counter() - begin) / calls * 1000
    runner.reset()
    begin = time.perf_counter()
    for _ in range(calls):
        device.camera.read()
    return {"policy_ms": policy_ms, "camera_ms": (time.perf_counter() - begin) / calls * 1000}


class _DeprecatedAlias(argparse.Action):
    """An old spelling of an option: still works, with a one-line warning on stderr."""

    def __call__(self, parser, namespace, values, option_string=None):
        new = "--" + self.dest.replace("_", "-")
        print(f"warning: {option_string} is deprecated, use {new}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def _add_hand_args(parser, default_objects: str) -> None:
    parser.add_argument(
        "--hand",
        choices=HANDS,
        default="sim",
        help="the prosthesis: sim (the simulated hand, default) or hannes (the real one)",
    )
    parser.add_argument(
        "--device",
        dest="hand",
        choices=HANDS,
        action=_DeprecatedAlias,
        help="deprecated alias of --hand (removed in the next release)",
    )
    parser.add_argument("--scenario", default="table", help="table, shelf or handover")
    parser.add_argument(
        "--objects",
        default=default_objects,
        help="sim: objects of the trials in turn (seen, unseen or ids); hannes: the object's name",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--keys",
        help="sim: 'expert' (the scripted expert at the keys), 'enter', or a JSON file of "
        "[time, key, pressed] events replayed each trial",
    )
    parser.add_argument("--camera", type=int, default=None, help="OpenCV index (hannes)")
    parser.add_argument("--hannes-module", default="pyHannesAPI", help="the device library")
    parser.add_argument("--episode-seconds", type=float, default=10.0)
    parser.add_argument("--latency", default=None, help="sim: none, measured, or seconds")


def add_inference_arg(parser) -> None:
    """`--inference`, shared by eval, deploy and demo."""
    parser.add_argument(
        "--inference",
        choices=INFERENCE_MODES,
        default=None,
        help="a checkpoint's inference path: fast (bf16 encoder), exact (fp32, eager's actions) "
        "or eager (default: fast where its accuracy check on the checkpoint passes, else exact)",
    )


def register(commands: argparse._SubParsersAction) -> None:
    """Add `hannes record` and `hannes deploy` to the CLI's subcommands."""
    record = commands.add_parser("record", help="record teleoperated demonstrations (raw)")
    _add_hand_args(record, "013_apple")
    record.add_argument("--out", required=True, help="folder of raw recordings")
    record.add_argument("--episodes", type=int, default=10)
    record.set_defaults(func=_cmd_record)

    deploy = commands.add_parser("deploy", help="run a policy on the hand, trials on Enter")
    deploy.add_argument("--checkpoint", required=True)
    _add_hand_args(deploy, "013_apple")
    deploy.add_argument("--trials", type=int, default=10)
    deploy.add_argument("--out", required=True, help="folder for the trial store")
    deploy.add_argument("--raw-frames", action="store_true", help="also store 640x480 frames")
    add_inference_arg(deploy)
    deploy.set_defaults(func=_cmd_deploy)
