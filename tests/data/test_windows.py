"""Training windows (padding at episode edges) and the episode split (order independence)."""

import json

import numpy as np
import pytest

from hannes_imitation.data.store import DatasetStore, StoreWriter
from hannes_imitation.data.windows import (
    BatchWindows,
    EpisodeSplit,
    WindowDataset,
    dataset_fingerprint,
    episode_identities,
    episode_lowdim,
    episode_windows,
    frames_in_memory,
    observation_offsets,
    observation_steps,
    observed_lowdim,
    split_episodes,
    window_starts,
)
from hannes_imitation.device import CONTROL_PERIOD_S, WRIST_PS_DEG_PER_S_PER_UNIT
from hannes_imitation.errors import HannesError

from helpers.tiny_store import tiny_episode, write_tiny_store


def test_window_starts_pad_before_to_minus_one_and_after_ta_minus_one():
    starts = window_starts(20, obs_steps=2, horizon=8, action_steps=4)
    assert starts[0] == -1 and starts[-1] == 20 - 8 + 3
    assert len(starts) == 20 - 3  # the authors' L - 3 windows per episode


def test_inference_observes_the_steps_a_training_window_observes():
    """Offline inference indexes by the newest step; training by the window's start: both see
    the same steps, the episode's first standing in before it."""
    starts = window_starts(12, obs_steps=2, horizon=8, action_steps=4)
    training = np.clip(starts[:, None] + observation_offsets(2, 3)[None], 0, None)
    lags = (3, 0)  # PolicyConfig(obs_steps=2, obs_stride=3).obs_lags
    np.testing.assert_array_equal(observation_steps(starts + 1, lags), training)
    # per-window episode starts: a second episode from store row 12 pads with row 12
    np.testing.assert_array_equal(
        observation_steps(np.array([1, 13, 14]), lags, np.array([0, 12, 12])),
        [[0, 1], [12, 13], [12, 14]],
    )


def test_windows_at_episode_edges_repeat_the_edge_steps(tmp_path):
    store = DatasetStore(write_tiny_store(tmp_path / "s.zarr", n_episodes=2, length=10))
    windows = episode_windows(store, [1], 2, 8, 4)
    data = WindowDataset(store.path, windows, obs_steps=2, horizon=8)
    episode, _ = tiny_episode(1, 10)
    hand = episode["ref_move_hand"]

    first, last = data[0], data[len(data) - 1]
    assert first["actions"].shape == (8, 3) and first["images"].shape == (2, 3, 96, 128)
    # First window starts one step before the episode: step 0 is repeated.
    np.testing.assert_allclose(first["actions"][:, 0], hand[[0, 0, 1, 2, 3, 4, 5, 6]])
    np.testing.assert_array_equal(first["images"][0], first["images"][1])
    # Last window: its newest observation is the last step, the future repeats it.
    np.testing.assert_allclose(last["actions"][:, 0], hand[[5, 6, 7, 8, 9, 9, 9, 9]])
    executed = last["actions"][1:5, 0]
    np.testing.assert_allclose(executed, hand[[6, 7, 8, 9]])
    expected_image = np.moveaxis(episode["image_in_hand"][6], -1, 0)
    np.testing.assert_array_equal(last["images"][1].numpy(), expected_image)
    assert (windows[:, 0] == 1).all()


def test_strided_observations_end_at_the_newest_step_and_repeat_the_first(tmp_path):
    """With stride 3 the older frame is 3 steps before the newest (step To-1 of the window),
    the first step standing in before the episode; streamed and batched windows agree."""
    store = DatasetStore(write_tiny_store(tmp_path / "s.zarr", n_episodes=2, length=10))
    np.testing.assert_array_equal(observation_offsets(2, 3), [-2, 1])
    np.testing.assert_array_equal(observation_offsets(3, 1), [0, 1, 2])
    windows = episode_windows(store, [1], 2, 8, 4)
    streamed = WindowDataset(store.path, windows, obs_steps=2, horizon=8, obs_stride=3)
    batched = BatchWindows(
        frames_in_memory(store), store, windows, obs_steps=2, horizon=8, obs_stride=3
    )
    episode, _ = tiny_episode(1, 10)
    frames = np.moveaxis(episode["image_in_hand"], -1, 1)
    for index, (older, newest) in [(0, (0, 0)), (3, (0, 3)), (5, (2, 5))]:
        item = streamed[index]
        np.testing.assert_array_equal(item["images"].numpy(), frames[[older, newest]])
        batch = batched.__getitems__([index])
        np.testing.assert_array_equal(batch["images"][0].numpy(), item["images"].numpy())
        np.testing.assert_array_equal(batch["encoders"][0].numpy(), item["encoders"].numpy())


