"""Atomic writes keep the previous file on failure and leave no temporary files."""
import pytest

from gmmkvs_ros.data.fileio import atomic_path, atomic_write_bytes, atomic_write_text


def test_write_replaces_and_leaves_no_temporary(tmp_path):
    dest = tmp_path / "sub" / "model.npz"
    atomic_write_bytes(dest, b"first")
    atomic_write_text(dest, "second")
    assert dest.read_text() == "second"
    assert sorted(p.name for p in dest.parent.iterdir()) == ["model.npz"]


def test_failure_inside_the_block_keeps_the_old_file(tmp_path):
    dest = tmp_path / "plot.png"
    dest.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(dest, suffix=".png") as tmp:
            assert tmp.parent == tmp_path and tmp.suffix == ".png"
            tmp.write_bytes(b"half-written")
            raise RuntimeError("writer crashed")
    assert dest.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["plot.png"]


def test_unwritable_destination_raises_oserror(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(OSError):
        atomic_write_bytes(blocker / "model.npz", b"data")
    assert blocker.read_text() == "x"
