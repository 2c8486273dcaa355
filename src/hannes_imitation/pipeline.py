"""The paper's experiments end to end: `hannes demo` (small, ~20 min on 2 cores) and
`hannes reproduce` (the full design, which writes docs/results.md).

Both run the same stages: simulated demonstrations -> training -> offline validation (Fig. 3) ->
closed-loop evaluation (Tables II-IV) beside the expert and the baselines that do nothing clever
with the wrist: naive (no wrist motion) and wrong-wrist (the opposite grasp preset).
`reproduce` keeps each stage's output in its folder and skips a stage whose output exists, so an
interrupted run continues where it stopped; the stage timings are recorded with the machine.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .baselines.segmentation import train_segmenter
from .control.controller import ControllerOptions
from .control.session import raw_recorder, run_session
from .data.concat import concat_stores
from .data.merge import merge
from .data.store import DatasetStore
from .errors import HannesError
from .evaluate import evaluate, format_rate
from .policy.config import preset
from .provenance import machine_label
from .tasks import SCENARIOS, SEEN_OBJECTS, UNSEEN_OBJECTS
from .train import BEST, resumable, train
from .validate import format_summary, validate


@dataclass(frozen=True)
class Plan:
    """What to run; the defaults are `hannes reproduce`'s (the paper's design)."""

    objects: tuple[str, ...] = SEEN_OBJECTS
    unseen: tuple[str, ...] = UNSEEN_OBJECTS
    scenarios: tuple[str, ...] = SCENARIOS
    demos_per_object: int = 10
    # shares of the demos collected as recovery demonstrations (`sim/perturbation.py`)
    perturb_wrist: float = 0.0
    perturb_hand: float = 0.0
    # demos' object colours turned by up to this share of the hue circle (0: their own colours)
    object_hue_jitter: float = 0.0
    # share of the flat-bottomed objects' demos given the other grasp's height (`height_swap.py`)
    height_swap: float = 0.0
    # the expert turns P/S only about this long before the user's arrival (0: at its reaction)
    turn_lead_s: float = 0.0
    # share of the demos whose P/S is disturbed just before the arrival, the expert closing only
    # once it is back on plan (`sim/perturbation.LateWristTurn`)
    late_turn: float = 0.0
    # share of the demos whose hand is pushed partly closed during the approach, the expert
    # keeping it open (`sim/perturbation.HandCreep`)
    hand_creep: float = 0.0
    # share of the demos whose P/S is held still just after the expert starts its turn, the
    # expert turning on (`sim/perturbation.TurnStall`)
    turn_stall: float = 0.0
    # random primitives (`sim/random_objects.py`) whose expert demos join the training store,
    # `shape_demos` per shape and scenario: more shapes than the paper's 15 to learn closing from
    random_shapes: int = 0
    shape_demos: int = 1
    printed_shapes: bool = False  # wrapped in random prints, as the YCB objects are
    plain_share: float = 0.0  # ... but this share of them left plain, as the user objects are
    tall_share: float | None = None  # of the shapes taken from the side (None: their own mix)
    open_containers: int = 0  # random open cups of many sizes, joined with the shapes
    random_bottles: int = 0  # random bottles (neck and cap; most stand tall), with the shapes
    # more objects (an objects file: e.g. docs/examples/ycb_extra_objects.json, further YCB
    # scans) whose expert demos join the training store, `training_object_demos` per object and
    # scenario; none of the paper's 20 or of `objects_file`
    training_objects_file: str | None = None
    training_object_demos: int = 3
    preset: str = "cpu-small"
    overrides: tuple[str, ...] = ()  # `--set` assignments for the training config
    trials: int = 10  # closed-loop trials per object and scenario for the policies (unseen)
    seen_trials: int = 10  # ... on the seen objects
    baseline_trials: int = 10  # ... for the expert and the naive baseline
    visual_servo: bool = True
    policy: bool = True  # train and evaluate the policy; off: regenerate the baselines alone
    seed: int = 0
    workers: int = 2
    latency: float | str | None = None
    inference: str | None = None  # the policy's path (None: fast where its check passes)
    # user objects nobody trained on (a `hannes sim collect --objects-file` JSON): the policy,
    # the expert and naive are also scored on all of them, `trials` per cell
    objects_file: str | None = None


DEMO_PLAN = Plan(
    objects=("004_sugar_box", "013_apple", "017_orange", "061_foam_brick"),
    unseen=(),
    demos_per_object=8,
    perturb_wrist=1.0,
    overrides=("epochs=4", "obs_stride=4", "batch_size=16"),
    trials=3,
    seen_trials=3,
    baseline_trials=3,
    visual_servo=False,
)


@dataclass
class Stages:
    """Runs named stages once each, timing them into `timings.json`."""

    out: Path
    timings: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        path = self.out / "timings.json"
        if path.exists():
            self.timings = json.loads(path.read_text())

    def run(self, name: str, done: Path, work: Callable[[], object]) -> None:
        if done.exists():
            print(f"[{name}] already done: {done}")
            return
        print(f"[{name}] ...")
        start = time.perf_counter()
        work()
        path = self.out / "timings.json"
        if path.exists():  # another process may have run stages of this folder meanwhile
            self.timings = {**json.loads(path.read_text()), **self.timings}
        self.timings[name] = round(time.perf_counter() - start, 1)
        path.write_text(json.dumps(self.timings, indent=2))
        print(f"[{name}] done in {self.timings[name]:.0f} s")


def machine() -> str:
    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return f"{machine_label()}, {gpu}, torch {torch.__version__}"


def run_pipeline(plan: Plan, out: str | Path) -> dict:
    """All stages of `plan` into `out`; returns the paths of what they wrote."""
    from .sim.collect import collect

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "plan.json").write_text(json.dumps(asdict(plan), indent=2))
    stages = Stages(out)
    store, run = out / "dataset.zarr", out / "run"
    checkpoint = run / BEST

    stages.run(
        "collect",
        store,
        lambda: collect(
            plan.scenarios,
            plan.objects,
            plan.demos_per_object,
            store,
            **_collection_options(plan),
        ),
    )
    training_store = _training_store(plan, stages, store)
    config = preset(plan.preset).with_overrides(list(plan.overrides))

    def train_or_resume() -> None:
        resume = resumable(run)
        if not resume and run.exists():
            shutil.rmtree(run)  # stopped before its first epoch was saved: nothing to resume
        train(None if resume else training_store, run, None if resume else config, resume=resume)

    # The policy's own evaluations first, then the baselines', the naive one first: a run
    # stopped among the long baseline evaluations already has every row of the policy and the
    # baseline that does nothing clever beside it.
    evaluations = {}
    on_user_objects = set()  # the evaluations of the objects of `plan.objects_file`
    user_objects = ()
    if plan.objects_file:
        from .sim.objects import load_objects_file

        user_objects = tuple(load_objects_file(plan.objects_file))
    if plan.policy:
        stages.run("train", out / "run" / "trained.json", lambda: _mark(train_or_resume, run))
        stages.run(
            "validate",
            out / "validate" / "errors.json",
            lambda: validate(checkpoint, training_store, out / "validate"),
        )
        evaluations["policy_seen"] = (str(checkpoint), plan.objects, plan.seen_trials)
        evaluations["policy_unseen"] = (str(checkpoint), plan.unseen, plan.trials)
        if user_objects:
            evaluations["policy_user"] = (str(checkpoint), user_objects, plan.trials)
            on_user_objects.add("policy_user")
    for baseline in ("naive", "expert", "wrong-wrist"):
        name = baseline.replace("-", "_")
        evaluations[f"{name}_seen"] = (baseline, plan.objects, plan.baseline_trials)
        evaluations[f"{name}_unseen"] = (baseline, plan.unseen, plan.baseline_trials)
        if user_objects and baseline != "wrong-wrist":
            evaluations[f"{name}_user"] = (baseline, user_objects, plan.trials)
            on_user_objects.add(f"{name}_user")
    segmenter = out / "segmenter"  # trained just before the visual servo's evaluation
    if plan.visual_servo and plan.unseen:
        evaluations["visual_servo_unseen"] = (f"visual-servo:{segmenter}", plan.unseen, plan.trials)
    for name, (policy, objects, trials) in evaluations.items():
        if not objects:
            continue
        if policy.startswith("visual-servo:"):
            stages.run(
                "segmenter", segmenter / "done.json", lambda: _train_segmenter(segmenter, plan)
            )
        stages.run(
            f"eval {name}",
            out / name / "results.json",
            lambda p=policy, o=objects, t=trials, n=name: evaluate(
                p,
                plan.scenarios,
                o,
                t,
                out / n,
                workers=plan.workers,
                latency=plan.latency,
                inference=plan.inference,
                videos=2,
                record=False,
                objects_file=plan.objects_file if n in on_user_objects else None,
            ),
        )
    return {"out": out, "timings": stages.timings}


def check_objects_files(plan: Plan) -> None:
    """Refuse bad objects files before any collection, and training objects that an evaluation
    scores: one of the paper's 20 or of the user objects would no longer be new to the policy."""
    from .sim.objects import load_objects_file

    user = set(load_objects_file(plan.objects_file)) if plan.objects_file else set()
    if not plan.training_objects_file:
        return
    training = set(load_objects_file(plan.training_objects_file))
    evaluated = set(plan.objects) | set(plan.unseen) | user
    if clash := sorted(training & evaluated):
        raise HannesError(
            f"training objects {', '.join(clash)} share names with evaluated objects: rename "
            "them or leave them out"
        )


