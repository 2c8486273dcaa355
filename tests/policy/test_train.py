"""The training loop on a tiny store: it learns, it resumes exactly, its CLI reports bad input,
and it runs unchanged under `accelerate launch` with several processes."""

import json
import math
import os
import socket
import subprocess
import sys
import textwrap
from dataclasses import replace

import numpy as np
import pytest
import torch

from hannes_imitation.cli import main
from hannes_imitation.errors import HannesError
from hannes_imitation.extras import EXTRA_MODULES
from hannes_imitation.policy.checkpoint import load_policy
from hannes_imitation.policy.config import PolicyConfig
from hannes_imitation.policy.precision import resolve_precision
from hannes_imitation.train import (
    BEST,
    HISTORY_FILE,
    LAST,
    SPLIT_FILE,
    STATE_FILE,
    _Run,
    make_accelerator,
    optimisation_seconds,
    train,
)
from hannes_imitation.training_state import read_state, write_state
from hannes_imitation.validate import format_summary, validate

from helpers.tiny_store import write_tiny_store

TINY = PolicyConfig(
    image_shape=(32, 32), batch_size=16, lr=1e-3, warmup_steps=2, num_workers=0, epochs=4
)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_tiny_store(tmp_path_factory.mktemp("data") / "tiny.zarr", n_episodes=5, length=14)


def test_training_reduces_the_loss_and_writes_the_run(store, tmp_path):
    config = PolicyConfig(**{**TINY.to_dict(), "batch_size": 8, "epochs": 6})
    result = train(store, tmp_path / "run", config, progress=False)
    train_loss = [h["train_loss"] for h in result.history]
    val_loss = [h["val_loss"] for h in result.history]  # fixed noise: comparable across epochs
    assert train_loss[-1] < 0.8 * train_loss[0] and val_loss[-1] < val_loss[0]
    split = json.loads((tmp_path / "run" / SPLIT_FILE).read_text())
    assert len(split["val"]) == 1 and len(split["train"]) == 4
    policy = load_policy(tmp_path / "run" / BEST)
    # "auto" is saved resolved for this machine, so --resume continues in the same arithmetic
    auto = resolve_precision("auto", "cpu")
    assert policy.config == replace(config, mixed_precision=auto)
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["mixed_precision"] == auto
    assert (tmp_path / "run" / "tensorboard").is_dir()
    lines = (tmp_path / "run" / "history.jsonl").read_text().splitlines()
    assert [json.loads(line)["epoch"] for line in lines] == [1, 2, 3, 4, 5, 6]
    assert {"val_action_error/hand", "val_loss", "lr"} <= set(json.loads(lines[0]))


def test_two_plus_two_epochs_equal_four(store, tmp_path):
    """Also: a run under an explicit one-process Accelerator is the default run, weight for weight
    (train.py's default path gave the same weights, bit for bit, as the loop before Accelerate)."""
    from accelerate import Accelerator, DataLoaderConfiguration

    config = PolicyConfig(**{**TINY.to_dict(), "ema": True, "grad_clip": 1.0})
    explicit = Accelerator(dataloader_config=DataLoaderConfiguration(split_batches=True))
    whole = train(store, tmp_path / "whole", config, progress=False, accelerator=explicit)
    train(store, tmp_path / "parts", config, stop_after_epoch=2, progress=False)
    resumed = train(None, tmp_path / "parts", resume=True, progress=False)

    assert resumed.epochs_done == 4
    epochs, seconds = optimisation_seconds(tmp_path / "parts")  # both sittings counted
    assert epochs == 4 and seconds > 0
    assert [h["train_loss"] for h in resumed.history] == pytest.approx(
        [h["train_loss"] for h in whole.history], rel=1e-5
    )
    a = read_state(tmp_path / "whole" / LAST / STATE_FILE)
    b = read_state(tmp_path / "parts" / LAST / STATE_FILE)
    for key, value in a["model"].items():
        torch.testing.assert_close(b["model"][key], value, rtol=1e-5, atol=1e-6)
    for x, y in zip(a["ema"]["shadow_params"], b["ema"]["shadow_params"], strict=True):
        torch.testing.assert_close(y, x, rtol=1e-5, atol=1e-6)


