"""The report's pages: one structure written as a self-contained HTML page and as Markdown.

Images are files beside the page (relative links), tables are inline; no script, no
stylesheet or font from the network.
"""

from __future__ import annotations

import html
from dataclasses import dataclass, field

from capturekit.report.tables import Table


@dataclass(frozen=True)
class Text:
    text: str  # one paragraph; `code` spans are kept


@dataclass(frozen=True)
class Image:
    path: str  # relative to the page
    caption: str
    width_pct: int = 100


@dataclass(frozen=True)
class TableBlock:
    table: Table
    csv: str | None = None  # relative path of the table's CSV


Block = Text | Image | TableBlock


@dataclass
class Section:
    title: str
    blocks: list[Block] = field(default_factory=list)

    def text(self, text: str) -> Section:
        self.blocks.append(Text(text))
        return self

    def image(self, path: str, caption: str, width_pct: int = 100) -> Section:
        self.blocks.append(Image(path, caption, width_pct))
        return self

    def table(self, table: Table, csv: str | None = None) -> Section:
        self.blocks.append(TableBlock(table, csv))
        return self


@dataclass
class Page:
    title: str
    subtitle: str
    sections: list[Section] = field(default_factory=list)

    def section(self, title: str) -> Section:
        s = Section(title)
        self.sections.append(s)
        return s


_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1200px; margin: 2em auto; padding: 0 1em;
       color: #1b1b1b; line-height: 1.45; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { border-bottom: 1px solid #ccc; margin-top: 2em; }
h3 { font-size: 1.05em; margin-bottom: 0.3em; }
.subtitle { color: #555; margin-top: 0; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; vertical-align: top; }
th { background: #f2f2f2; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption, .note { color: #555; font-size: 0.9em; }
code { background: #f4f4f4; padding: 0 0.2em; }
nav ul { columns: 2; }
"""


def _inline(text: str) -> str:
    """Escape, and turn `code` spans into <code>."""
    parts = html.escape(text).split("`")
    return "".join(f"<code>{p}</code>" if k % 2 else p for k, p in enumerate(parts))


def _anchor(title: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in title.lower()).strip("-")


def to_html(page: Page) -> str:
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(page.title)}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(page.title)}</h1>",
        f'<p class="subtitle">{_inline(page.subtitle)}</p>',
        "<nav><ul>",
        *(
            f'<li><a href="#{_anchor(s.title)}">{html.escape(s.title)}</a></li>'
            for s in page.sections
        ),
        "</ul></nav>",
    ]
    for s in page.sections:
        out.append(f'<h2 id="{_anchor(s.title)}">{html.escape(s.title)}</h2>')
        for b in s.blocks:
            if isinstance(b, Text):
                out.append(f"<p>{_inline(b.text)}</p>")
            elif isinstance(b, Image):
                out.append(
                    f'<figure><img src="{html.escape(b.path)}" alt="{html.escape(b.caption)}" '
                    f'style="width:{b.width_pct}%"><figcaption>{_inline(b.caption)}</figcaption></figure>'
                )
            else:
                t = b.table
                link = f' (<a href="{html.escape(b.csv)}">CSV</a>)' if b.csv else ""
                out.append(f"<h3>{html.escape(t.title)}{link}</h3>")
                out.append(t.html())
                if t.note:
                    out.append(f'<p class="note">{_inline(t.note)}</p>')
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def to_markdown(page: Page) -> str:
    out = [f"# {page.title}", "", page.subtitle, ""]
    for s in page.sections:
        out += [f"## {s.title}", ""]
        for b in s.blocks:
            if isinstance(b, Text):
                out += [b.text, ""]
            elif isinstance(b, Image):
                out += [f"![{b.caption}]({b.path})", "", f"*{b.caption}*", ""]
            else:
                t = b.table
                link = f" ([CSV]({b.csv}))" if b.csv else ""
                out += [f"### {t.title}{link}", "", t.markdown()]
                if t.note:
                    out += [t.note, ""]
    return "\n".join(out).rstrip() + "\n"
