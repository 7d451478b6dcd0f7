"""``readers.atomic``: an output set (files as bytes, folders such as ROS 2 bags from a callback)
goes in all or none: refused before anything is written, a rename failing in the middle puts
every earlier target back (a swapped bag too), and outputs get the mode ``open()`` would give."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
from conftest import files_in, no_temporaries

from certgrid.readers import InputError, atomic, recording


def old_bag(folder: Path) -> Path:
    """A ROS 2 bag as certgrid writes one, with old contents."""
    folder.mkdir()
    (folder / "metadata.yaml").write_text("old\n")
    (folder / f"{folder.name}.db3").write_text("old\n")
    return folder


def new_bag(target: str) -> None:
    os.mkdir(target)
    Path(target, "metadata.yaml").write_text("new\n")
    Path(target, os.path.basename(target) + ".mcap").write_text("new\n")


def snapshot(folder: Path) -> dict:
    """Every file under ``folder``: its text and mode."""
    return {
        str(p.relative_to(folder)): (p.read_text(), stat.S_IMODE(p.stat().st_mode))
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_a_failed_swap_puts_the_old_bag_back(tmp_path, monkeypatch):
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("old\n")
    (bag / "bag.db3").write_text("old\n")

    def writer(target):
        os.mkdir(target)
        Path(target, "metadata.yaml").write_text("new\n")

    real_replace = os.replace

    def replace(src, dst):
        if str(dst) == str(bag) and not str(src).endswith(".old"):  # the new bag into place
            raise OSError(28, "No space left on device")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(InputError, match="bag: cannot write \\(No space left on device\\)"):
        atomic.write_outputs([(str(bag), writer)], overwrite=True, replaceable=recording.bag_folder_problem)
    assert files_in(bag) == ["bag.db3", "metadata.yaml"] and (bag / "metadata.yaml").read_text() == "old\n"
    no_temporaries(tmp_path)


@pytest.mark.parametrize("first", ["file", "bag"])
def test_a_rename_failing_in_the_middle_of_a_set_leaves_every_earlier_target_as_it_was(tmp_path, monkeypatch, first):
    out = tmp_path / "out"
    out.mkdir()
    if first == "file":
        (out / "a.csv").write_text("old a\n")
        (out / "a.csv").chmod(0o640)
        outputs = [(str(out / "a.csv"), b"new a\n")]
    else:
        old_bag(out / "bag")
        outputs = [(str(out / "bag"), new_bag)]
    (out / "b.csv").write_text("old b\n")
    outputs += [(str(out / "b.csv"), b"new b\n"), (str(out / "c.csv"), b"new c\n")]
    before = snapshot(out)
    second = os.path.abspath(outputs[1][0])
    real_replace = os.replace
    calls = []

    def replace(src, dst):
        calls.append((str(src), str(dst)))
        if str(dst) == second and not str(src).endswith(".old"):  # the second output going in
            raise OSError(5, "Input/output error")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(InputError, match=r"b\.csv: cannot write \(Input/output error\)"):
        atomic.write_outputs(outputs, overwrite=True, replaceable=recording.bag_folder_problem)
    assert any(dst == os.path.abspath(outputs[0][0]) for _src, dst in calls)  # the first had gone in
    assert snapshot(out) == before  # ... and is back as it was, mode and all; c.csv never appeared
    assert sorted(os.listdir(out)) == sorted({"a.csv", "bag", "b.csv"} & {*os.listdir(out)})
    no_temporaries(out)
    # Without the fault the whole set goes in, and a replaced file keeps its mode.
    monkeypatch.setattr(os, "replace", real_replace)
    atomic.write_outputs(outputs, overwrite=True, replaceable=recording.bag_folder_problem)
    after = snapshot(out)
    assert after["b.csv"][0] == "new b\n" and after["c.csv"][0] == "new c\n"
    if first == "file":
        assert after["a.csv"] == ("new a\n", 0o640)
    else:
        assert sorted(os.listdir(out / "bag")) == ["bag.mcap", "metadata.yaml"]
    no_temporaries(out)


def test_atomic_outputs_refuse_before_writing_anything(tmp_path):
    (tmp_path / "keep.csv").write_text("mine\n")
    (tmp_path / "dir").mkdir()
    wrote = []
    writer = lambda p: wrote.append(p)  # noqa: E731 - never called
    for outputs, message in [
        ([(str(tmp_path / "new.csv"), b"x"), (str(tmp_path / "keep.csv"), b"y")], "keep.csv: already exists"),
        ([(str(tmp_path / "dir"), b"x")], "dir: is a folder; an output must be a file"),
        (
            [(str(tmp_path / "keep.csv" / "x.csv"), writer)],
            "cannot create the output folder: .*keep.csv is not a folder",
        ),
    ]:
        with pytest.raises(InputError, match=message):
            atomic.write_outputs(outputs, overwrite=False)
    with pytest.raises(InputError, match="dir: exists, and a folder output replaces nothing"):
        atomic.write_outputs([(str(tmp_path / "dir"), lambda p: os.mkdir(p))], overwrite=True)
    assert wrote == [] and sorted(os.listdir(tmp_path)) == ["dir", "keep.csv"]
    assert (tmp_path / "keep.csv").read_text() == "mine\n" and os.listdir(tmp_path / "dir") == []


def test_overwrite_never_replaces_a_read_only_file(tmp_path):
    """A data set's own picture, read-only, beside the log: refused even with overwrite (and as root)."""
    mine, theirs = tmp_path / "run.yaml", tmp_path / "run.png"
    mine.write_text("old\n")
    theirs.write_bytes(b"published")
    theirs.chmod(0o444)
    with pytest.raises(InputError, match=r"run.png: is read-only; overwrite replaces only files its owner may write"):
        atomic.write_outputs([(str(mine), b"new\n"), (str(theirs), b"x")], overwrite=True)
    assert mine.read_text() == "old\n" and theirs.read_bytes() == b"published"
    assert sorted(files_in(tmp_path)) == ["run.png", "run.yaml"]


