import pytest

from hannes_imitation.folders import (
    file_written_atomically,
    write_folder_atomically,
    write_text_atomically,
)


def test_a_folder_is_replaced_whole_and_kept_files_carry_over(tmp_path):
    path = tmp_path / "sub" / "artefact"
    with write_folder_atomically(path) as folder:
        (folder / "weights").write_text("old")
        (folder / "history").write_text("kept")
    with write_folder_atomically(path, keep=("history", "absent")) as folder:
        assert not any(folder.iterdir())
        (folder / "weights").write_text("new")
    assert sorted(p.name for p in path.iterdir()) == ["history", "weights"]
    assert (path / "weights").read_text() == "new"
    assert (path / "history").read_text() == "kept"
    assert [p.name for p in path.parent.iterdir()] == ["artefact"]  # no staging or trash left


def test_a_failed_write_leaves_the_old_folder_and_a_file_can_be_replaced(tmp_path):
    path = tmp_path / "artefact"
    path.write_text("a file")
    with pytest.raises(RuntimeError), write_folder_atomically(path) as folder:
        (folder / "half").write_text("written")
        raise RuntimeError("killed half way")
    assert path.read_text() == "a file"
    with write_folder_atomically(path, create=False) as folder:
        assert not folder.exists()
        folder.mkdir()
    assert path.is_dir()
    assert [p.name for p in tmp_path.iterdir()] == ["artefact"]


def test_a_file_is_replaced_whole_and_a_failed_write_keeps_the_old_one(tmp_path):
    path = tmp_path / "sub" / "state.pt"
    write_text_atomically(path, "old")
    with pytest.raises(RuntimeError), file_written_atomically(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed half way")
    assert path.read_text() == "old"
    with file_written_atomically(path) as tmp:
        tmp.write_bytes(b"new")
    assert path.read_text() == "new"
    assert [p.name for p in path.parent.iterdir()] == ["state.pt"]  # no temporary left
