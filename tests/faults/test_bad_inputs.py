"""Bad inputs on copies of a small run folder: each is exit code 2, one line on stderr,
and every file of the run folder as it was (``python -m pytest tests/faults -rA`` lists
the outcomes)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.faults import mutations as mut
from tests.faults.conftest import IMPORT, SHORT, run_cli, snapshot

CAL, FRAMES, TRUTH, MANIFEST = (
    "calibration.json",
    "frames.parquet",
    "truth.parquet",
    "manifest.json",
)
MCAP = "images/images_0.mcap"
MEASURE = ("measure", "-q", *SHORT)
RENDER = ("render", "-q", *SHORT)
PICTURES = ("pictures", "-q", *SHORT)
BENCH = ("bench", "vision", "-q", "--run", "@", "--initial-seeds", "0", *SHORT)
REPORT = ("report", "-q")
MEASUREMENTS, EVENTS, CLOSED_LOOP = "measurements.parquet", "events.json", "closed_loop.parquet"
IMPORTED = ("--run", "@imported", "-q")  # a new run folder for import
SINGULAR_C = [[1, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1]]
RUN_FIRST = ("measure", "render", "replay", "simulate", "calibrate", "pictures", "report")
"""The commands given ``--run`` (the copy) where the case does not name its own."""


@dataclass(frozen=True)
class Case:
    name: str
    mutate: Callable[[Path], None] | None
    argv: tuple[str, ...]
    no_verify: bool = False  # also run with --no-verify (the content checks, not the SHA)


def _manifest_cases(stage: str, argv: tuple[str, ...]) -> list[Case]:
    bad = {
        "truncated": mut.truncate(MANIFEST),
        "list": mut.write_bytes(MANIFEST, b"[]"),
        "stages-list": mut.write_bytes(MANIFEST, b'{"stages": []}'),
        "not-utf8": mut.write_bytes(MANIFEST, b'{"stages": {"\xff\xfe": {}}}'),
        "empty": mut.write_bytes(MANIFEST, b""),
        "null": mut.write_bytes(MANIFEST, b"null"),
        "entry-number": mut.write_bytes(MANIFEST, b'{"stages": {"render": 5}}'),
        "artifact-no-sha": mut.write_bytes(
            MANIFEST, b'{"stages": {"render": {"artifacts": {"frames.parquet": 1}}}}'
        ),
    }
    return [Case(f"{stage}-manifest-{k}", m, argv) for k, m in bad.items()]


CASES: list[Case] = [
    *_manifest_cases("measure", MEASURE),
    *_manifest_cases("render", RENDER),
    # frames.parquet -> measure
    Case("frames-column-dropped", mut.drop_column(FRAMES, "stamp_ns"), MEASURE, True),
    Case("frames-column-renamed", mut.rename_column(FRAMES, "r1_r2_position_x"), MEASURE, True),
    Case("frames-column-retyped", mut.retype_column(FRAMES, "time"), MEASURE, True),
    Case("frames-nan", mut.set_value(FRAMES, "target_quat_w", float("nan")), MEASURE, True),
    Case("frames-inf", mut.set_value(FRAMES, "base_position_x", float("inf")), MEASURE, True),
    Case("frames-truncated", mut.truncate(FRAMES), MEASURE, True),
    Case("frames-garbage", mut.write_bytes(FRAMES, b"PAR1 not parquet"), MEASURE, True),
    Case(
        "frames-meta-not-json", mut.table_meta(FRAMES, b"capturekit.meta", b"{oops"), MEASURE, True
    ),
    Case("frames-meta-list", mut.table_meta(FRAMES, b"capturekit.meta", b"[1]"), MEASURE, True),
    Case(
        "frames-schema-other",
        mut.table_meta(FRAMES, b"capturekit.schema", b"capturekit.truth/1"),
        MEASURE,
        True,
    ),
    Case("frames-empty", mut.empty_table(FRAMES), MEASURE, True),
    Case("frames-missing", mut.remove(FRAMES), MEASURE, True),
    # truth.parquet -> render
    Case("truth-column-dropped", mut.drop_column(TRUTH, "time"), RENDER, True),
    Case("truth-column-renamed", mut.rename_column(TRUTH, "target_quat_x"), RENDER, True),
    Case("truth-column-retyped", mut.retype_column(TRUTH, "base_position_z"), RENDER, True),
    Case("truth-nan", mut.set_value(TRUTH, "target_position_x", float("nan")), RENDER, True),
    Case("truth-inf", mut.set_value(TRUTH, "joint_angle_1", float("-inf")), RENDER, True),
    Case("truth-truncated", mut.truncate(TRUTH), RENDER, True),
    Case("truth-meta-not-json", mut.table_meta(TRUTH, b"capturekit.meta", b"\xff"), RENDER, True),
    Case("truth-missing", mut.remove(TRUTH), RENDER, True),
    # calibration.json -> measure
    Case(
        "calibration-singular-K",
        mut.set_key(CAL, "intrinsics.left.K", [[0] * 3] * 3),
        MEASURE,
        True,
    ),
    Case(
        "calibration-singular-C",
        mut.set_key(CAL, "C_R", [[1, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1]]),
        MEASURE,
        True,
    ),
    Case("calibration-nan", mut.write_bytes(CAL, b'{"C_L": NaN}'), MEASURE, True),
    Case("calibration-not-utf8", mut.write_bytes(CAL, b"{\xff}"), MEASURE, True),
    Case("calibration-not-json", mut.truncate(CAL), MEASURE, True),
    Case("calibration-list", mut.write_bytes(CAL, b"[]"), MEASURE, True),
    Case("calibration-missing-key", mut.delete_key(CAL, "C_L"), MEASURE, True),
    Case("calibration-string", mut.set_key(CAL, "reprojection.left_rms_px", "0.1"), MEASURE, True),
    Case(
        "calibration-not-normalized",
        mut.set_key(CAL, "C_L", [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]),
        MEASURE,
        True,
    ),
    Case(
        "calibration-not-rigid",
        mut.set_key(
            CAL,
            "extrinsics.T_r1_from_left",
            [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
        ),
        MEASURE,
        True,
    ),
    Case("calibration-missing", mut.remove(CAL), MEASURE, True),
    # images/ -> measure
    Case("images-pixels-flipped", mut.flip_bytes(MCAP), MEASURE),
    Case("images-record-length", mut.mcap_record_length(MCAP), MEASURE, True),
    Case("images-truncated", mut.truncate(MCAP, 0.3), MEASURE, True),
    Case(
        "images-metadata-garbage",
        mut.write_bytes("images/metadata.yaml", b": : ["),
        MEASURE,
        True,
    ),
    Case("images-stray-file", mut.add_file("images/extra.mcap", b"x"), MEASURE),
    Case("images-missing", mut.remove("images"), MEASURE, True),
    # the command line
    Case("algorithm-not-a-class", None, (*MEASURE, "--algorithm", "builtins:dict")),
    Case("algorithm-not-callable", None, (*MEASURE, "--algorithm", "math:pi")),
    Case("algorithm-unknown", None, (*MEASURE, "--algorithm", "nope")),
    Case("algorithm-no-module", None, (*MEASURE, "--algorithm", "no_such_module:X")),
    Case("set-unknown-key", None, ("measure", "-q", "--set", "simulation.nope=1")),
    Case("set-bad-value", None, ("measure", "-q", "--set", "simulation.duration_s=[")),
    Case("set-out-of-range", None, ("render", "-q", "--set", "simulation.duration_s=-1")),
    Case("usage-unknown-option", None, ("measure", "--bogus")),
    Case("usage-unknown-command", None, ("measur",)),
    Case("usage-bad-int", None, ("render", "--workers", "many")),
    Case("usage-bad-choice", None, ("replay", "--sensing", "psychic")),
    Case("png-out-of-range", None, (*RENDER, "--png", "0,999")),
    Case(
        "simulate-too-many-steps",
        None,
        (
            "simulate",
            "-q",
            "--set",
            "simulation.duration_s=3600",
            "--set",
            "simulation.control_rate_hz=5000",
        ),
    ),
    Case("run-folder-is-a-file", None, ("measure", "-q", "--run", "@calibration.json/sub")),
    Case(
        "bench-vision-run-folder-is-a-file",
        None,
        ("bench", "vision", "-q", "--run", "@calibration.json/sub"),
    ),
]


def _staged_stage_cases() -> list[Case]:
    """pictures, bench vision and report: their inputs checked before any work."""
    return [
        Case("pictures-manifest-truncated", mut.truncate(MANIFEST), PICTURES),
        Case("pictures-frames-column-dropped", mut.drop_column(FRAMES, "stamp_ns"), PICTURES, True),
        Case(  # frame 8: read past the damaged chunk
            "pictures-images-record-length",
            mut.mcap_record_length(MCAP),
            (*PICTURES, "--frame", "8"),
            True,
        ),
        Case(
            "pictures-calibration-singular-C", mut.set_key(CAL, "C_R", SINGULAR_C), PICTURES, True
        ),
        Case("pictures-frame-out-of-range", None, (*PICTURES, "--frame", "99")),
        Case("bench-vision-manifest-list", mut.write_bytes(MANIFEST, b"[]"), BENCH),
        Case(
            "bench-vision-frames-column-renamed",
            mut.rename_column(FRAMES, "r1_r2_position_x"),
            BENCH,
            True,
        ),
        Case("bench-vision-images-truncated", mut.truncate(MCAP, 0.3), BENCH, True),
        Case("bench-vision-calibration-nan", mut.write_bytes(CAL, b'{"C_L": NaN}'), BENCH, True),
        Case("bench-vision-algorithm-unknown", None, (*BENCH, "--algorithm", "nope")),
        Case("report-manifest-not-utf8", mut.write_bytes(MANIFEST, b"\xff"), REPORT),
        Case(
            "report-measurements-column-dropped",
            mut.drop_column(MEASUREMENTS, "status"),
            REPORT,
            True,
        ),
        Case(
            "report-measurements-meta-not-json",
            mut.table_meta(MEASUREMENTS, b"capturekit.meta", b"{oops"),
            REPORT,
            True,
        ),
        Case("report-truth-truncated", mut.truncate(TRUTH), REPORT, True),
        Case("report-scenario-not-toml", mut.write_bytes("scenario.toml", b"[[["), REPORT, True),
        Case("report-figures-stray-file", mut.add_file("figures/extra.png", b"x"), REPORT),
        Case("report-events-not-utf8", mut.write_bytes(EVENTS, b'{"\xff": 1}'), REPORT, True),
        Case("report-events-string", mut.events_with("propellant_kg", "0.1"), REPORT, True),
        Case("report-closed-loop-garbage", mut.write_bytes(CLOSED_LOOP, b"PAR1 no"), REPORT, True),
        Case("report-run-folder-is-a-file", None, (*REPORT, "--run", "@calibration.json/sub")),
    ]


def _import_cases() -> list[Case]:
    """import: the recording, its topics, the calibration and the run folder checked
    before any work; a run folder made by import is not simulated over."""
    recording, left = 1, 3  # positions in IMPORT
    no_info = IMPORT[:6]
    with_imported = mut.imported()
    return [
        Case(
            "import-recording-missing", None, (*IMPORT[:recording], "@nope", *IMPORT[2:], *IMPORTED)
        ),
        Case(
            "import-topic-missing", None, (*IMPORT[:left], "/nope", *IMPORT[left + 1 :], *IMPORTED)
        ),
        Case("import-no-calibration", None, (*no_info, *IMPORTED)),
        Case(
            "import-calibration-singular",
            mut.set_key(CAL, "C_R", SINGULAR_C),
            (*no_info, "--calibration", "@calibration.json", *IMPORTED),
        ),
        Case("import-recording-damaged", mut.mcap_record_length(MCAP), (*IMPORT, *IMPORTED)),
        Case("import-run-folder-is-a-file", None, (*IMPORT, "--run", "@calibration.json/sub")),
        Case(
            "import-manifest-truncated",
            mut.both(with_imported, mut.truncate("imported/manifest.json")),
            (*IMPORT, *IMPORTED),
        ),
        Case("imported-simulate", with_imported, ("simulate", "-q", "--run", "@imported")),
        Case("imported-calibrate", with_imported, ("calibrate", "-q", "--run", "@imported")),
        Case("imported-render", with_imported, ("render", "-q", "--run", "@imported")),
    ]


def _scenario_cases() -> list[Case]:
    return [
        Case("scenario-missing", None, (*MEASURE, "--scenario", "no/such.toml")),
        Case(
            "scenario-not-toml",
            mut.write_bytes("bad.toml", b"[[["),
            (*MEASURE, "--scenario", "@bad.toml"),
        ),
        Case(
            "scenario-not-utf8",
            mut.write_bytes("bad.toml", b"a = '\xff'"),
            (*MEASURE, "--scenario", "@bad.toml"),
        ),
    ]


CASES += _scenario_cases() + _staged_stage_cases() + _import_cases()
PARAMS = [pytest.param(c, False, id=c.name) for c in CASES] + [
    pytest.param(c, True, id=f"{c.name}-no-verify") for c in CASES if c.no_verify
]


def command_line(case: Case, run: Path, no_verify: bool) -> list[str]:
    """The case's command on the copy ``run`` (``@`` in its arguments stands for it)."""
    argv = [a.replace("@", f"{run}/") for a in case.argv]
    if "--run" not in argv and argv[0] in RUN_FIRST:
        argv[1:1] = ["--run", str(run)]
    return [*(["--no-verify"] if no_verify else []), *argv]


@pytest.mark.parametrize(("case", "no_verify"), PARAMS)
def test_bad_input_is_one_line_exit_2_and_changes_nothing(
    case: Case, no_verify: bool, run_copy: Path
) -> None:
    if case.mutate is not None:
        case.mutate(run_copy)
    before = snapshot(run_copy)
    code, err = run_cli(*command_line(case, run_copy, no_verify))
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("capturekit: error: "), err
    assert snapshot(run_copy) == before


def test_at_least_sixty_cases() -> None:
    assert len(PARAMS) >= 60


def test_no_verify_ends_with_its_command(run_copy: Path) -> None:
    """--no-verify skips the SHA-256 check of that command only, also in-process."""
    mut.flip_bytes(FRAMES, at=0.99, count=1)(run_copy)  # in the footer: still a table?
    code, err = run_cli("measure", "--run", str(run_copy), *MEASURE[1:])
    assert code == 2 and "SHA-256 differs" in err
    from capturekit.io.verify import verification_enabled

    run_cli("--no-verify", "measure", "--run", str(run_copy), *MEASURE[1:])
    assert verification_enabled()
