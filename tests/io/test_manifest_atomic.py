import json

import pytest

from capturekit.errors import RunFolderError
from capturekit.io.atomic import atomic_path, atomic_write_bytes, ensure_run_folder
from capturekit.io.manifest import record_stage, sha256_file


def test_manifest_records_checksums_of_files_and_folders(tmp_path):
    (tmp_path / "a.txt").write_text("hello")
    (tmp_path / "b.bag").mkdir()
    (tmp_path / "b.bag" / "x.mcap").write_bytes(b"123")
    m = record_stage(
        tmp_path,
        "simulate",
        scenario_name="s",
        scenario_sha256="ab",
        seed=4,
        wall_time_s=1.23456,
        artifacts=["a.txt", "b.bag"],
    )
    on_disk = json.loads((tmp_path / "manifest.json").read_text())
    assert on_disk == m
    arts = on_disk["stages"]["simulate"]["artifacts"]
    assert arts["a.txt"]["sha256"] == sha256_file(tmp_path / "a.txt")
    assert arts["b.bag/x.mcap"]["bytes"] == 3
    assert on_disk["seed"] == 4 and "numpy" in on_disk["versions"]
    record_stage(
        tmp_path,
        "other",
        scenario_name="s",
        scenario_sha256="ab",
        seed=4,
        wall_time_s=0.1,
        artifacts=[],
    )
    assert set(json.loads((tmp_path / "manifest.json").read_text())["stages"]) == {
        "simulate",
        "other",
    }


def test_failed_write_leaves_the_old_artifact(tmp_path):
    target = tmp_path / "t.bin"
    atomic_write_bytes(target, b"old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("killed")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["t.bin"]


def test_folder_replaced_whole(tmp_path):
    target = tmp_path / "x.bag"
    for content in (b"1", b"2"):
        with atomic_path(target) as tmp:
            tmp.mkdir()
            (tmp / "f").write_bytes(content)
    assert (target / "f").read_bytes() == b"2"
    assert [p.name for p in tmp_path.iterdir()] == ["x.bag"]


def test_unwritable_run_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(RunFolderError, match="run folder is not writable"):
        ensure_run_folder(blocker / "run")


def test_parquet_artifacts_get_a_content_hash_without_timings(tmp_path):
    import numpy as np

    from capturekit.core.mission.truth import ColumnSpec
    from capturekit.io.parquet import content_sha256, write_table

    specs = [
        ColumnSpec("x", "m", "value"),
        ColumnSpec("status", "", "s", "str"),
        ColumnSpec("ms_total", "ms", "wall-clock time"),
    ]

    def write(name, x, ms):
        cols = {
            "x": np.asarray(x, float),
            "status": np.array(["ok", "no"], object),
            "ms_total": np.asarray(ms, float),
        }
        write_table(tmp_path / name, cols, specs, "t/1", {"seed": 1})

    write("a.parquet", [1.0, 2.0], [0.5, 0.7])
    write("b.parquet", [1.0, 2.0], [9.5, 3.1])  # other timings
    write("c.parquet", [1.0, 2.5], [0.5, 0.7])  # another value
    a, b, c = (content_sha256(tmp_path / f"{n}.parquet") for n in "abc")
    assert a == b != c
    assert sha256_file(tmp_path / "a.parquet") != sha256_file(tmp_path / "b.parquet")
    m = record_stage(
        tmp_path,
        "s",
        scenario_name="s",
        scenario_sha256="ab",
        seed=1,
        wall_time_s=0.0,
        artifacts=["a.parquet"],
    )
    assert m["stages"]["s"]["artifacts"]["a.parquet"]["content_sha256"] == a


def test_update_stage_merges_into_an_entry(tmp_path):
    from capturekit.errors import ArtifactError
    from capturekit.io.manifest import read_manifest, update_stage

    record_stage(
        tmp_path,
        "s",
        scenario_name="s",
        scenario_sha256="ab",
        seed=1,
        wall_time_s=0.0,
        artifacts=[],
    )
    update_stage(tmp_path, "s", {"inputs": {"a": 1}})
    entry = read_manifest(tmp_path)["stages"]["s"]
    assert entry["inputs"] == {"a": 1} and "artifacts" in entry
    with pytest.raises(ArtifactError, match="no entry for stage 'other'"):
        update_stage(tmp_path, "other", {})


def test_recover_interrupted_removes_staging_and_restores_a_moved_folder(tmp_path):
    from capturekit.io.atomic import recover_interrupted

    (tmp_path / "keep.txt").write_text("k")
    (tmp_path / ".truth.parquet.tmp-0123abcd").write_bytes(b"half")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / ".x.png.tmp-deadbeef").write_bytes(b"half")
    staged = tmp_path / ".images.bag.tmp-89abcdef"
    staged.mkdir()
    (staged / "inner").write_bytes(b"new, unfinished")
    # Killed between moving the old bag aside and renaming the new one in:
    old = tmp_path / ".vision.bag.old-00000001"
    old.mkdir()
    (old / "f").write_bytes(b"previous")
    # An old copy whose replacement did arrive: only the leftover goes.
    (tmp_path / "truth.bag").mkdir()
    (tmp_path / ".truth.bag.old-00000002").mkdir()
    handled = recover_interrupted(tmp_path)
    assert len(handled) == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "keep.txt",
        "sub",
        "truth.bag",
        "vision.bag",
    ]
    assert (tmp_path / "vision.bag" / "f").read_bytes() == b"previous"
    assert list((tmp_path / "sub").iterdir()) == []
    assert recover_interrupted(tmp_path) == []
