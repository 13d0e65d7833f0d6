"""Atomic file and directory writes (nets.atomic_*): nothing half-written is ever seen or left."""

import pytest

from chunkrl.nets import atomic_dir


def test_atomic_dir_moves_a_complete_build_in_and_leaves_the_old_one_on_failure(tmp_path):
    dest = tmp_path / "bundle"
    with atomic_dir(dest) as d:
        (d / "a.txt").write_text("one")
        assert not dest.exists()  # readers never see a partial directory
    assert (dest / "a.txt").read_text() == "one"
    with pytest.raises(RuntimeError):
        with atomic_dir(dest) as d:
            (d / "a.txt").write_text("two, half done")
            raise RuntimeError("build failed")
    assert (dest / "a.txt").read_text() == "one"  # the old one stays
    with atomic_dir(dest) as d:
        (d / "b.txt").write_text("three")
    assert sorted(p.name for p in dest.iterdir()) == ["b.txt"]  # replaced whole, not merged
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle"]  # no partial or old copies left
    assert oct(dest.stat().st_mode & 0o777) == "0o755"
