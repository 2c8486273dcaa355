"""The training loop on a tiny store: it learns, it resumes exactly, its CLI reports bad input."""

import json
import math

import pytest
import torch

from hannes_imitation.cli import main
from hannes_imitation.errors import HannesError
from hannes_imitation.policy.checkpoint import load_policy
from hannes_imitation.policy.config import PolicyConfig
from hannes_imitation.train import BEST, LAST, SPLIT_FILE, STATE_FILE, train
from tiny_store import write_tiny_store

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
    assert policy.config == config
    assert (tmp_path / "run" / "tensorboard").is_dir()
    lines = (tmp_path / "run" / "history.jsonl").read_text().splitlines()
    assert [json.loads(line)["epoch"] for line in lines] == [1, 2, 3, 4, 5, 6]
    assert {"val_action_error/hand", "val_loss", "lr"} <= set(json.loads(lines[0]))


def test_two_plus_two_epochs_equal_four(store, tmp_path):
    config = PolicyConfig(**{**TINY.to_dict(), "ema": True, "grad_clip": 1.0})
    whole = train(store, tmp_path / "whole", config, progress=False)
    train(store, tmp_path / "parts", config, stop_after_epoch=2, progress=False)
    resumed = train(None, tmp_path / "parts", resume=True, progress=False)

    assert resumed.epochs_done == 4
    assert [h["train_loss"] for h in resumed.history] == pytest.approx(
        [h["train_loss"] for h in whole.history], rel=1e-5
    )
    a = torch.load(tmp_path / "whole" / LAST / STATE_FILE, weights_only=True)
    b = torch.load(tmp_path / "parts" / LAST / STATE_FILE, weights_only=True)
    for key, value in a["model"].items():
        torch.testing.assert_close(b["model"][key], value, rtol=1e-5, atol=1e-6)
    for x, y in zip(a["ema"]["shadow_params"], b["ema"]["shadow_params"], strict=True):
        torch.testing.assert_close(y, x, rtol=1e-5, atol=1e-6)


def test_options_train_bf16_random_crop_batch_norm_ddim(store, tmp_path):
    options = {"epochs": 1, "mixed_precision": "bf16", "crop_shape": (28, 28)}
    options |= {"vision_norm": "batch", "sampler": "ddim", "num_inference_steps": 4}
    result = train(
        store, tmp_path / "run", PolicyConfig(**{**TINY.to_dict(), **options}), progress=False
    )
    assert math.isfinite(result.history[0]["train_loss"])
    assert math.isfinite(result.history[0]["val_action_error"])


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


def test_missing_policy_packages_give_a_clear_message(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr("hannes_imitation.train.POLICY_MODULES", ("torch", "no_such_module_xyz"))
    assert main(["train", "--dataset", "x", "--out", str(tmp_path / "run")]) == 2
    assert "needs the policy extra (no_such_module_xyz missing)" in capsys.readouterr().err
