"""The verification of a fitted pose against the support's model: a frame is ``ok`` only if
every test passes (``verify``).

The fit (``model_fit``) leaves, for each of the twelve lines (six per image), its edge
points' scatter and count and the distances of its virtual points from the model's line.
The tests, all derived from the pixel noise propagated through the fit and from the edge
model's own error (``VerifyConfig.model_error_px`` for every line, and
``locked_error_px`` for a line along the pixel grid: ``model_fit.line_errors``):

- **edge evidence**: each line inside the image is an edge along most of its length (its
  stations gave edge points that the robust fit kept, ``min_edge_fraction``) and a sharp one
  (their scatter below ``max_edge_scatter_px``; on a wrong feature, or on noise, the
  gradient peaks scatter over the ± 4 px searched);
- **the model**: each line lies within ``residual_sigmas`` of its 1σ (the statistical
  one, scatter / √(points / 2), and the model's in quadrature) from the model's line at
  the fitted pose, and all lines together within ``max_chi2_dof``: one rigid pose must
  explain all lines of both images, which a line on a wrong edge (a bar's width or the
  panel's gap away, ≥ 2 px), a stereo mismatch or a wrong labelling does not;
- **the lines needed**: at least ``min_lines`` of the twelve in view (half their stations
  inside the image and clear of the bus), three of them in each image;
- **the precision**: the pose's covariance (the fit's, the model's error in it) gives 1σ
  within ``max_position_std_m`` and ``max_attitude_std_deg`` (about a quarter of the 2 cm
  / 2° of a wrong pose by default): a view that hardly determines the pose (the plane seen
  head-on from far away) is no measurement;
- **one pose**: a start that converges to another pose the lines fit as well, verified or
  consistent but imprecise, makes the frame ambiguous (``subpixel``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capturekit.core.config.sensing import VerifyConfig
from capturekit.core.spatial.frames import FloatArray
from capturekit.vision.model_fit import PoseFit
from capturekit.vision.pose import TOO_UNCERTAIN, beyond_precision
from capturekit.vision.refine import LineSamples
from capturekit.vision.steps import LINE_NAMES

MIN_LINES_PER_IMAGE = 3  # each image's own lines must tie it to the pose
_SIDES = ("left", "right")


@dataclass(frozen=True)
class Verdict:
    """The outcome of ``verify``: whether the pose passes, the first failed test, the
    covariance with the model's error (6×6), and the largest line residual in units of its
    threshold (< 1 passes)."""

    ok: bool
    detail: str
    covariance: FloatArray
    worst: float
    # The lines are the model's at the pose (every test but the precision's passed): an
    # imprecise fit still says where the support may be.
    consistent: bool = False
    chi2_dof: float = float("nan")  # Σ (distance / σ)², σ with the model's error, per dof


def visible_lines(samples: LineSamples, stations: int) -> np.ndarray:
    """(2, 6) the lines with at least half their stations inside the image."""
    return np.asarray(samples.inside >= 0.5 * stations)


def verify(fit: PoseFit, samples: LineSamples, stations: int, config: VerifyConfig) -> Verdict:
    """The tests of the module doc on one fit; ``stations`` per line (after grouping)."""
    nan_cov = np.full((6, 6), np.nan)
    visible = visible_lines(samples, stations)
    evidence = (samples.used >= config.min_edge_fraction * samples.inside) & (
        samples.across_std <= config.max_edge_scatter_px
    )
    for c, k in zip(*np.nonzero(visible & ~evidence), strict=True):
        return Verdict(False, f"{_SIDES[c]} {LINE_NAMES[k]}: no edge", nan_cov, np.inf)
    per_image = visible.sum(axis=1)
    if int(visible.sum()) < config.min_lines or per_image.min() < MIN_LINES_PER_IMAGE:
        return Verdict(False, f"{per_image[0]} + {per_image[1]} lines in view", nan_cov, np.inf)
    if not fit.used[visible].all():
        return Verdict(False, "a line in view was not fitted", nan_cov, np.inf)
    limit = config.residual_sigmas * fit.sigma_px
    ratio = np.where(fit.used, fit.residual_px / limit, 0.0)
    worst = float(np.max(ratio))
    if worst > 1.0:
        c, k = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        return Verdict(
            False,
            f"{_SIDES[c]} {LINE_NAMES[k]} {fit.residual_px[c, k]:.2f} px from the model's",
            nan_cov,
            worst,
        )
    chi2_dof = fit.chi2 / max(fit.dof, 1)
    if chi2_dof > config.max_chi2_dof:
        return Verdict(
            False, f"the lines fit the model badly: χ²/dof {chi2_dof:.1f}", nan_cov, worst
        )
    try:
        cov = fit.covariance
    except np.linalg.LinAlgError:
        return Verdict(False, "the lines do not determine the pose", nan_cov, worst)
    variances = np.diag(cov)
    if not (np.all(np.isfinite(cov)) and np.all(variances > 0.0)):
        # A degenerate fit (a pose run off to infinity) gives a covariance with negative or
        # NaN variances, which every precision test below would let through.
        return Verdict(False, "the lines do not determine the pose", nan_cov, worst)
    excess = beyond_precision(cov, config)
    if excess is not None:
        return Verdict(
            False,
            f"{TOO_UNCERTAIN}: {excess}",
            cov,  # what a second measurement of the pose may make precise (bus_fusion)
            worst,
            True,
            chi2_dof,
        )
    return Verdict(True, "", cov, worst, True, chi2_dof)
