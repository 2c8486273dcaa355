"""`hannes dataset concat`: the episodes of several stores, in order, in one new store."""

import numpy as np
from tests.helpers.tiny_store import write_tiny_store

from hannes_imitation.cli import main
from hannes_imitation.data.concat import concat_stores
from hannes_imitation.data.schema import GRAVITY_KEY
from hannes_imitation.data.store import DATA_KEYS, DatasetStore


def test_concat_keeps_every_episode_and_label_in_order(tmp_path):
    a = write_tiny_store(tmp_path / "a.zarr", order=[0, 1, 2])
    b = write_tiny_store(tmp_path / "b.zarr", order=[3, 4], lengths={3: 7, 4: 11})
    assert concat_stores([a, b], tmp_path / "ab.zarr", progress=False) == 5
    joined = DatasetStore(tmp_path / "ab.zarr")
    sources = [(DatasetStore(a), i) for i in range(3)] + [(DatasetStore(b), i) for i in range(2)]
    for episode, (store, i) in enumerate(sources):
        assert joined.labels[episode] == store.labels[i]
        got, want = joined.episode(episode), store.episode(i)
        for key in DATA_KEYS:
            np.testing.assert_array_equal(got[key], want[key])
    assert [s["episodes"] for s in joined._group.attrs["concatenated_from"]] == [3, 2]


def test_concat_refuses_one_store_or_an_existing_out_and_keeps_what_is_there(tmp_path, capsys):
    a = write_tiny_store(tmp_path / "a.zarr", n_episodes=2)
    out = tmp_path / "out.zarr"
    assert main(["dataset", "concat", str(a), str(a), "--out", str(out), "--quiet"]) == 0
    assert DatasetStore(out).n_episodes == 4
    capsys.readouterr()
    assert main(["dataset", "concat", str(a), str(a), str(a), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "already exists" in err and "\n" not in err
    assert DatasetStore(out).n_episodes == 4  # the store already written is kept
    assert main(["dataset", "concat", str(a), "--out", str(tmp_path / "one.zarr")]) == 2
    assert not (tmp_path / "one.zarr").exists()


def test_concat_carries_the_camera_gravity_only_when_every_store_has_it(tmp_path):
    a = write_tiny_store(tmp_path / "a.zarr", order=[0, 1], gravity=True)
    b = write_tiny_store(tmp_path / "b.zarr", order=[2], gravity=True)
    plain = write_tiny_store(tmp_path / "plain.zarr", order=[3])
    concat_stores([a, b], tmp_path / "ab.zarr", progress=False)
    joined = DatasetStore(tmp_path / "ab.zarr")
    assert joined.optional_keys == (GRAVITY_KEY,)
    np.testing.assert_array_equal(
        joined.episode(2, [GRAVITY_KEY])[GRAVITY_KEY],
        DatasetStore(b).episode(0, [GRAVITY_KEY])[GRAVITY_KEY],
    )
    concat_stores([a, plain], tmp_path / "mixed.zarr", progress=False)
    assert DatasetStore(tmp_path / "mixed.zarr").optional_keys == ()