def test_the_training_state_is_safetensors_and_loads_back_as_saved(tmp_path):
    """No pickle: the file is safetensors (an 8-byte header length, then its JSON header), and
    what the optimizer's state dict holds (int keys, tuples, None, inf) comes back typed."""
    state = {
        "optimizer": {"state": {0: {"step": torch.tensor(3.0)}}, "groups": [{"betas": (0.9, 1)}]},
        "ema": None,
        "best": float("inf"),
        "rng_by_process": [{"torch": torch.arange(4, dtype=torch.uint8), "cuda": None}],
        "history": [{"epoch": 1, "lr": 1e-4, "name": "x", "ok": True}],
    }
    path = tmp_path / STATE_FILE
    write_state(path, state)
    raw = path.read_bytes()
    assert raw[8:9] == b"{" and int.from_bytes(raw[:8], "little") < len(raw)
    back = read_state(path)
    assert back["optimizer"]["state"][0]["step"].item() == 3.0
    assert back["optimizer"]["groups"] == [{"betas": (0.9, 1)}]
    assert back["ema"] is None and back["best"] == float("inf")
    assert torch.equal(back["rng_by_process"][0]["torch"], torch.arange(4, dtype=torch.uint8))
    assert back["history"] == state["history"]
    with pytest.raises(TypeError, match="cannot hold"):
        write_state(tmp_path / "bad", {"x": object()})
    assert not (tmp_path / "bad").exists()


def test_one_process_gets_the_plain_loaders_batches_in_the_seeded_order(store, tmp_path):
    run = _Run(store, tmp_path / "run", TINY, resume=False)
    plain = run.loader("train", shuffle_seed=TINY.seed)
    prepared = make_accelerator().prepare(run.loader("train", shuffle_seed=TINY.seed))
    orders = []
    for epoch in (0, 3, 0):
        plain.sampler.set_epoch(epoch)
        prepared.set_epoch(epoch)
        batches = [b["index"].tolist() for b in plain]
        assert [b["index"].tolist() for b in prepared] == batches
        assert sorted(i for b in batches for i in b) == list(range(len(plain.dataset)))
        orders.append(batches)
    assert orders[0] == orders[2] != orders[1]
    assert not (tmp_path / "run").exists()  # only train() writes the run folder


def test_turn_balance_draws_supinating_and_pronating_windows_equally_often(tmp_path):
    """One supinating episode (tiny episode 0: P/S at -30) against three pronating ones: drawn
    uniformly, a quarter of the windows supinate; at turn_balance 1 half of the draws do, and an
    epoch's draws depend only on (seed, epoch), so a resumed run draws what it would have."""
    from hannes_imitation.data.ps_turn import turn_balance_weights
    from hannes_imitation.data.store import DatasetStore
    from hannes_imitation.data.windows import episode_windows

    path = write_tiny_store(tmp_path / "ways.zarr", order=(0, 1, 3, 5), length=14)
    windows = episode_windows(DatasetStore(path), range(4), 2, 8, 4)
    supinating = windows[:, 0] == 0
    for balance, share in ((0.0, 0.25), (0.5, 1 / (1 + 3**0.5)), (1.0, 0.5)):
        weights = turn_balance_weights(DatasetStore(path), windows, balance)
        assert weights[supinating].sum() / weights.sum() == pytest.approx(share)

    config = replace(TINY, turn_balance=1.0, val_ratio=0.25)
    run = _Run(path, tmp_path / "run", config, resume=False)
    loader = run.loader("train", shuffle_seed=config.seed)
    train_windows = run.windows["train"]
    drawn = []
    for epoch in range(40):
        loader.sampler.set_epoch(epoch)
        drawn += [i for b in loader for i in b["index"].tolist()]
    assert len(drawn) == 40 * len(train_windows)
    assert run.split.train == (0, 2, 3)  # one supinating episode, two pronating ones
    assert np.mean(train_windows[drawn, 0] == 0) == pytest.approx(0.5, abs=0.05)
    loader.sampler.set_epoch(7)
    first = [b["index"].tolist() for b in loader]
    assert [b["index"].tolist() for b in loader] == first
    with pytest.raises(HannesError, match="turn_balance"):
        replace(TINY, turn_balance=1.5)


def test_an_accelerator_that_does_not_split_batches_is_refused_before_writing(store, tmp_path):
    from accelerate import Accelerator

    with pytest.raises(HannesError, match="must split batches"):
        train(store, tmp_path / "run", TINY, progress=False, accelerator=Accelerator())
    assert not (tmp_path / "run").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(args: list[str], timeout: float = 300) -> subprocess.CompletedProcess:
    """`accelerate launch` of 2 CPU processes (torchrun + gloo underneath; `--device cpu` in the
    command keeps them off a GPU, which two processes could not share)."""
    launch = [sys.executable, "-m", "accelerate.commands.launch", "--multi_gpu"]
    launch += ["--num_processes", "2", "--num_machines", "1", "--mixed_precision", "no"]
    launch += ["--dynamo_backend", "no", "--main_process_port", str(_free_port())]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [*launch, *args], capture_output=True, text=True, timeout=timeout, env=env
    )


