import numpy as np
import pytest
import zarr

from hannes_imitation.data.check import check_store
from hannes_imitation.data.schema import GRAVITY_KEY
from hannes_imitation.data.store import DatasetStore, StoreWriter
from hannes_imitation.errors import HannesError, InvalidStoreError

from helpers import LOWDIM, authors_episode_arrays, write_authors_store


def _episode(length, episode_index=0, seed=0):
    arrays = authors_episode_arrays([length], seed=seed)
    arrays["ref_move_hand"] = 1000 * episode_index + np.arange(length, dtype=np.float64)
    return arrays


def _problems(path):
    return check_store(zarr.open_group(str(path), mode="r")).problems


def test_authors_store_with_int64_ticks_opens(authors_store):
    store = DatasetStore(authors_store)
    assert store.schema_version == 1
    assert (store.n_episodes, store.n_steps) == (3, 16)
    np.testing.assert_array_equal(store.episode_lengths, [5, 7, 4])
    assert store.scenarios == ["table", "shelf", "handover"]
    assert store.labels[1] == {"scenario": "shelf", "object": "obj1"}
    ep = store.episode(1)
    assert ep["image_in_hand"].shape == (7, 96, 128, 3) and ep["image_in_hand"].dtype == np.uint8
    assert ep["mes_hand"].dtype == np.float32 and ep["mes_hand"].shape == (7, 1)
    np.testing.assert_array_equal(ep["ref_move_hand"][:, 0], 1000 + np.arange(7))
    raw = zarr.open_group(str(authors_store), mode="r")
    assert raw["data/mes_hand"].dtype == np.int64
    np.testing.assert_array_equal(ep["mes_hand"][:, 0], raw["data/mes_hand"][5:12, 0])


def test_zarr_format_3_store_opens(tmp_path):
    store = DatasetStore(write_authors_store(tmp_path / "v3.zarr", zarr_format=3))
    assert store.n_episodes == 3 and store.schema_version == 1


def test_window_pads_with_edge_steps(authors_store):
    store = DatasetStore(authors_store)
    before = store.window(1, -2, 5, ["ref_move_hand"])["ref_move_hand"][:, 0]
    after = store.window(1, 4, 5, ["ref_move_hand"])["ref_move_hand"][:, 0]
    np.testing.assert_array_equal(before, [1000, 1000, 1000, 1001, 1002])
    np.testing.assert_array_equal(after, [1004, 1005, 1006, 1006, 1006])
    images = store.window(2, 2, 4, ["image_in_hand"])["image_in_hand"]
    np.testing.assert_array_equal(images[-1], images[-2])  # step 3 is the last of 4
    with pytest.raises(IndexError, match="out of range"):
        store.episode(3)


def test_writer_round_trip_keeps_labels_and_values(tmp_path):
    path = tmp_path / "new.zarr"
    with StoreWriter.create(path) as writer:
        for i, length in enumerate((3, 6)):
            label = {"scenario": "-", "object": "025_mug", "subject": {"id": i}}
            assert writer.append(_episode(length, i), label) == i
    store = DatasetStore(path)
    assert store.schema_version == 2
    assert store.labels[1] == {"scenario": "-", "object": "025_mug", "subject": {"id": 1}}
    np.testing.assert_array_equal(store.episode_ends, [3, 9])
    np.testing.assert_array_equal(store.episode(1)["ref_move_hand"][:, 0], 1000 + np.arange(6))
    root = zarr.open_group(str(path), mode="r")
    assert root.metadata.zarr_format == 2  # what zarr-python 2 and the authors' code read


