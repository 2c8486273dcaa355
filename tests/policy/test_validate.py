"""Offline validation writes its figures and tables; bad input gives exit 2 and a message."""

import csv
import json
import shutil

import numpy as np
import pytest

from hannes_imitation.cli import main
from hannes_imitation.errors import HannesError
from hannes_imitation.policy.checkpoint import META_FILE
from hannes_imitation.policy.config import PolicyConfig
from hannes_imitation.train import BEST, train
from hannes_imitation.validate import validate

from helpers.tiny_store import write_tiny_store

TINY = PolicyConfig(image_shape=(32, 32), batch_size=16, epochs=1, num_workers=0)
OUTPUTS = (
    "error_distributions.png",
    "error_distributions.pdf",
    "error_per_horizon.png",
    "predicted_vs_recorded.png",
    "errors.csv",
    "errors.json",
)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("val")
    store = write_tiny_store(root / "tiny.zarr", n_episodes=5, length=12)
    train(store, root / "run", TINY, progress=False)
    return store, root / "run" / BEST


def test_validate_writes_all_outputs(trained, tmp_path):
    store, checkpoint = trained
    report = validate(checkpoint, store, tmp_path / "out", episodes="all")
    for name in OUTPUTS:
        assert (tmp_path / "out" / name).stat().st_size > 0, name
    assert report["episodes"] == [0, 1, 2, 3, 4] and report["dataset_matches_checkpoint"]
    overall = [r for r in report["rows"] if r["group"] == "all" and r["horizon"] == "all"]
    assert [r["dof"] for r in overall] == ["hand", "wrist_FE", "wrist_PS"]
    # 11 windows per 12-step episode; the last h steps fall past the end: 11 + 10 + 9 + 8.
    assert overall[0]["n"] == 5 * (11 + 10 + 9 + 8)
    for r in overall:
        assert 0 <= r["median"] <= r["p90"] <= r["max"] <= 1.0 + 1e-6
    scenarios = {r["name"] for r in report["rows"] if r["group"] == "scenario"}
    assert scenarios == {"table", "shelf", "handover"}
    with open(tmp_path / "out" / "errors.csv") as f:
        assert len(list(csv.DictReader(f))) == len(report["rows"])


def test_validate_is_reproducible_and_defaults_to_the_held_out_episodes(trained, tmp_path):
    store, checkpoint = trained
    a = validate(checkpoint, store, tmp_path / "a", seed=3)
    b = validate(checkpoint, store, tmp_path / "b", seed=3)
    assert a["rows"] == b["rows"]
    split = json.loads((checkpoint.parent.parent / "split.json").read_text())
    assert a["episodes"] == [entry["index"] for entry in split["val"]]
    assert np.isfinite([r["baseline_mean"] for r in a["rows"]]).all()


def test_all_episodes_of_another_store_are_validated_and_val_needs_the_runs(trained, tmp_path):
    """New objects' demonstrations are scored whole; only --episodes val needs the run's store."""
    _, checkpoint = trained
    other = write_tiny_store(tmp_path / "other.zarr", n_episodes=2, length=12, order=[7, 8])
    report = validate(checkpoint, other, tmp_path / "other", episodes="all")
    assert report["episodes"] == [0, 1] and not report["dataset_matches_checkpoint"]
    with pytest.raises(HannesError, match="not the dataset this run was trained on"):
        validate(checkpoint, other, tmp_path / "val")


def test_cli_validate_and_its_errors(trained, tmp_path, capsys):
    store, checkpoint = trained
    argv = ["validate", "--checkpoint", str(checkpoint), "--dataset", str(store)]
    assert main([*argv, "--out", str(tmp_path / "ok")]) == 0
    assert "baseline" in capsys.readouterr().out

    lone = tmp_path / "lone"
    shutil.copytree(checkpoint, lone)
    no_stats = tmp_path / "no_stats"
    shutil.copytree(checkpoint, no_stats)
    meta = json.loads((no_stats / META_FILE).read_text())
    meta["normalizer"] = None
    (no_stats / META_FILE).write_text(json.dumps(meta))
    cases = [
        (["--checkpoint", str(tmp_path / "none")], "is not a checkpoint"),
        (["--checkpoint", str(no_stats)], "no normalizer statistics"),
        (["--checkpoint", str(lone)], "pass --episodes all"),
        (["--checkpoint", str(checkpoint), "--episodes", "0,99"], "out of range"),
        (["--checkpoint", str(checkpoint), "--episodes", "first"], "--episodes must be"),
    ]
    for extra, message in cases:
        code = main(["validate", "--dataset", str(store), "--out", str(tmp_path / "x"), *extra])
        assert code == 2, extra
        assert message in capsys.readouterr().err
