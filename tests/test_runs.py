"""Run folders and staged folders: one meaning of exist_ok, and nothing half-written."""

from __future__ import annotations

import pytest

from vswarm_train.runs import run_folder, staged_folder


def test_run_folder_counts_up_unless_exist_ok(tmp_path):
    assert run_folder(tmp_path, "exp") == tmp_path / "exp"
    (tmp_path / "exp").mkdir()
    (tmp_path / "exp2").mkdir()
    assert run_folder(tmp_path, "exp") == tmp_path / "exp3"
    assert run_folder(tmp_path, "exp", exist_ok=True) == tmp_path / "exp"


def test_staged_folder_replaces_only_on_success(tmp_path):
    final = tmp_path / "out"
    final.mkdir()
    (final / "old.txt").write_text("old")
    with pytest.raises(RuntimeError, match="half way"), staged_folder(final) as tmp:
        assert tmp.name.startswith(".tmp-out-") and tmp.parent == tmp_path
        (tmp / "new.txt").write_text("new")
        raise RuntimeError("half way")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temporary left
    assert [p.name for p in final.iterdir()] == ["old.txt"]  # the earlier folder is untouched
    with staged_folder(final) as tmp:
        (tmp / "new.txt").write_text("new")
        assert not (final / "new.txt").exists()  # nothing appears before the block ends
    assert [p.name for p in final.iterdir()] == ["new.txt"]
    moved = []
    with staged_folder(tmp_path / "flight", place=lambda t: moved.append(sorted(t.iterdir()))) as t:
        (t / "a").write_text("a")
    assert [p.name for p in moved[0]] == ["a"] and not (tmp_path / "flight").exists()
