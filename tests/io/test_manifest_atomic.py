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
