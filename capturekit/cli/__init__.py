"""The ``capturekit`` command line: parse, build a typed config, call one stage function.

Heavy libraries (DART, OpenCV, Arrow) are imported inside the stages, so ``--help`` is
instant. Every ``CaptureKitError`` becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import functools
import logging
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import click

from capturekit import __version__
from capturekit.errors import CaptureKitError
from capturekit.io import catalog

if TYPE_CHECKING:
    from capturekit.core.config.scenario import Scenario

F = TypeVar("F", bound=Callable[..., Any])

DEFAULT_RUN = Path("data/runs/paper2010")


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _error(message: str) -> None:
    click.echo(f"capturekit: error: {_one_line(message)}", err=True)


class _Group(click.Group):
    """Turns capturekit's own errors, undecodable or unreadable files and click's usage
    errors into one line on stderr and exit code 2."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except CaptureKitError as exc:
            _error(str(exc))
        except UnicodeError as exc:
            _error(f"a file is not UTF-8 text ({exc})")
        except OSError as exc:
            where = exc.filename or "a file"
            _error(f"{where}: {exc.strerror or exc}")
        ctx.exit(2)

    def main(self, *args: Any, **kwargs: Any) -> Any:
        kwargs["standalone_mode"] = False
        try:
            code = super().main(*args, **kwargs)
        except click.UsageError as exc:
            hint = f" (see '{exc.ctx.command_path} --help')" if exc.ctx is not None else ""
            _error(f"{exc.format_message()}{hint}")
            sys.exit(exc.exit_code)
        except click.ClickException as exc:
            _error(exc.format_message())
            sys.exit(exc.exit_code)
        except click.Abort:
            _error("aborted")
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)


def _logging(quiet: bool) -> None:
    # capturekit's own progress at INFO; other libraries' INFO chatter (numexpr's "NumExpr
    # defaulting to N threads", …) stays off stderr: only their warnings come through.
    logging.basicConfig(
        level=logging.WARNING,
        format="capturekit: %(message)s",
        stream=sys.stderr,
        force=True,
    )
    logging.getLogger("capturekit").setLevel(logging.WARNING if quiet else logging.INFO)


def scenario_options(func: F) -> F:
    """--scenario, --set and --quiet, shared by every stage."""
    func = click.option("--quiet", "-q", is_flag=True, help="No progress bar, warnings only.")(func)
    func = click.option(
        "--set",
        "overrides",
        multiple=True,
        metavar="KEY=VALUE",
        help="Override a scenario value (TOML-typed), e.g. --set scenario.seed=7. Repeatable.",
    )(func)
    func = click.option(
        "--scenario",
        "scenario_path",
        type=click.Path(path_type=Path, dir_okay=False),
        default=None,
        help="Scenario TOML (default: pipelines/paper2010.toml, the paper's case).",
    )(func)
    return func


def run_option(func: F) -> F:
    return click.option(
        "--run",
        "run_dir",
        type=click.Path(path_type=Path, file_okay=False),
        default=DEFAULT_RUN,
        show_default=True,
        help="Run folder that holds the artifacts.",
    )(func)


def stage_command(
    group: click.Group,
    name: str | None = None,
    *,
    run_folder: bool = True,
    extra_overrides: Callable[[Mapping[str, Any]], tuple[str, ...]] | None = None,
) -> Callable[[Callable[..., None]], click.Command]:
    """A stage's command: --run (with ``run_folder``), --scenario, --set and --quiet.

    The function gets the loaded ``scenario`` (the file, the --set overrides, then
    ``extra_overrides`` of the command's own options) in place of --scenario and --set,
    ``quiet``, and its own options; logging is set up before the scenario is read.
    """

    def decorate(func: Callable[..., None]) -> click.Command:
        @functools.wraps(func)
        def command(
            scenario_path: Path | None, overrides: tuple[str, ...], quiet: bool, **options: Any
        ) -> None:
            from capturekit.io.scenario_file import load_scenario

            _logging(quiet)
            extra = extra_overrides(options) if extra_overrides else ()
            func(load_scenario(scenario_path, (*overrides, *extra)), quiet=quiet, **options)

        wrapped = scenario_options(command)
        return group.command(name)(run_option(wrapped) if run_folder else wrapped)

    return decorate