def test_hannes_train_under_accelerate_launch_with_two_processes(store, tmp_path):
    run = tmp_path / "run"
    sets = ["image_shape=[32,32]", "batch_size=16", "lr=1e-3", "warmup_steps=2", "epochs=1"]
    args = ["-m", "hannes_imitation.cli", "train", "--dataset", str(store), "--out", str(run)]
    args += ["--device", "cpu", "--quiet", "--set", "num_workers=0"]
    done = _launch([*args, *(a for kv in sets for a in ("--set", kv))])
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count("trained 1 epochs") == 1  # the main process reports, once

    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["best", "last"]
    assert load_policy(run / LAST).config.batch_size == 16
    (record,) = [json.loads(line) for line in (run / HISTORY_FILE).read_text().splitlines()]
    n_train = len(_Run(None, run, None, resume=True).windows["train"])
    assert record["processes"] == 2 and record["step"] == math.ceil(n_train / 16)
    # disjoint shards: every training window once, plus the fill-up of the short last batch
    assert record["train_samples"] == n_train
    assert record["train_padding"] == record["step"] * 16 - n_train
    state = read_state(run / LAST / STATE_FILE)
    rngs = [r["torch"] for r in state["rng_by_process"]]
    assert len(rngs) == 2 and not torch.equal(*rngs)  # each process its own noise


RESUME_SCRIPT = """
import hashlib, shutil, sys
import torch
from accelerate import PartialState
from accelerate.utils import gather_object
import hannes_imitation.train as t
from hannes_imitation.policy.config import PolicyConfig
from hannes_imitation.policy.precision import resolve_precision
from hannes_imitation.train import train

modules, make = [], t._loss_module  # to compare the processes' weights after training
t._loss_module = lambda policy: modules.append(make(policy)) or modules[-1]
store, out = sys.argv[1:]
config = PolicyConfig(image_shape=(32, 32), batch_size=16, lr=1e-3, warmup_steps=2,
                      num_workers=0, epochs=2, ema=True, grad_clip=1.0)
train(store, f"{out}/whole", config, device="cpu", progress=False)
weights = torch.cat([p.detach().flatten() for p in modules[-1].parameters()])
digests = gather_object([hashlib.sha256(weights.numpy().tobytes()).hexdigest()])
assert len(digests) == 2 and digests[0] == digests[1], "the processes' weights differ"
train(store, f"{out}/parts", config, device="cpu", progress=False, stop_after_epoch=1)
state = PartialState()
if state.is_main_process:
    shutil.copytree(f"{out}/parts", f"{out}/other")
state.wait_for_everyone()
result = train(None, f"{out}/parts", resume=True, device="cpu", progress=False)
assert result.epochs_done == 2 and len(result.history) == 2
state.destroy_process_group()
"""


@pytest.mark.slow
def test_two_processes_resume_exactly_and_one_process_can_continue(store, tmp_path):
    script = tmp_path / "resume.py"
    script.write_text(textwrap.dedent(RESUME_SCRIPT))
    done = _launch([str(script), str(store), str(tmp_path)])
    assert done.returncode == 0, done.stderr[-3000:]
    a = read_state(tmp_path / "whole" / LAST / STATE_FILE)
    b = read_state(tmp_path / "parts" / LAST / STATE_FILE)
    assert [h["train_loss"] for h in b["history"]] == pytest.approx(
        [h["train_loss"] for h in a["history"]], rel=1e-5
    )
    for key, value in a["model"].items():
        torch.testing.assert_close(b["model"][key], value, rtol=1e-5, atol=1e-6)
    for x, y in zip(a["ema"]["shadow_params"], b["ema"]["shadow_params"], strict=True):
        torch.testing.assert_close(y, x, rtol=1e-5, atol=1e-6)
    # a 2-process run resumed by one process: the main process's RNG, the same epoch order
    resumed = train(None, tmp_path / "other", resume=True, progress=False)
    assert resumed.epochs_done == 2 and resumed.history[-1]["processes"] == 1
    assert math.isfinite(resumed.history[-1]["train_loss"])


