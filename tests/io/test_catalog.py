"""The artifact catalog: every artifact named once, resolvable, and used by every stage."""

from __future__ import annotations

import re

import pytest

from capturekit.errors import ArtifactError
from capturekit.io import catalog
from capturekit.io.catalog import CATALOG, Root, undeclared, written_by
from capturekit.stages._common import record_stage
from capturekit.stages.run import STAGES
from tests.conftest import REPO, short


def test_names_and_paths_are_unique():
    names = [a.name for a in CATALOG]
    assert len(names) == len(set(names))
    paths = [(a.root, a.path) for a in CATALOG]
    assert len(paths) == len(set(paths))
    assert len(CATALOG) > 20


@pytest.mark.parametrize("art", CATALOG, ids=lambda a: a.name)
def test_reader_and_writer_resolve(art):
    for ref in (art.writer, art.reader):
        if ref is None:
            continue
        assert callable(catalog.resolve(ref))


def test_a_bad_reference_is_an_artifact_error():
    with pytest.raises(ArtifactError, match="no 'nope'"):
        catalog.resolve("capturekit.io.parquet:nope")
    with pytest.raises(ArtifactError, match="expected"):
        catalog.resolve("capturekit.io.parquet")
    with pytest.raises(ArtifactError, match="no reader"):
        catalog.REPORT_DIR.read_function()


def test_importing_the_catalog_imports_nothing_heavy():
    import subprocess
    import sys

    heavy = ("pyarrow", "rosbags", "cv2", "numpy")
    code = f"import sys, capturekit.io.catalog; print([m for m in {heavy!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_every_stage_declares_catalog_artifacts():
    for stage in STAGES:
        declared = {a.path for a in written_by(stage.name)}
        assert declared, stage.name
        assert set(stage.outputs) | set(stage.optional_outputs) == declared, stage.name
        for path in (*stage.inputs, *stage.optional_inputs):
            assert any(a.root is Root.RUN and a.path == path for a in CATALOG), path
            assert path not in declared, (stage.name, path)  # no stage reads its own output


def test_artifacts_inside_a_declared_folder_are_declared():
    assert undeclared("render", ["images", "png/frame00000_left_clean.png"]) == []
    assert undeclared("render", ["pngs/x.png", "truth.parquet"]) == ["pngs/x.png", "truth.parquet"]
    assert undeclared("report", ["report/index.html"]) == []
    assert undeclared("replay", ["scenario.toml"]) == ["scenario.toml"]


def test_record_stage_refuses_an_undeclared_artifact(tmp_path):
    (tmp_path / "scenario.toml").write_text("x")
    with pytest.raises(ArtifactError, match=r"'replay' recorded scenario.toml: not among"):
        record_stage(tmp_path, "replay", short(1.0), wall_time_s=0.0, artifacts=["scenario.toml"])
    assert not (tmp_path / "manifest.json").exists()


def _sources():
    yield from sorted((REPO / "capturekit" / "cli").glob("*.py"))
    yield from sorted((REPO / "capturekit" / "stages").glob("*.py"))


def _checked_in(art: catalog.Artifact, module: str) -> bool:
    """A campaign folder's names are checked in the campaign modules and the CLI only: the
    run report's own report.md is a file of the report folder, not the campaign's."""
    return art.root is not Root.CAMPAIGN or module.startswith("campaign") or module == "cli"


def _bare_names(module: str, text: str) -> list[str]:
    """Lines of a module's source that name a catalog artifact with a quoted literal."""
    patterns = []
    for art in CATALOG:
        if _checked_in(art, module):
            quoted = rf"""["']{re.escape(art.path)}["']"""
            patterns.append(re.compile(quoted if "." in art.path else rf"/\s*{quoted}"))
    return [
        f"{module}:{number}: {line.strip()}"
        for number, line in enumerate(text.splitlines(), 1)
        if any(p.search(line) for p in patterns)
    ]


def test_no_bare_artifact_name_left_in_stages_and_cli():
    """Files are named through io.catalog: a quoted artifact path (or a folder joined to a
    path) in a stage module or the CLI is a second definition of it."""
    found = [line for path in _sources() for line in _bare_names(path.stem, path.read_text())]
    assert found == []


def test_the_literal_check_finds_a_bare_name():
    text = 'truth, meta = read_truth(run_dir / "truth.parquet")\nfigs = run_dir / "figures"\n'
    assert len(_bare_names("render", text)) == 2
    assert _bare_names("report", 'out.bytes("report.md", page)') == []
    assert len(_bare_names("campaign_report", 'out / "report.md"')) == 1


def test_the_events_schema_is_the_typed_records():
    from capturekit.core.mission.events import EVENTS_SCHEMA

    assert catalog.EVENTS_JSON.schema_id == EVENTS_SCHEMA
