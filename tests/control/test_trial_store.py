"""Trial stores: what the controller saw and sent comes back; a SIGKILL leaves a readable store."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zarr

from hannes_imitation.control.controller import PS_INDEX as PS
from hannes_imitation.control.controller import Controller, ControllerOptions
from hannes_imitation.control.fakes import FakeCamera, FakeClock, FakeProsthesis, FaultyPolicy
from hannes_imitation.control.trial_store import BLOCK_TICKS, TICK_ARRAYS, TrialStore, read_trials
from hannes_imitation.device import wrist_ps_turn_deg
from hannes_imitation.errors import HannesError


def record_trial(store: TrialStore, seed: int, seconds: float = 2.0):
    clock = FakeClock()
    prosthesis = FakeProsthesis(clock, dropout=(1.0, 1.3))
    writer = store.begin({"seed": seed})
    controller = Controller(
        FaultyPolicy(seed, bad="nan"),
        prosthesis,
        FakeCamera(clock),
        clock,
        ControllerOptions(episode_s=seconds),
        on_tick=writer.add_tick,
        on_chunk=writer.add_chunk,
    )
    with prosthesis:
        result = controller.run_trial()
    writer.close(result.summary(), result.intervention_log)
    return result, prosthesis


def test_trial_store_holds_what_was_sent(tmp_path):
    store = TrialStore(tmp_path / "trials.zarr")
    result, prosthesis = record_trial(store, 0)
    record_trial(store, 1)
    trials = read_trials(tmp_path / "trials.zarr")
    assert [t.label["seed"] for t in trials] == [0, 1]
    first = trials[0]
    assert len(first.arrays["time"]) == result.ticks
    # the arrays were made with room to spare, and cut to the trial's length when it closed
    written = zarr.open_group(str(tmp_path / "trials.zarr"), mode="r")[first.name]
    assert {written[k].shape[0] for k in TICK_ARRAYS} == {result.ticks}
    sent = np.array([c for _, c in prosthesis.sent[: result.ticks]])
    np.testing.assert_array_equal(first.arrays["command"], sent)
    # each tick's turn: every earlier P/S command run until the next tick
    steps = wrist_ps_turn_deg(sent[:-1, PS], np.diff(first.arrays["time"]))
    np.testing.assert_allclose(first.arrays["ps_turn_deg"], np.r_[0.0, np.cumsum(steps)])
    assert np.abs(first.arrays["ps_turn_deg"]).max() > 0
    assert first.arrays["image"].shape == (result.ticks, 96, 128, 3)
    assert first.arrays["chunk_actions"].shape[1:] == (7, 3)
    assert len(first.arrays["chunk_actions"]) == len(result.latencies_s)
    stale = first.arrays["faults"] & 2  # bit 1: stale encoder reading
    assert stale.any() and first.summary["ticks"] == result.ticks
    assert np.isnan(first.arrays["proposed"]).any()  # the NaN actions are kept as proposed
    reasons = {reason for _, reason in first.interventions}
    assert {"stale encoder reading", "non-finite wrist_PS"} <= reasons


def test_trial_store_refuses_other_folders(tmp_path):
    (tmp_path / "x.zarr").mkdir()
    (tmp_path / "x.zarr" / ".zgroup").write_text('{"zarr_format": 2}')
    with pytest.raises(HannesError, match="not a trial store"):
        TrialStore(tmp_path / "x.zarr")


def test_trial_store_opens_after_sigkill_mid_trial(tmp_path):
    path = tmp_path / "trials.zarr"
    script = Path(__file__).parents[1] / "helpers" / "record_trials_forever.py"
    proc = subprocess.Popen(
        [sys.executable, str(script), str(path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "0"  # one trial complete
        time.sleep(np.random.default_rng().uniform(0.05, 2.0))  # then die mid-trial
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    trials = read_trials(path)
    assert trials[0].summary is not None and len(trials[0].arrays["time"]) == 40
    for trial in trials:
        n = len(trial.arrays["time"])
        assert all(len(trial.arrays[k]) == n for k in ("command", "image", "encoders", "faults"))
        assert trial.summary is not None or n % BLOCK_TICKS == 0
        assert np.all(np.isfinite(trial.arrays["command"]))