def test_options_train_bf16_random_crop_batch_norm_ddim_strided_frames(store, tmp_path):
    from hannes_imitation.control.policies import DiffusionPolicyRunner, inference_model

    options = {"epochs": 1, "mixed_precision": "bf16", "crop_shape": (28, 28)}
    options |= {"vision_norm": "batch", "sampler": "ddim", "num_inference_steps": 4}
    options |= {"obs_stride": 3}
    result = train(
        store, tmp_path / "run", PolicyConfig(**{**TINY.to_dict(), **options}), progress=False
    )
    assert math.isfinite(result.history[0]["train_loss"])
    assert math.isfinite(result.history[0]["val_action_error"])
    # the controller keeps the frames the strided observation needs
    runner = DiffusionPolicyRunner(inference_model(load_policy(tmp_path / "run" / BEST), "exact"))
    assert runner.obs_stride == 3 and runner.model.cache_frames >= 4


@pytest.mark.parametrize(
    "reader", [{"gravity_loss_weight": 1.0}, {"roll_estimator": True}], ids=["head", "estimator"]
)
def test_the_gravity_target_is_learned_and_needs_a_store_that_records_it(store, tmp_path, reader):
    from hannes_imitation.control.policies import DiffusionPolicyRunner, inference_model

    config = PolicyConfig(**{**TINY.to_dict(), "epochs": 8, **reader})
    with pytest.raises(HannesError, match="camera_gravity"):
        train(store, tmp_path / "plain", config, progress=False)
    assert not (tmp_path / "plain").exists()
    recorded = write_tiny_store(tmp_path / "g.zarr", n_episodes=5, length=14, gravity=True)
    result = train(recorded, tmp_path / "run", config, progress=False)
    errors = [h["val_gravity_error_deg"] for h in result.history]
    # a constant guess is off by 30 degrees on average over the tiny store's +-60 degree rolls
    assert errors[-1] < 0.6 * errors[0] and errors[-1] < 27, errors
    policy = load_policy(tmp_path / "run" / BEST)
    # saved and loaded; inference uses the estimator's reading, not the head's
    assert (policy.gravity_head is not None) == ("gravity_loss_weight" in reader)
    assert (policy.roll_estimator is not None) == ("roll_estimator" in reader)
    report = validate(tmp_path / "run" / LAST, recorded, tmp_path / "validate", episodes="all")
    table = report["gravity_error_deg"]
    # every frame, also the last ones no training window observes (the brightest, most rolled)
    assert table["all"]["frames"] == 5 * 14
    assert table["all"]["mean"] < table["all"]["constant_mean"]
    assert {"scenario/table", "object/obj4"} <= set(table)
    assert (tmp_path / "validate" / "camera_gravity.png").is_file()
    assert "camera gravity read from the frames" in format_summary(report)
    runner = DiffusionPolicyRunner(inference_model(policy, "exact"))
    assert runner.obs_stride == config.obs_stride
    paper = replace(config, gravity_loss_weight=0.0, roll_estimator=False, epochs=1)
    plain = train(store, tmp_path / "paper", paper, progress=False)
    assert "val_gravity_error_deg" not in plain.history[0]


def test_episodes_too_short_for_a_window_are_refused_before_writing(tmp_path):
    store = write_tiny_store(tmp_path / "short.zarr", n_episodes=3, length=3)
    with pytest.raises(HannesError, match="at least 4 steps"):
        train(store, tmp_path / "run", TINY, progress=False)
    assert not (tmp_path / "run").exists()


