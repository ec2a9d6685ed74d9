"""core.atomic: outputs appear whole or not at all, and a failure leaves no temporary behind."""
from __future__ import annotations

import pytest

from acesel_ros.core.atomic import atomic_dir, atomic_path, write_bytes_atomic, write_text_atomic
from acesel_ros.core.errors import InputError


def test_write_replaces_whole_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "sub" / "a.txt"
    write_text_atomic(target, "first")
    write_bytes_atomic(target, b"second")
    assert target.read_bytes() == b"second"
    assert sorted(p.name for p in target.parent.iterdir()) == ["a.txt"]


def test_failed_writer_keeps_the_old_file(tmp_path):
    target = tmp_path / "a.png"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            assert tmp.suffix == ".png" and tmp.parent == tmp_path
            tmp.write_bytes(b"half")
            raise RuntimeError("writer failed")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.png"]


def test_a_writer_that_writes_nothing_is_an_error(tmp_path):
    with pytest.raises(OSError, match="no file"):
        with atomic_path(tmp_path / "a.npy"):
            pass
    assert list(tmp_path.iterdir()) == []


def test_directory_target_is_refused(tmp_path):
    with pytest.raises(InputError, match="is a directory"):
        write_text_atomic(tmp_path, "x")


def test_atomic_dir_new_replace_and_failure(tmp_path):
    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        (tmp / "f").write_text("1")
    assert (out / "f").read_text() == "1"
    with pytest.raises(InputError, match="already exists"):
        with atomic_dir(out):
            pass
    with pytest.raises(KeyboardInterrupt):
        with atomic_dir(out, replace=True) as tmp:
            (tmp / "g").write_text("2")
            raise KeyboardInterrupt
    assert [p.name for p in out.iterdir()] == ["f"]  # the old folder, untouched
    with atomic_dir(out, replace=True) as tmp:
        (tmp / "g").write_text("2")
    assert [p.name for p in out.iterdir()] == ["g"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