def test_split_is_the_same_whatever_the_write_order(tmp_path):
    n = 10
    forward = DatasetStore(write_tiny_store(tmp_path / "a.zarr", n_episodes=n))
    order = np.random.default_rng(3).permutation(n).tolist()
    shuffled = DatasetStore(write_tiny_store(tmp_path / "b.zarr", n_episodes=n, order=order))

    def val_objects(store):
        split = split_episodes(episode_identities(store), val_ratio=0.2, seed=72)
        return sorted(store.labels[e]["object"] for e in split.val)

    assert val_objects(forward) == val_objects(shuffled)
    assert len(val_objects(forward)) == 2
    ids_a, ids_b = episode_identities(forward), episode_identities(shuffled)
    assert dataset_fingerprint(ids_a) == dataset_fingerprint(ids_b)


def test_saved_split_is_found_again_in_a_reordered_store(tmp_path):
    forward = DatasetStore(write_tiny_store(tmp_path / "a.zarr", n_episodes=6))
    ids = episode_identities(forward)
    split = split_episodes(ids, 0.2, seed=5)
    split.save(tmp_path / "split.json", forward, ids)
    assert json.loads((tmp_path / "split.json").read_text())["val"][0]["label"]["source"] == "tiny"

    reordered = DatasetStore(
        write_tiny_store(tmp_path / "b.zarr", n_episodes=6, order=[5, 4, 3, 2, 1, 0])
    )
    loaded = EpisodeSplit.load(tmp_path / "split.json", episode_identities(reordered))
    assert sorted(reordered.labels[e]["object"] for e in loaded.val) == sorted(
        forward.labels[e]["object"] for e in split.val
    )

    other = DatasetStore(write_tiny_store(tmp_path / "c.zarr", n_episodes=3))
    with pytest.raises(HannesError, match="not the dataset"):
        EpisodeSplit.load(tmp_path / "split.json", episode_identities(other))


def test_split_needs_two_episodes():
    with pytest.raises(HannesError, match="at least 2"):
        split_episodes(["only"], 0.2, 0)


def test_batches_from_frames_in_memory_equal_the_streamed_windows(tmp_path):
    """`BatchWindows` (one gather per batch from the decoded frames) gives `WindowDataset`'s
    items, in the channels-last layout; frames over the memory budget are not decoded."""
    import torch

    store = DatasetStore(write_tiny_store(tmp_path / "s.zarr", n_episodes=3, length=10))
    windows = episode_windows(store, [0, 2], 2, 8, 4)
    streamed = WindowDataset(store.path, windows, obs_steps=2, horizon=8)
    frames = frames_in_memory(store)
    assert frames.shape == (store.n_steps, 96, 128, 3)
    batched = BatchWindows(frames, store, windows, obs_steps=2, horizon=8)
    indices = [len(windows) - 1, 0, 5, 5]
    batch = batched.__getitems__(indices)
    assert batch["images"].flatten(0, 1).is_contiguous(memory_format=torch.channels_last)
    for row, index in enumerate(indices):
        item = streamed[index]
        for key in ("images", "encoders", "actions"):
            np.testing.assert_array_equal(batch[key][row].numpy(), item[key].numpy())
    assert frames_in_memory(store, max_bytes=frames.nbytes - 1) is None


def test_the_ps_turn_column_sums_the_commands_received_before_each_step(tmp_path):
    """With `ps_turn`, windows observe a third column: degrees turned before each step, from the
    recorded P/S commands except inside the label's disturbance, whose velocity the hand got;
    both window readers and the per-episode view agree."""
    path = tmp_path / "s.zarr"
    with StoreWriter.create(path) as writer:
        for i in range(2):
            episode, label = tiny_episode(i, length=12)  # P/S at -30 (even), +30 (odd)
            if i:  # steps 4..6 (0.2 s to 0.35 s) disturbed at -30
                label["wrist_perturbation"] = {"start_s": 0.19, "duration_s": 0.15, "ps": -30.0}
            writer.append(episode, label)
    store = DatasetStore(path)
    step_deg = 30.0 * WRIST_PS_DEG_PER_S_PER_UNIT * CONTROL_PERIOD_S
    received = np.array([30.0] * 12)
    received[4:7] = -30.0
    expected = np.concatenate(([0.0], np.cumsum(received / 30.0 * step_deg)[:-1]))
    np.testing.assert_allclose(episode_lowdim(store, 1, ps_turn=True)[:, 2], expected, atol=1e-4)
    np.testing.assert_allclose(
        episode_lowdim(store, 0, ps_turn=True)[:, 2], -step_deg * np.arange(12), atol=1e-4
    )
    assert episode_lowdim(store, 0).shape == (12, 2)
    windows = episode_windows(store, [0, 1], 2, 8, 4)
    streamed = WindowDataset(store.path, windows, obs_steps=2, horizon=8, ps_turn=True)
    batched = BatchWindows(frames_in_memory(store), store, windows, 2, 8, ps_turn=True)
    observed = observed_lowdim(store, ps_turn=True)
    assert observed.shape == (store.n_steps, 3)
    for index in range(len(windows)):
        item = streamed[index]
        assert item["encoders"].shape == (2, 3)
        np.testing.assert_array_equal(batched[index]["encoders"].numpy(), item["encoders"].numpy())