def test_writer_appends_to_an_existing_store(tmp_path):
    path = tmp_path / "s.zarr"
    with StoreWriter.create(path) as writer:
        writer.append(_episode(4, 0), {"scenario": "table"})
    with StoreWriter.open(path) as writer:
        writer.append(_episode(2, 1), {"scenario": "shelf"})
    assert DatasetStore(path).scenarios == ["table", "shelf"]


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda e: e.pop("mes_wrist_FE"), "missing mes_wrist_FE"),
        (lambda e: e.update(extra=np.zeros(4)), "unknown extra"),
        (lambda e: e.update(mes_hand=np.zeros(3)), "different lengths"),
        (lambda e: e["ref_move_wrist_PS"].__setitem__(1, np.nan), "non-finite"),
        (lambda e: e.update(image_in_hand=np.zeros((4, 96, 128, 3), np.float32)), "uint8"),
    ],
)
def test_writer_refuses_bad_episodes_and_writes_nothing(tmp_path, change, message):
    path = tmp_path / "s.zarr"
    with StoreWriter.create(path) as writer:
        episode = _episode(4)
        change(episode)
        with pytest.raises(HannesError, match=message):
            writer.append(episode, {"scenario": "table"})
    store = DatasetStore(path)
    assert store.n_episodes == 0 and not store.check.notes


def _gravity(length):
    return np.tile([0.0, -1.0, 0.0], (length, 1))


def test_camera_gravity_is_kept_for_every_episode_or_for_none(tmp_path):
    path = tmp_path / "s.zarr"
    with StoreWriter.create(path) as writer:
        writer.append({**_episode(4, 0), GRAVITY_KEY: _gravity(4)}, {"scenario": "table"})
        with pytest.raises(HannesError, match="this one has not"):
            writer.append(_episode(2, 1), {"scenario": "table"})
        with pytest.raises(HannesError, match=r"\(N, 3\)"):
            writer.append({**_episode(2, 1), GRAVITY_KEY: np.zeros((2, 2))}, {"scenario": "-"})
    with StoreWriter.open(path) as writer:
        writer.append({**_episode(3, 1), GRAVITY_KEY: 0.5 * _gravity(3)}, {"scenario": "shelf"})
    store = DatasetStore(path)
    assert store.optional_keys == (GRAVITY_KEY,) and store.n_steps == 7
    np.testing.assert_array_equal(store.episode(1, [GRAVITY_KEY])[GRAVITY_KEY], 0.5 * _gravity(3))
    assert DatasetStore(write_authors_store(tmp_path / "authors.zarr")).optional_keys == ()
    with StoreWriter.create(tmp_path / "plain.zarr") as writer:
        writer.append(_episode(2), {"scenario": "table"})
        with pytest.raises(HannesError, match="the store's episodes have not"):
            writer.append({**_episode(2), GRAVITY_KEY: _gravity(2)}, {"scenario": "table"})


def test_writer_refuses_bad_labels(tmp_path):
    with StoreWriter.create(tmp_path / "s.zarr") as writer:
        with pytest.raises(HannesError, match="scenario"):
            writer.append(_episode(2), {"scenario": "kitchen"})
        with pytest.raises(HannesError, match="JSON"):
            writer.append(_episode(2), {"scenario": "table", "when": object()})


def test_writer_refuses_authors_store_existing_path_and_second_writer(tmp_path, authors_store):
    with pytest.raises(HannesError, match="schema 1"):
        StoreWriter.open(authors_store)
    path = tmp_path / "s.zarr"
    with StoreWriter.create(path), pytest.raises(HannesError, match="another process"):
        StoreWriter.open(path)
    with pytest.raises(HannesError, match="already exists"):
        StoreWriter.create(path)


def _with(path, **kwargs):
    return write_authors_store(path, **kwargs)


def _arrays(**changes):
    arrays = authors_episode_arrays([5, 7, 4])
    arrays.update(changes)
    return arrays


