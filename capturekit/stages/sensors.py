"""Vision in the closed loop: the stereo pair rendered and measured at each vision instant.

``VisionSource`` composes the render layer (``render.worker``: the offline stage's images)
and the vision layer (``vision.algorithms``, ``vision.interface`` and ``vision.context``:
the offline stage's context, undistortion and per-frame knowledge), so it lives here,
above both; the delivery after the latency is ``sim.sensors.DelayedSource``'s. Pairs
render in worker processes while the simulation runs on and are measured in image order in
one more process, since the algorithms track from frame to frame
(``stages._vision_pipeline``); with no workers (``render_in_process``) both happen in
this process, each pair rendered when it is measured and, while the support is tracked,
only where the tracker reads (``measure_rendered``; docs/rendering.md, "Regions").
``recorded_source`` reads a recorded run's tables for ``sim.sensors.RecordedSource``.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from capturekit.core.camera.calibration import StereoCalibration
from capturekit.core.camera.pixel_box import PixelBox
from capturekit.core.gnc.closed_loop import Arrival
from capturekit.core.mission.scene import SceneState
from capturekit.errors import ArtifactError
from capturekit.io import catalog
from capturekit.io.parquet import read_table
from capturekit.sim.sensors import DelayedSource, RecordedSource, VisionSample, recorded_errors
from capturekit.stages._vision_pipeline import (
    Measured,
    VisionPipeline,
    measure_pair,
    measure_rendered,
    scene_at,
)

log = logging.getLogger(__name__)


def recorded_source(*args: Any, run_dir: Path) -> RecordedSource:
    """A ``RecordedSource`` on the measurement errors of the run in ``run_dir``."""
    m_path, f_path = (
        catalog.MEASUREMENTS_PARQUET.under(run_dir),
        catalog.FRAMES_PARQUET.under(run_dir),
    )
    for p in (m_path, f_path):
        if not p.exists():
            raise ArtifactError(f"{p}: not found (--sensing recorded needs measure's output)")
    meas, _ = read_table(m_path, catalog.MEASUREMENTS_PARQUET.schema_id)
    truth, _ = read_table(f_path, catalog.FRAMES_PARQUET.schema_id)
    return RecordedSource(*args, errors=recorded_errors(meas, truth))


class VisionSource(DelayedSource):
    """Rendered and measured stereo pairs (module doc)."""

    def __init__(
        self,
        *args: Any,
        calibration: StereoCalibration,
        algorithm: str,
        workers: int,
        pipeline: VisionPipeline | None = None,
        regions: bool = True,
    ):
        """``pipeline``: the rendering and measuring processes, already started (else
        started here when ``workers`` ≥ 1); ``regions``: in this process, render only the
        pixels a tracking algorithm reads (``_vision_pipeline.measure_rendered``)."""
        super().__init__(*args)
        from capturekit.vision.algorithms import get_algorithm
        from capturekit.vision.context import undistorter

        sc = self.scenario
        self.algorithm_name = algorithm
        self.workers = workers
        self.measure_ms: list[float] = []
        self.wait_s = 0.0  # wall time the loop waited for vision (rendering, measuring)
        # Pixels rendered in this process, and those of the whole pairs they stand for.
        self.rendered_px = self.frame_px = 0
        self._pipeline = pipeline
        if pipeline is None and workers >= 1:
            self._pipeline = VisionPipeline(sc, calibration, algorithm, workers)
        elif pipeline is None:
            from capturekit.render.worker import init_worker

            init_worker(sc)
            self._measuring: dict[str, Any] = {
                "scenario": sc,
                "calibration": calibration,
                "factory": get_algorithm(algorithm),
                "undistort": undistorter(sc, calibration),
                "algorithm": None,
                "regions": regions,
            }

    def wait_ready(self) -> float:
        """Wait for the rendering and measuring processes to be set up (so that the loop
        does not count their start); the seconds waited."""
        return self._pipeline.wait_ready() if self._pipeline is not None else 0.0

    def scene(self, s: VisionSample, rendered: bool = True) -> SceneState:
        """The scene at a sample; ``rendered``: as imaged (the target away in an outage),
        else as the chaser knows it (the truth, for the context and per-frame knowledge)."""
        return scene_at(self.scenario, s, rendered)

    def _submit(self, s: VisionSample) -> Any:
        if self._pipeline is not None:
            return self._pipeline.submit(s)
        # In this process the pair is rendered when it is measured, once the tracker knows
        # which pixels it will read: the images depend on the sample alone (its scene, the
        # noise of its frame and camera), not on when they are drawn.
        return None

    def _render(
        self, s: VisionSample, regions: tuple[PixelBox, PixelBox] | None
    ) -> tuple[np.ndarray, np.ndarray]:
        from capturekit.render.worker import render_pair

        noisy = render_pair(s.frame, self.scene(s), False, regions)[1]
        full = noisy[0].size + noisy[1].size
        self.frame_px += full
        self.rendered_px += full if regions is None else sum(b.area_px for b in regions)
        return noisy[0], noisy[1]

    @property
    def rendered_share(self) -> float | None:
        """Of the pairs' pixels, the share rendered in this process (None: none here)."""
        return self.rendered_px / self.frame_px if self.frame_px else None

    def _resolve(self, s: VisionSample, job: Any) -> Arrival:
        t0 = time.perf_counter()
        if self._pipeline is not None:
            measured = self._pipeline.result(job)
        else:  # the loop waits for it all
            measured = measure_rendered(
                self._measuring, s, lambda regions: self._render(s, regions)
            )
        self.wait_s += time.perf_counter() - t0
        return self._arrival(s, measured)

    def measure_images(self, s: VisionSample, left: np.ndarray, right: np.ndarray) -> Arrival:
        """The arrival of sample ``s`` measured on the given pair instead of its rendered
        one (in this process: a scripted sequence of pairs, for tests and studies)."""
        return self._arrival(s, measure_pair(self._measuring, s, left, right))

    def _arrival(self, s: VisionSample, measured: Measured) -> Arrival:
        status, T2, Tc, cov, ms, source = measured
        self.measure_ms.append(ms)
        if status != "ok":
            return Arrival(s.frame, s.time_s, status, None, source=source)
        # With the algorithm's own covariance of the pose (NaN where it has none: the
        # filter then uses its configured model).
        return Arrival(s.frame, s.time_s, "ok", T2, Tc, cov, source)

    def close(self) -> None:
        super().close()
        if self._pipeline is not None:
            self._pipeline.close()
            self._pipeline = None


def default_workers(requested: int) -> int:
    """Rendering processes: as configured, else one per core."""
    return requested or (os.cpu_count() or 1)
