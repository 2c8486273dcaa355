"""Compatibility with zarr-python 2.x, the authors' (and diffusion_policy's) zarr: a real zarr 2
interpreter (.venv-zarr2, made by scripts/setup.sh) reads what this project writes and writes
stores this project must read."""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from hannes_imitation.data.info import store_info
from hannes_imitation.data.store import DatasetStore, StoreWriter

from helpers import authors_episode_arrays

ROOT = Path(__file__).resolve().parents[2]


def _zarr2_python() -> str:
    python = os.environ.get("HANNES_ZARR2_PYTHON", str(ROOT / ".venv-zarr2" / "bin" / "python"))
    if not Path(python).exists():
        if os.environ.get("HANNES_REQUIRE_ZARR2"):
            pytest.fail(f"zarr-python 2 interpreter {python} missing: run scripts/setup.sh")
        pytest.skip("no zarr-python 2 interpreter (scripts/setup.sh makes .venv-zarr2)")
    return python


def _run_zarr2(code: str) -> str:
    done = subprocess.run([_zarr2_python(), "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_zarr2_reads_a_store_written_here(tmp_path):
    path = tmp_path / "ours.zarr"
    with StoreWriter.create(path) as writer:
        for i, length in enumerate((4, 6)):
            writer.append(authors_episode_arrays([length], seed=i), {"scenario": "table", "i": i})
    out = _run_zarr2(f"""
import json, zarr
assert zarr.__version__.startswith("2."), zarr.__version__
root = zarr.open({str(path)!r}, mode="r")
print(json.dumps({{
    "ends": root["meta/episode_ends"][:].tolist(),
    "labels": root.attrs["label"],
    "schema": root.attrs["schema_version"],
    "image": [list(root["data/image_in_hand"].shape), int(root["data/image_in_hand"][:].sum())],
    "hand": root["data/ref_move_hand"][:, 0].tolist(),
}}))
""")
    got = json.loads(out)
    store = DatasetStore(path)
    assert got["ends"] == [4, 10] and got["schema"] == 2
    assert got["labels"] == [{"scenario": "table", "i": 0}, {"scenario": "table", "i": 1}]
    assert got["image"] == [[10, 96, 128, 3], int(store.read("image_in_hand", 0, 10).sum())]
    assert got["hand"] == store.read("ref_move_hand", 0, 10)[:, 0].tolist()


def test_a_store_written_by_zarr2_opens_here(tmp_path):
    path = tmp_path / "theirs.zarr"
    _run_zarr2(f"""
import numpy as np, zarr
root = zarr.open_group({str(path)!r}, mode="w")
data = root.create_group("data")
rng = np.random.default_rng(0)
data.array("image_in_hand", rng.integers(0, 256, (9, 96, 128, 3), dtype=np.uint8))
for key in ("ref_move_hand", "ref_move_wrist_FE", "ref_move_wrist_PS"):
    data.array(key, np.arange(9, dtype=np.float64)[:, None])
for key in ("mes_hand", "mes_wrist_FE"):
    data.array(key, (3000 + 100 * np.arange(9, dtype=np.int64))[:, None])
root.create_group("meta").array("episode_ends", np.array([4, 9], dtype=np.int64))
root.attrs["label"] = [{{"scenario": "shelf"}}, {{"scenario": "-"}}]
""")
    store = DatasetStore(path)
    assert store.schema_version == 1 and store.scenarios == ["shelf", "handover"]
    np.testing.assert_array_equal(store.episode(1)["mes_hand"][:, 0], 3000 + 100 * np.arange(4, 9))
    assert store_info(path)["arrays"]["mes_hand"] == {"dtype": "int64", "range": [3000.0, 3800.0]}