def test_missing_folders_are_made_and_removed_again_if_the_set_fails(tmp_path, monkeypatch):
    target = tmp_path / "a" / "b" / "map.pgm"
    atomic.write_outputs([(str(target), b"P5")], overwrite=False)
    assert target.read_bytes() == b"P5"
    real_replace = os.replace

    def fail_second(src, dst):
        if str(dst).endswith("second.csv"):
            raise OSError(28, "No space left on device")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", fail_second)
    outputs = [(str(tmp_path / "new" / "deep" / "first.csv"), b"1"), (str(tmp_path / "new" / "second.csv"), b"2")]
    with pytest.raises(InputError, match="second.csv: cannot write .No space left on device"):
        atomic.write_outputs(outputs, overwrite=False)
    assert not (tmp_path / "new").exists()  # every folder the failed set made is gone


def test_atomic_outputs_get_the_mode_open_would_give(tmp_path):
    old = os.umask(0o027)
    try:
        atomic.write_outputs([(str(tmp_path / "f.csv"), b"x"), (str(tmp_path / "bag"), new_bag)], overwrite=False)
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "f.csv").stat().st_mode) == 0o640
    assert stat.S_IMODE((tmp_path / "bag").stat().st_mode) == 0o750


def age(path, when: float) -> None:
    """Set the time ``path`` and everything under it were last changed to ``when``."""
    for root, dirs, files in os.walk(path):
        for name in dirs + files:
            os.utime(os.path.join(root, name), (when, when), follow_symlinks=False)
    os.utime(path, (when, when), follow_symlinks=False)


def test_a_killed_runs_leftovers_go_with_the_next_write_and_nothing_else(tmp_path):
    """Leftovers named as a run stages them, older than this process, are removed (a target moved
    aside but not replaced is put back); a fresh one (a concurrent run's) and other dotfiles stay."""
    old = atomic.STARTED - 60
    staged_file = atomic._stage(str(tmp_path / "map.pgm"), b"half", 0o022).staged
    bag = atomic._stage(str(tmp_path / "run"), new_bag, 0o022)
    moved_aside = tmp_path / ".log.csv.abcd_123.old"  # a file target moved aside, its target gone
    moved_aside.write_text("mine\n")
    replaced = tmp_path / ".done.csv.zz99zz99.old"  # moved aside, then replaced: the new one is in place
    replaced.write_text("old\n")
    (tmp_path / "done.csv").write_text("new\n")
    for path in [staged_file, bag.folder, moved_aside, replaced]:
        age(path, old)
    fresh = atomic._stage(str(tmp_path / "other.pgm"), b"a concurrent run's", 0o022).staged
    writing = atomic._stage(str(tmp_path / "bag2"), new_bag, 0o022).folder  # its callback still writing inside
    os.utime(writing, (old, old))
    mine = {".hidden", ".x.tmp", ".notes.abcdefgh.txt", ".y.abc.tmp"}  # not named as certgrid names them
    for name in mine:
        (tmp_path / name).write_text("keep\n")
        os.utime(tmp_path / name, (old, old))

    atomic.write_outputs([(str(tmp_path / "map.pgm"), b"P5")], overwrite=False)

    assert set(os.listdir(tmp_path)) == mine | {
        "map.pgm",
        "log.csv",
        "done.csv",
        os.path.basename(fresh),
        os.path.basename(writing),
    }
    assert (tmp_path / "log.csv").read_text() == "mine\n" and (tmp_path / "done.csv").read_text() == "new\n"
    assert (tmp_path / "map.pgm").read_bytes() == b"P5"


def test_a_killed_bag_swap_puts_the_old_bag_back(tmp_path):
    bag = old_bag(tmp_path / "run")
    before = snapshot(bag)
    staged = atomic._stage(str(bag), new_bag, 0o022)
    os.replace(bag, staged.backup)  # killed here, between moving the old bag aside and renaming the new in
    age(staged.folder, atomic.STARTED - 60)
    assert atomic.sweep_leftovers(str(tmp_path)) == [os.path.basename(staged.folder)]
    assert os.listdir(tmp_path) == ["run"] and snapshot(bag) == before