def _collection_options(plan: Plan) -> dict:
    """What every training collection of the plan shares: workers, seed and how demos vary."""
    return {
        "workers": plan.workers,
        "seed": plan.seed,
        "perturb_wrist": plan.perturb_wrist,
        "perturb_hand": plan.perturb_hand,
        "object_hue_jitter": plan.object_hue_jitter,
        "height_swap": plan.height_swap,
        "turn_lead_s": plan.turn_lead_s,
        "late_turn": plan.late_turn,
        "hand_creep": plan.hand_creep,
        "turn_stall": plan.turn_stall,
    }


def _training_store(plan: Plan, stages: Stages, store: Path) -> Path:
    """The store training reads: the paper's demos, then those of the plan's random shapes and
    of its training objects (same scenarios and recovery shares as the paper's objects), joined;
    `store` itself when the plan has neither. The offline validation reads its held-out
    episodes; the closed-loop evaluations stay on the paper's objects."""
    from .sim.random_objects import write_random_objects

    out = stages.out
    parts = [store]
    if plan.random_shapes or plan.open_containers or plan.random_bottles:
        shapes_file = out / "random_objects.json"
        parts.append(
            _collect_objects_file(
                plan,
                stages,
                "collect shapes",
                shapes_file,
                plan.shape_demos,
                out / "shapes.zarr",
                lambda: write_random_objects(
                    plan.random_shapes,
                    plan.seed,
                    shapes_file,
                    printed=plan.printed_shapes,
                    plain_share=plan.plain_share,
                    tall_share=plan.tall_share,
                    containers=plan.open_containers,
                    bottles=plan.random_bottles,
                ),
            )
        )
    if plan.training_objects_file:
        parts.append(
            _collect_objects_file(
                plan,
                stages,
                "collect training objects",
                Path(plan.training_objects_file),
                plan.training_object_demos,
                out / "training_objects.zarr",
            )
        )
    if len(parts) == 1:
        return store
    training = out / "training.zarr"
    stages.run("join", training, lambda: concat_stores(parts, training))
    return training


