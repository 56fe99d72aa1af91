"""The one atomic-write helper every writer of the project uses."""

from __future__ import annotations

import pytest

from ma_offline_envs.data.files import atomic_path, unique_temporary, write_atomic


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "log.jsonl"
    write_atomic(target, "old\n")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half of the new")
        raise RuntimeError("killed mid-write")
    assert target.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["log.jsonl"]


def test_a_finished_write_replaces_the_file_and_creates_its_folder(tmp_path):
    target = tmp_path / "run" / "state.msgpack"
    write_atomic(target, b"\x00\x01")
    write_atomic(target, b"\x02")
    assert target.read_bytes() == b"\x02" and sorted(p.name for p in target.parent.iterdir()) == ["state.msgpack"]


def test_two_writers_of_one_file_never_share_a_temporary(tmp_path):
    target = tmp_path / "checkpoint.pt"
    assert unique_temporary(target) != unique_temporary(target)
    assert unique_temporary(target).parent == tmp_path
