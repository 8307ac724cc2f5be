"""A report folder: its files written into a staging folder that replaces the old one whole."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from capturekit.io.atomic import atomic_path
from capturekit.report import figures as figs
from capturekit.report.page import Page, Section, to_html, to_markdown
from capturekit.report.tables import Table

if TYPE_CHECKING:
    from matplotlib.figure import Figure


class ReportFiles:
    """The files of a report, written into its staging folder; ``files`` in the order
    written, relative to the folder."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.files: list[str] = []

    def bytes(self, name: str, data: bytes) -> str:
        (self.folder / name).write_bytes(data)
        self.files.append(name)
        return name

    def figure(self, name: str, fig: Figure) -> str:
        return self.bytes(f"{name}.png", figs.png_bytes(fig))

    def table(self, section: Section, table: Table) -> None:
        section.table(table, self.bytes(f"{table.name}.csv", table.csv_text().encode()))

    def copy(self, src: Path, name: str) -> str:
        shutil.copyfile(src, self.folder / name)
        self.files.append(name)
        return name


def write_report_folder(out_dir: Path, build: Callable[[ReportFiles], Page]) -> list[str]:
    """Build the report in a staging folder that replaces ``out_dir`` whole when done, with
    the page as ``index.html`` and ``report.md``; returns the files written."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_dir) as tmp:
        tmp.mkdir()
        out = ReportFiles(tmp)
        page = build(out)
        out.bytes("index.html", to_html(page).encode())
        out.bytes("report.md", to_markdown(page).encode())
    return out.files