def _collect_objects_file(
    plan: Plan,
    stages: Stages,
    name: str,
    objects_file: Path,
    demos: int,
    store: Path,
    write_file: Callable[[], object] = lambda: None,
) -> Path:
    """Expert demos of every object of `objects_file` (written first by `write_file`), `demos`
    per object and scenario, into `store`: the stage `name`."""
    from .sim.collect import collect
    from .sim.objects import load_objects_file

    def work() -> None:
        write_file()
        collect(
            plan.scenarios,
            list(load_objects_file(objects_file)),
            demos,
            store,
            objects_file=objects_file,
            **_collection_options(plan),
        )

    stages.run(name, store, work)
    return store


def _mark(work: Callable[[], object], run: Path) -> None:
    work()
    (run / "trained.json").write_text(json.dumps({"finished": time.time()}))


def _train_segmenter(folder: Path, plan: Plan) -> None:
    train_segmenter(folder)
    (folder / "done.json").write_text(json.dumps({"finished": time.time()}))


def load_report(out: Path, name: str) -> dict | None:
    path = out / name / "results.json"
    return json.loads(path.read_text()) if path.exists() else None


def summary_table(out: Path) -> str:
    """One line per evaluation: success per scenario and overall."""
    lines = ["| evaluation | " + " | ".join(SCENARIOS) + " | overall |", "|---" * 5 + "|"]
    for name in sorted(p.name for p in out.iterdir() if (p / "results.json").exists()):
        report = load_report(out, name)
        table = report["table"]
        cells = [format_rate(table["scenarios"].get(s), "count") for s in SCENARIOS]
        overall = format_rate(table["overall"], "count")
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {overall} |")
    return "\n".join(lines)


def record_and_merge(out: Path, seed: int, demos: int = 3) -> None:
    """The recording path: the scripted expert at the keyboard records raw demos (`hannes
    record`), which are merged by timestamp into a store and drawn."""
    from .data.preview import pick_episodes, plot_preview
    from .sim.backend import sim_device

    raw = out / "recorded_raw"
    device = sim_device("table", list(DEMO_PLAN.objects), seed, "expert", raw_frames=True)
    start, end = raw_recorder(raw)
    run_session(device, None, demos, ControllerOptions(), start, end)
    print(merge([raw], out / "recorded.zarr", overwrite=True, progress=False).summary())
    store = DatasetStore(out / "recorded.zarr")
    plot_preview(store, out / "recorded_preview.png", pick_episodes(store, demos))


def run_demo(out: str | Path, seed: int = 0, workers: int = 2, inference: str | None = None) -> int:
    """`hannes demo`: the whole pipeline at a size that runs in ~20 minutes on 2 cores."""
    from dataclasses import replace

    out = Path(out)
    start = time.perf_counter()
    Stages(out).run("record", out / "recorded.zarr", lambda: record_and_merge(out, seed))
    run_pipeline(replace(DEMO_PLAN, seed=seed, workers=workers, inference=inference), out)

    validation = json.loads((out / "validate" / "errors.json").read_text())
    print("\nclosed-loop success (simulated; cpu-small preset on the small demo design)\n")
    print(summary_table(out))
    print("\noffline validation, |error| / range on held-out episodes (vs a constant action):")
    print(format_summary(validation))
    print("\nfigures:")
    for path in sorted(out.glob("*/*.png")):
        print(f"  {path}")
    print(f"\ndone in {(time.perf_counter() - start) / 60:.1f} min on {machine()}")
    return 0