def _paper_closed_loop(key: str) -> float:
    """A time the paper publishes for the closed loop (``io.published``)."""
    from capturekit.io.published import read_published

    return float(read_published()["closed_loop"][key])


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="capturekit")
@click.option(
    "--no-verify",
    is_flag=True,
    help="Use input artifacts without comparing them with the manifest's SHA-256.",
)
def main(no_verify: bool) -> None:
    """Rendezvous with and robotic capture of a non-cooperative satellite (Xu et al. 2010)."""
    import os

    from capturekit.io.verify import NO_VERIFY_ENV

    if no_verify:
        # Read by the stages and their child processes; restored when the command ends, so
        # that a command run in-process (tests, notebooks) does not leak it to the next.
        previous = os.environ.get(NO_VERIFY_ENV)
        os.environ[NO_VERIFY_ENV] = "1"

        def restore() -> None:
            if previous is None:
                os.environ.pop(NO_VERIFY_ENV, None)
            else:
                os.environ[NO_VERIFY_ENV] = previous

        click.get_current_context().call_on_close(restore)


@stage_command(main)
def simulate(scenario: Scenario, quiet: bool, run_dir: Path) -> None:
    """DART ground truth of the approach: truth.parquet, truth.bag, manifest.json."""
    from capturekit.stages.simulate import SimulateConfig
    from capturekit.stages.simulate import simulate as run_simulate

    result = run_simulate(SimulateConfig(scenario, run_dir, quiet))
    click.echo(
        f"simulate: {result.steps} steps, {result.end_time_s:.2f} s simulated in "
        f"{result.wall_time_s:.1f} s -> {result.truth_path}, {result.bag_path}"
    )


@stage_command(main)
def calibrate(scenario: Scenario, quiet: bool, run_dir: Path) -> None:
    """Calibrate the base stereo pair on rendered 7×7 marker arrays: calibration.json."""
    from capturekit.stages.calibrate import CalibrateConfig
    from capturekit.stages.calibrate import calibrate as run_calibrate

    result = run_calibrate(CalibrateConfig(scenario, run_dir, quiet))
    cal = result.calibration
    click.echo(
        f"calibrate: {result.views_used} views, reprojection RMS {cal.left_rms_px:.3f} / "
        f"{cal.right_rms_px:.3f} px (left / right) -> {result.calibration_path}"
    )


@stage_command(main)
@click.option(
    "--algorithm",
    default="subpixel",
    show_default=True,
    help="Registered algorithm (paper, subpixel) or package.module:Class.",
)
def measure(scenario: Scenario, quiet: bool, run_dir: Path, algorithm: str) -> None:
    """Pose extraction on images.bag: measurements.parquet, vision.bag."""
    from capturekit.stages.measure import MeasureConfig
    from capturekit.stages.measure import measure as run_measure

    result = run_measure(MeasureConfig(scenario, run_dir, algorithm, quiet))
    click.echo(
        f"measure: {result.algorithm}, {result.ok}/{result.frames} frames ok, "
        f"{result.ms_per_frame:.2f} ms per stereo pair "
        f"-> {catalog.MEASUREMENTS_PARQUET.under(run_dir)}"
    )


def _topic_pair(value: str | None, option: str) -> tuple[str, str] | None:
    if value is None:
        return None
    parts = [p.strip() for p in value.split(",")]
    if len(parts) != 2 or not all(parts):
        raise click.BadParameter(f"expected LEFT,RIGHT topics, got {value!r}", param_hint=option)
    return parts[0], parts[1]


@main.group(cls=_Group)
def export() -> None:
    """Write capturekit's models in the robotics ecosystem's formats."""


@stage_command(export, "urdf", run_folder=False)
@click.option(
    "--out",
    type=click.Path(path_type=Path, file_okay=False),
    default=DEFAULT_RUN,
    show_default=True,
    help="Folder for chaser.urdf and target.urdf.",
)
def export_urdf(scenario: Scenario, quiet: bool, out: Path) -> None:
    """URDF of the chaser and the target, from the model DART simulates."""
    from capturekit.stages.export import ExportUrdfConfig
    from capturekit.stages.export import export_urdf as run_export

    result = run_export(ExportUrdfConfig(scenario, out))
    click.echo(f"export urdf: -> {result.chaser}, {result.target}")