BROKEN = {
    "missing group": (
        lambda p: zarr.open_group(str(p), mode="a").__delitem__("meta"),
        ["missing group meta/"],
    ),
    "missing key": (
        lambda p: zarr.open_group(str(p), mode="a")["data"].__delitem__("mes_hand"),
        ["missing array data/mes_hand"],
    ),
    "different lengths": (
        lambda p: _with(p, arrays=_arrays(mes_wrist_FE=np.zeros((15, 1)))),
        [
            "data arrays have different lengths: image_in_hand 16, ref_move_hand 16, "
            "ref_move_wrist_FE 16, ref_move_wrist_PS 16, mes_hand 16, mes_wrist_FE 15"
        ],
    ),
    "ends not increasing": (
        lambda p: _with(p, episode_ends=[5, 3, 16]),
        ["meta/episode_ends is not strictly increasing: entry 1 is 3 after 5"],
    ),
    "ends not at N": (
        lambda p: _with(p, episode_ends=[5, 12, 14]),
        ["meta/episode_ends ends at 14 but the data arrays hold 16 steps"],
    ),
    "empty episode": (
        lambda p: _with(p, episode_ends=[5, 5, 16]),
        ["episode 1 is empty (starts and ends at step 5)"],
    ),
    "image shape": (
        lambda p: _with(p, arrays=_arrays(image_in_hand=np.zeros((16, 96, 96, 3), np.uint8))),
        ["data/image_in_hand has shape (16, 96, 96, 3), expected (N, 96, 128, 3)"],
    ),
    "image dtype": (
        lambda p: _with(p, arrays=_arrays(image_in_hand=np.zeros((16, 96, 128, 3), np.float32))),
        ["data/image_in_hand has dtype float32, expected uint8"],
    ),
    "label count": (
        lambda p: _with(p, labels=[{"scenario": "table"}] * 2),
        ["label count 2 ≠ episode count 3 (attrs['label'] vs meta/episode_ends)"],
    ),
    "non-finite": (
        lambda p: _with(
            p,
            arrays=_arrays(
                ref_move_wrist_FE=np.r_[np.ones(6), np.nan, np.ones(8), np.inf][:, None]
            ),
        ),
        ["data/ref_move_wrist_FE has 2 non-finite value(s) (first at step 6, episode 1)"],
    ),
    "bad scenario": (
        lambda p: _with(p, labels=[{"scenario": "table"}, {"scenario": "kitchen"}, {}]),
        [
            "episode 1: scenario 'kitchen' is not one of 'table', 'shelf', '-'",
            "episode 2: label has no 'scenario'",
        ],
    ),
    "lowdim shape": (
        lambda p: _with(p, arrays=_arrays(mes_hand=np.zeros(16))),
        ["data/mes_hand has shape (16,), expected (N, 1)"],
    ),
    "newer schema": (
        lambda p: _with(p, attrs={"schema_version": 9}),
        [
            "attrs['schema_version'] is 9; this version of hannes-imitation reads schemas 1, 2 "
            "(the store was written by a newer version)"
        ],
    ),
}


@pytest.mark.parametrize("name", list(BROKEN))
def test_validation_reports_each_problem_once(tmp_path, name):
    path = tmp_path / "broken.zarr"
    write_authors_store(path)
    make_broken, expected = BROKEN[name]
    make_broken(path)
    assert _problems(path) == expected
    with pytest.raises(InvalidStoreError) as info:
        DatasetStore(path)
    assert info.value.problems == expected


def test_several_problems_are_all_reported(tmp_path):
    path = write_authors_store(
        tmp_path / "s.zarr",
        episode_ends=[5, 5, 16],
        labels=[{"scenario": "x"}] * 3,
        arrays=_arrays(image_in_hand=np.zeros((16, 96, 128, 3), np.int16)),
    )
    problems = _problems(path)
    assert "episode 1 is empty (starts and ends at step 5)" in problems
    assert "data/image_in_hand has dtype int16, expected uint8" in problems
    assert sum("is not one of" in p for p in problems) == 3


def test_not_a_store_is_a_clear_error(tmp_path):
    with pytest.raises(HannesError, match="no such file"):
        DatasetStore(tmp_path / "missing.zarr")
    (tmp_path / "folder").mkdir()
    with pytest.raises(HannesError, match="not a zarr store"):
        DatasetStore(tmp_path / "folder")


def test_lowdim_arrays_of_any_numeric_dtype(tmp_path):
    arrays = authors_episode_arrays([3, 3])
    for key, dtype in zip(LOWDIM, ["int32", "uint16", "float16", "int64", "float64"], strict=True):
        arrays[key] = arrays[key].astype(dtype)
    store = DatasetStore(write_authors_store(tmp_path / "s.zarr", (3, 3), arrays=arrays))
    assert all(store.read(k, 0, 6).dtype == np.float32 for k in LOWDIM)
