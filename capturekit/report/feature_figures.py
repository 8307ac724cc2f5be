"""The figure of ``capturekit bench features``: each (scenario, feature, algorithm) against the
range — recognition, wrong poses, position RMS and tracked pairs per second."""

from __future__ import annotations

import io
import math
from pathlib import Path

from capturekit.io.atomic import atomic_write_bytes

BinPoint = tuple[float, float, float, float, float]
"""(range mid-bin m, recognition, wrong rate, position RMS mm, tracked pairs/s)."""


def range_figure(studies: list[tuple[str, list[BinPoint]]], path: Path, note: str) -> None:
    """Four panels against the range, one line per study; PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (
        ("recognised (%)", 1, 100.0, False),
        ("wrong, of the recognised (%)", 2, 100.0, False),
        ("position RMS (mm)", 3, 1.0, True),
        ("tracked pairs/s, one core", 4, 1.0, True),
    )
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    for ax, (label, col, scale, log) in zip(axes.flat, panels, strict=True):
        for name, points in studies:
            x = [p[0] for p in points]
            y = [p[col] * scale if math.isfinite(p[col]) else math.nan for p in points]
            ax.plot(x, y, marker="o", label=name)
        if log:
            ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[1, 1].axhline(300.0, color="grey", linestyle="--", linewidth=1, label="goal: 300")
    for ax in axes[1]:
        ax.set_xlabel("range (m)")
    axes[0, 0].legend(fontsize=7)
    axes[1, 1].legend(fontsize=7)
    fig.suptitle(f"capturekit bench features ({note})", fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