@stage_command(main, "import")
@click.argument("recording", type=click.Path(path_type=Path))
@click.option("--left", required=True, help="Topic of the left images (sensor_msgs/Image).")
@click.option("--right", required=True, help="Topic of the right images.")
@click.option(
    "--camera-info",
    "camera_info",
    default=None,
    metavar="LEFT,RIGHT",
    help="CameraInfo topics of the two cameras: the calibration (else --calibration).",
)
@click.option(
    "--calibration",
    "calibration",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="A capturekit calibration.json to use instead of camera_info.",
)
@click.option(
    "--truth", default=None, help="Optional ground-truth pose topic: Σ_R2 in Σ_R1 (PoseStamped)."
)
@click.option(
    "--max-skew-ms",
    type=click.FloatRange(min=0.0),
    default=1.0,
    show_default=True,
    help="Largest stamp difference of a left and a right image paired.",
)
def import_command(
    scenario: Scenario,
    quiet: bool,
    run_dir: Path,
    recording: Path,
    left: str,
    right: str,
    camera_info: str | None,
    calibration: Path | None,
    truth: str | None,
    max_skew_ms: float,
) -> None:
    """A stereo recording (ROS 1 .bag or ROS 2 folder) as a run folder: images,
    frames.parquet, calibration.json; then measure, bench vision and report run on it."""
    from capturekit.io.recording import StereoTopics
    from capturekit.stages.import_recording import ImportConfig, import_recording

    left_info, right_info = _topic_pair(camera_info, "--camera-info") or (None, None)
    topics = StereoTopics(left, right, left_info, right_info, truth)
    result = import_recording(
        ImportConfig(scenario, run_dir, recording, topics, calibration, max_skew_ms, quiet)
    )
    click.echo(
        f"import: {result.pairs} stereo pairs from {recording}, epoch {result.epoch_utc}"
        f"{', with ground truth' if result.with_truth else ''} -> "
        f"{catalog.IMAGES_BAG.under(run_dir)}"
    )


@stage_command(main)
@click.option(
    "--sensing",
    type=click.Choice(["vision", "truth", "recorded"]),
    default="vision",
    show_default=True,
    help="vision: render and measure in the loop; truth: ideal poses; recorded: a recorded "
    "run's measurement errors (measurements.parquet of --recorded-run).",
)
@click.option(
    "--algorithm",
    default="subpixel",
    show_default=True,
    help="Vision algorithm (--sensing vision).",
)
@click.option(
    "--latency-compensation/--no-latency-compensation",
    default=None,
    help="Fuse delayed poses at their image time (default: the scenario's navigation setting).",
)
@click.option(
    "--recorded-run",
    type=click.Path(path_type=Path, file_okay=False, exists=True),
    default=None,
    help="Run folder with measurements.parquet and frames.parquet (default: --run).",
)
@click.option(
    "--planner",
    type=click.Choice(["cpc", "separated", "free_floating"]),
    default=None,
    help="Capture planner (default: the scenario's capture.planner).",
)
@click.option(
    "--capture/--no-capture", default=True, help="Go on to the capture once at the desired pose."
)
@click.option(
    "--bag/--no-bag",
    default=True,
    help="Write closed_loop.bag (--no-bag: the table and events.json only, faster).",
)
def replay(
    scenario: Scenario,
    quiet: bool,
    run_dir: Path,
    sensing: str,
    algorithm: str,
    latency_compensation: bool | None,
    recorded_run: Path | None,
    planner: str | None,
    capture: bool,
    bag: bool,
) -> None:
    """Closed-loop GNC on the chaser's own measurements: closed_loop.parquet, .bag, events.json."""
    from capturekit.core.config.scenario import PlannerKind
    from capturekit.stages.replay import ReplayConfig, parse_sensing
    from capturekit.stages.replay import replay as run_replay

    config = ReplayConfig(
        scenario,
        run_dir,
        sensing=parse_sensing(sensing),
        algorithm=algorithm,
        latency_compensation=latency_compensation,
        recorded_run=recorded_run,
        planner=PlannerKind(planner) if planner else None,
        capture=capture,
        write_bag=bag,
        quiet=quiet,
    )
    ev = run_replay(config).events
    reached, captured, overall = ev.reached_desired_pose_s, ev.captured_s, ev.tracking.overall
    paper_reached = _paper_closed_loop("reached_desired_pose_s")
    paper_captured = _paper_closed_loop("captured_s")
    click.echo(
        f"replay: {sensing}, desired pose "
        + (
            f"reached at {reached:.2f} s (paper: {paper_reached:g} s)"
            if reached is not None
            else "not reached"
        )
        + (
            f", captured at {captured:.2f} s (paper: {paper_captured:g} s)"
            if captured is not None
            else (f", not captured ({ev.failure_reason})" if capture else "")
        )
        + f", tracking max {1e3 * (overall.position_max_m or float('nan')):.1f} mm / "
        f"{overall.attitude_max_deg or float('nan'):.2f} deg, "
        f"propellant {ev.propellant_kg:.3f} kg, {ev.realtime_factor or float('nan'):.1f}x "
        "real time "
        f"-> {catalog.EVENTS_JSON.under(run_dir)}"
    )