def test_cli_trains_and_reports_bad_input_with_exit_2(store, tmp_path, capsys):
    run = tmp_path / "run"
    args = ["train", "--dataset", str(store), "--out", str(run), "--quiet"]
    sets = ["--set", "image_shape=[32,32]", "--set", "epochs=1", "--set", "num_workers=0"]
    assert main([*args, "--preset", "cpu-small", *sets]) == 0
    assert "trained 1 epochs" in capsys.readouterr().out

    cases = [
        ([*args, *sets], "already holds a run"),
        (
            ["train", "--dataset", str(tmp_path / "nope.zarr"), "--out", str(tmp_path / "r2")],
            "no such file",
        ),
        (
            ["train", "--dataset", str(store), "--out", str(tmp_path / "r3"), "--set", "lr_max=1"],
            "unknown policy config key",
        ),
        (["train", "--resume", str(tmp_path / "empty")], "no resumable run"),
        (["train", "--resume", str(run), "--set", "epochs=3"], "drop --preset/--set"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        assert message in capsys.readouterr().err


def test_init_from_starts_a_new_run_from_a_checkpoints_weights(store, tmp_path, capsys):
    base = train(store, tmp_path / "base", replace(TINY, epochs=1), progress=False)
    checkpoint = base.run_dir / LAST
    # zero epochs of fine-tuning would be the checkpoint itself: one epoch at lr ~0 stays near it
    args = ["train", "--dataset", str(store), "--init-from", str(checkpoint), "--quiet"]
    still = ["--set", "lr=1e-9", "--set", "warmup_steps=0", "--set", "epochs=1"]
    assert main([*args, "--out", str(tmp_path / "tuned"), *still]) == 0
    start = load_policy(checkpoint).state_dict()
    tuned = load_policy(tmp_path / "tuned" / LAST)
    for key, value in tuned.state_dict().items():
        if value.is_floating_point():
            torch.testing.assert_close(value, start[key], rtol=1e-4, atol=1e-5)
    assert tuned.config.lr == 1e-9 and tuned.config.image_shape == TINY.image_shape
    run_info = json.loads((tmp_path / "tuned" / "run.json").read_text())
    assert run_info["init_from"] == str(checkpoint.resolve())
    # a fresh run with the same settings does not start there
    fresh = train(store, tmp_path / "fresh", replace(TINY, lr=1e-9, epochs=1), progress=False)
    fresh_weights = load_policy(fresh.run_dir / LAST).state_dict()
    assert any(
        not torch.allclose(fresh_weights[k], v) for k, v in start.items() if v.is_floating_point()
    )
    capsys.readouterr()
    cases = [
        ([*args, "--out", str(tmp_path / "a"), "--preset", "cpu-small"], "drop --preset"),
        (
            [*args, "--out", str(tmp_path / "b"), "--set", 'vision_backbone="resnet10"'],
            "does not fit this network",
        ),
        (
            ["train", "--dataset", str(store), "--init-from", str(tmp_path), "--out", "c"],
            "not a checkpoint",
        ),
        (["train", "--resume", str(tmp_path / "tuned"), "--init-from", str(checkpoint)], "drop"),
    ]
    assert not (tmp_path / "b").exists()  # refused before anything was written
    for argv, message in cases:
        assert main(argv) == 2, argv
        assert message in capsys.readouterr().err


def test_missing_policy_packages_give_a_clear_message(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(EXTRA_MODULES, "policy", ("torch", "no_such_module_xyz"))
    assert main(["train", "--dataset", "x", "--out", str(tmp_path / "run")]) == 2
    assert "needs the policy extra (no_such_module_xyz missing)" in capsys.readouterr().err


def test_auto_precision_is_bf16_only_with_native_bf16(monkeypatch):
    from hannes_imitation.policy import precision

    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: False)
    assert resolve_precision("auto", "cpu") == "no"
    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: True)
    assert resolve_precision("auto", torch.device("cpu")) == "bf16"
    assert resolve_precision("no", "cpu") == "no" and resolve_precision("bf16", "cpu") == "bf16"


def test_the_dead_reckoned_ps_turn_is_a_third_input_on_every_path(store, tmp_path):
    """Trained with `ps_turn_input`, the policy conditions on the P/S turn summed from its
    episode's commands, and every inference path (eager, exact, validate) takes it."""
    import torch

    from hannes_imitation.control.interfaces import PolicyObservation
    from hannes_imitation.control.policies import DiffusionPolicyRunner, inference_model

    config = PolicyConfig(**{**TINY.to_dict(), "epochs": 1, "ps_turn_input": True})
    train(store, tmp_path / "run", config, progress=False)
    policy = load_policy(tmp_path / "run" / BEST)
    assert policy.config.ps_turn_input and policy.lowdim_dim == 3
    to = config.obs_steps
    frames = np.random.default_rng(0).integers(0, 256, (to, 32, 32, 3), dtype=np.uint8)

    def chunk(mode: str, turn: float | None) -> np.ndarray:
        runner = DiffusionPolicyRunner(inference_model(policy, mode), seed=3)
        turns = None if turn is None else np.full(to, turn)
        seen = PolicyObservation(frames, np.full((to, 2), 40.0), np.arange(to) * 0.05, False, turns)
        return runner.predict(seen).actions

    np.testing.assert_allclose(chunk("exact", 30.0), chunk("eager", 30.0), atol=1e-3)
    assert not np.allclose(chunk("eager", -60.0), chunk("eager", 60.0), atol=1e-4)
    with pytest.raises(HannesError, match="P/S turn"):
        chunk("eager", None)
    scale, _ = policy.encoder_affine(torch.zeros(()))
    assert scale.shape == (3,)
    report = validate(tmp_path / "run" / BEST, store, tmp_path / "validate", episodes="all")
    assert report["rows"] and (tmp_path / "validate" / "errors.csv").is_file()
