"""The `hannes record`, `hannes deploy` and `hannes eval` commands."""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import HannesError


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
    from ..tasks import STORED_SCENARIO, parse_objects, parse_scenarios

    (scenario,) = parse_scenarios(args.scenario)
    if args.device == "sim":
        from ..sim.backend import sim_device

        return sim_device(
            scenario,
            list(parse_objects(args.objects)),
            args.seed,
            args.keys or keys_default,
            raw_frames=raw_frames,
            closes_hand=closes_hand,
            end_after_success_s=end_after,
        )
    from ..device import CAMERA
    from .hardware import hannes_device

    label = {"scenario": STORED_SCENARIO[scenario], "object": args.objects}
    camera = CAMERA.opencv_device_index if args.camera is None else args.camera
    return hannes_device(camera, label, module=args.hannes_module, raw_frames=raw_frames)


def _options(args, threaded: bool):
    from .controller import ControllerOptions

    return ControllerOptions(
        episode_s=args.episode_seconds, threaded=threaded, latency=parse_latency(args.latency)
    )


def _cmd_record(args) -> int:
    from .session import raw_recorder, run_session

    device = _device(args, raw_frames=True, keys_default="expert")
    start, end = raw_recorder(Path(args.out))
    report = run_session(device, None, args.episodes, _options(args, False), start, end)
    print(f"recorded {len(report.trials)} demos into {args.out}")
    return 0


def _cmd_deploy(args) -> int:
    from .policies import DiffusionPolicyRunner
    from .session import run_session
    from .trial_store import TrialStore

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

    threaded = args.device == "hannes"
    run_session(device, runner, args.trials, _options(args, threaded), start, end)
    print(f"trials recorded in {store.path}")
    return 0


def warm_up(runner, device, calls: int = 10) -> dict:
    """The authors' start-up: timed predictions on zero inputs, then timed camera reads."""
    import time

    import numpy as np

    from ..device import CAMERA
    from .interfaces import PolicyObservation

    to = runner.obs_steps
    zeros = PolicyObservation(
        np.zeros((to, *CAMERA.policy_shape), np.uint8), np.zeros((to, 2)), np.arange(to) * 0.05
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


def _cmd_eval(args) -> int:
    from ..evaluate import evaluate
    from ..sim.objects import select_objects
    from ..tasks import parse_scenarios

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
    )
    print(Path(args.out, "results.md").read_text())
    return 0 if report["table"]["overall"]["trials"] else 2


def _add_device_args(parser, default_objects: str) -> None:
    parser.add_argument("--device", choices=("sim", "hannes"), default="sim")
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
    from .policies import INFERENCE_MODES

    parser.add_argument(
        "--inference",
        choices=INFERENCE_MODES,
        default=None,
        help="a checkpoint's inference path: fast (bf16 encoder), exact (fp32, eager's actions) "
        "or eager (default: fast where its accuracy check on the checkpoint passes, else exact)",
    )


def register(commands) -> None:
    from ..evaluate import DEFAULT_SEED

    record = commands.add_parser("record", help="record teleoperated demonstrations (raw)")
    _add_device_args(record, "013_apple")
    record.add_argument("--out", required=True, help="folder of raw recordings")
    record.add_argument("--episodes", type=int, default=10)
    record.set_defaults(func=_cmd_record)

    deploy = commands.add_parser("deploy", help="run a policy on the hand, trials on Enter")
    deploy.add_argument("--checkpoint", required=True)
    _add_device_args(deploy, "013_apple")
    deploy.add_argument("--trials", type=int, default=10)
    deploy.add_argument("--out", required=True, help="folder for the trial store")
    deploy.add_argument("--raw-frames", action="store_true", help="also store 640x480 frames")
    add_inference_arg(deploy)
    deploy.set_defaults(func=_cmd_deploy)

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
    ev.add_argument("--out", required=True)
    ev.set_defaults(func=_cmd_eval)
