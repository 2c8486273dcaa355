import json
import subprocess
import sys

import numpy as np
import pytest
import zarr

from hannes_imitation.cli import main

from helpers import write_authors_store, write_raw_demo


def test_info_text_and_json(authors_store, capsys):
    assert main(["dataset", "info", str(authors_store)]) == 0
    text = capsys.readouterr().out
    assert "schema     1 (authors)" in text
    assert "steps      16  (per episode min 4, median 5, max 7)" in text
    assert "scenarios  handover 1, shelf 1, table 1" in text
    assert "problems   none" in text
    assert main(["dataset", "info", str(authors_store), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["episodes"] == 3 and info["valid"] and info["problems"] == []
    assert info["objects"] == {"obj0": 1, "obj1": 1, "obj2": 1}
    assert info["image"] == {"shape": [96, 128, 3], "dtype": "uint8"}
    hand = zarr.open_group(str(authors_store), mode="r")["data/mes_hand"][:]
    assert info["arrays"]["mes_hand"] == {
        "dtype": "int64",
        "range": [float(hand.min()), float(hand.max())],
    }
    assert info["arrays"]["ref_move_hand"]["range"] == [0.0, 2003.0]


def test_info_and_validate_on_a_broken_store_exit_2(tmp_path, capsys):
    path = write_authors_store(tmp_path / "s.zarr", episode_ends=[5, 5, 16])
    assert main(["dataset", "info", str(path)]) == 2
    assert "  - episode 1 is empty (starts and ends at step 5)" in capsys.readouterr().out
    assert main(["dataset", "validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert "is not a valid dataset store" in err and "episode 1 is empty" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("command", ["info", "validate"])
def test_missing_store_is_one_line_and_exit_2(tmp_path, capsys, command):
    assert main(["dataset", command, str(tmp_path / "nope.zarr")]) == 2
    assert (
        capsys.readouterr().err.strip()
        == f"error: {tmp_path / 'nope.zarr'}: no such file or directory"
    )


def test_merge_prints_per_demo_lines_and_summary(tmp_path, capsys):
    raw = tmp_path / "raw"
    write_raw_demo(raw / "a.zarr", np.arange(10) * 0.02, [0.0, 0.05, 0.1])
    write_raw_demo(
        raw / "b.zarr",
        [],
        [0.0],
        references={"hand": [], "wrist_FE": [], "wrist_PS": []},
        encoders={"hand": [], "wrist_FE": []},
    )
    out = tmp_path / "out.zarr"
    assert main(["dataset", "merge", str(raw), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert (
        f"ok   {raw / 'a.zarr'}: kept 3 steps, 0 duplicated hand samples, 0 frames dropped" in text
    )
    assert f"skip {raw / 'b.zarr'}: time is empty" in text
    assert f"kept 1 of 2 demos (3 steps) -> {out}" in text
    assert main(["dataset", "validate", str(out)]) == 0
    assert main(["dataset", "merge", str(raw), "--out", str(out)]) == 2
    assert "already exists; pass --overwrite" in capsys.readouterr().err


def test_preview_draws_a_png(authors_store, tmp_path, capsys):
    out = tmp_path / "p.png"
    assert main(["dataset", "preview", str(authors_store), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (
        main(["dataset", "preview", str(authors_store), "--out", str(out), "--episode", "7"]) == 2
    )
    assert "episode 7 out of range" in capsys.readouterr().err


def test_console_script_runs_as_a_process(authors_store):
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "hannes_imitation.cli",
            "dataset",
            "info",
            str(authors_store),
            "--json",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(done.stdout)["steps"] == 16


def test_synth_then_merge(tmp_path, capsys):
    raw = tmp_path / "raw"
    assert (
        main(["dataset", "synth", "--out", str(raw), "--objects", "1", "--demos-per-pair", "1"])
        == 0
    )
    assert main(["dataset", "merge", str(raw), "--out", str(tmp_path / "s.zarr"), "--quiet"]) == 0
    assert "kept 3 of 3 demos" in capsys.readouterr().out