@stage_command(main)
@click.option(
    "--frame", type=click.IntRange(min=0), default=0, show_default=True, help="Frame of images.bag."
)
@click.option("--side", type=click.Choice(["left", "right"]), default="left", show_default=True)
def pictures(scenario: Scenario, quiet: bool, run_dir: Path, frame: int, side: str) -> None:
    """Pictures of the paper's vision steps for one frame (Figs. 8–12): DIR/figures/."""
    from capturekit.stages.pictures import StepPicturesConfig, step_pictures

    result = step_pictures(StepPicturesConfig(scenario, run_dir, frame, side))
    click.echo(f"pictures: {len(result.paths)} files -> {catalog.FIGURES_DIR.under(run_dir)}")


def _frame_list(text: str | None) -> tuple[int, ...]:
    if not text:
        return ()
    try:
        return tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise click.BadParameter(f"expected comma-separated frame indices, got {text!r}") from None


@stage_command(main)
@click.option(
    "--png",
    "png",
    metavar="FRAMES",
    default=None,
    help="Also export these frames' clean and noisy left images as PNG, e.g. 0,100.",
)
@click.option(
    "--workers",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Rendering processes (0: one per CPU core).",
)
def render(scenario: Scenario, quiet: bool, run_dir: Path, png: str | None, workers: int) -> None:
    """Noisy base stereo images at the vision rate: images.bag, frames.parquet."""
    from capturekit.stages.render import RenderImagesConfig, render_images

    config = RenderImagesConfig(scenario, run_dir, quiet, _frame_list(png), workers)
    result = render_images(config)
    click.echo(
        f"render: {result.frames} stereo pairs in {result.wall_time_s:.1f} s "
        f"({result.pairs_per_s:.1f} pairs/s) -> {catalog.IMAGES_BAG.under(run_dir)}"
    )


# ---- the mission and its report (capturekit run, capturekit report) ----------------------


@stage_command(main, "run")
@click.option("--force", is_flag=True, help="Run every stage, even those up to date.")
def run_command(scenario: Scenario, quiet: bool, run_dir: Path, force: bool) -> None:
    """Every stage of the mission, then the report; stages whose inputs are unchanged are
    skipped (checksums in manifest.json)."""
    from capturekit.stages.run import MissionConfig, run_mission

    result = run_mission(MissionConfig(scenario, run_dir, force, quiet))
    for o in result.outcomes:
        if o.ran:
            click.echo(f"{o.name}: ran in {o.wall_time_s:.1f} s ({o.reason})")
        else:
            click.echo(f"{o.name}: up to date")
    click.echo(f"report: {result.report_path}")


@main.command("report")
@click.option(
    "--run",
    "run_dir",
    type=click.Path(path_type=Path),
    default=None,
    help=f"Run folder to report on [default: {DEFAULT_RUN}].",
)
@click.option(
    "--compare",
    "compare_dirs",
    nargs=2,
    type=click.Path(path_type=Path),
    default=None,
    metavar="DIR_A DIR_B",
    help="Two run folders side by side, instead of one run's report.",
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(path_type=Path, file_okay=False),
    default=None,
    help="Output folder [default: RUN/report; for --compare, compare-A-B beside DIR_A].",
)
@click.option("--quiet", "-q", is_flag=True, help="Warnings only.")
def report_command(
    run_dir: Path | None,
    compare_dirs: tuple[Path, Path] | None,
    out_dir: Path | None,
    quiet: bool,
) -> None:
    """HTML and Markdown report of a run (RUN/report/index.html), or of two runs compared."""
    from capturekit.stages.report import CompareConfig, ReportConfig, compare, report

    _logging(quiet)
    if compare_dirs and run_dir is not None:
        raise click.UsageError("give either --run or --compare, not both")
    if compare_dirs:
        result = compare(CompareConfig(compare_dirs[0], compare_dirs[1], out_dir))
    else:
        result = report(ReportConfig(run_dir or DEFAULT_RUN, out_dir=out_dir, quiet=quiet))
    click.echo(f"report: {len(result.files)} files -> {result.index_path}")


# The bench and campaign commands live in their own modules and register themselves on main
# (and bench).
from capturekit.cli import bench as _bench  # noqa: E402, F401
from capturekit.cli import campaign as _campaign  # noqa: E402, F401
