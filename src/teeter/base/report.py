"""A report as a list of blocks (headings, paragraphs, tables, figures), written by one writer.

:func:`markdown` and :func:`html` render the same blocks; :func:`latex_table` renders a table for
a paper. Text may use three bits of Markdown, which the HTML renders too: ``**bold**``,
``*emphasis*`` and ```code```. HTML goes through the Jinja template ``templates/report.html``.
Every number that reaches a report as a percentage is formatted by :func:`percent`.
"""

from __future__ import annotations

import base64
import html as _html
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from teeter.base.files import atomic_write

MISSING = "–"
"""What a table shows where there is no number."""


@dataclass(frozen=True)
class Heading:
    text: str
    level: int = 1


@dataclass(frozen=True)
class Paragraph:
    text: str


@dataclass(frozen=True)
class Table:
    """Cells as text. ``align`` gives one letter per column ("l" or "r"; default all left);
    ``caption`` is used by :func:`latex_table`."""

    header: Sequence[str]
    rows: Sequence[Sequence[str]]
    align: str = ""
    caption: str = ""

    def __str__(self) -> str:
        return markdown_table(self)


@dataclass(frozen=True)
class Figure:
    """A picture at ``src`` (relative to the report). With ``file`` set, the HTML embeds that file
    so the page stands alone; else it links to ``src``."""

    src: str
    caption: str
    file: Path | None = None


Block = Heading | Paragraph | Table | Figure


def percent(x: float | None, *, scale: float = 100.0) -> str:
    """A fraction as a percentage with one decimal ("–" for None or NaN); ``scale=1`` for a value
    already in percent."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return MISSING
    return f"{scale * x:.1f}"


def percent_range(bounds: Sequence[float | None]) -> str:
    """An interval of fractions as percentages, e.g. a 95% CI: "40.9–92.9"."""
    return f"{percent(bounds[0])}–{percent(bounds[1])}"


def markdown_table(table: Table) -> str:
    rule = ["---:" if table.align[i : i + 1] == "r" else "---" for i in range(len(table.header))]
    lines = ["| " + " | ".join(table.header) + " |", "|" + "|".join(rule) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in table.rows]
    return "\n".join(lines)


def markdown(blocks: Iterable[Block]) -> str:
    """The blocks as Markdown, one blank line between blocks."""
    out = []
    for b in blocks:
        if isinstance(b, Heading):
            out.append("#" * b.level + " " + b.text)
        elif isinstance(b, Paragraph):
            out.append(b.text)
        elif isinstance(b, Table):
            out.append(markdown_table(b))
        else:
            out.append(f"![{b.caption}]({b.src})")
    return "\n\n".join(out) + "\n"


_INLINE = re.compile(r"`([^`]+)`|\*\*(.+?)\*\*|\*(.+?)\*|\[([^\]]+)\]\(([^)\s]+)\)")


def inline_html(text: str) -> str:
    """Escaped text with ```code```, ``**bold**``, ``*emphasis*`` and ``[links](href)`` as HTML
    (code taken literally)."""

    def tag(m: re.Match[str]) -> str:
        code, bold, em, label, href = m.groups()
        if label is not None:
            return f'<a href="{_html.escape(href)}">{_html.escape(label, quote=False)}</a>'
        if code is not None:
            return f"<code>{_html.escape(code, quote=False)}</code>"
        if bold is not None:
            return f"<b>{_html.escape(bold, quote=False)}</b>"
        return f"<em>{_html.escape(em, quote=False)}</em>"

    out, end = [], 0
    for m in _INLINE.finditer(text):
        out += [_html.escape(text[end : m.start()], quote=False), tag(m)]
        end = m.end()
    out.append(_html.escape(text[end:], quote=False))
    return "".join(out)


def html(blocks: Iterable[Block], title: str) -> str:
    """The blocks as one HTML page (templates/report.html)."""
    from jinja2 import Environment, PackageLoader, select_autoescape
    from markupsafe import Markup

    env = Environment(
        loader=PackageLoader("teeter", "templates"),
        autoescape=select_autoescape(),
        keep_trailing_newline=True,
    )
    env.filters["inline"] = lambda text: Markup(inline_html(str(text)))
    items = [(type(b).__name__.lower(), b, _src(b) if isinstance(b, Figure) else None) for b in blocks]
    return env.get_template("report.html").render(title=title, items=items)


def _src(fig: Figure) -> str:
    if fig.file is None:
        return fig.src
    return "data:image/png;base64," + base64.b64encode(Path(fig.file).read_bytes()).decode()


def latex_table(table: Table, label: str) -> str:
    """A booktabs table environment with the table's caption and ``label``."""

    def esc(s: str) -> str:
        return s.replace("%", r"\%").replace("_", r"\_").replace("–", "--").replace("→", r"$\rightarrow$")

    cols = "l" + "c" * (len(table.header) - 1)
    body = [r"\begin{table}", r"\centering", rf"\begin{{tabular}}{{{cols}}}", r"\toprule"]
    body.append(" & ".join(esc(h) for h in table.header) + r" \\ \midrule")
    body += [" & ".join(esc(c) for c in r) + r" \\" for r in table.rows]
    body += [
        r"\bottomrule",
        r"\end{tabular}",
        rf"\caption{{{esc(table.caption)}}}",
        rf"\label{{{label}}}",
        r"\end{table}",
    ]
    return "\n".join(body) + "\n"


def write(
    blocks: Sequence[Block], md: str | Path, page: str | Path | None = None, *, title: str = ""
) -> list[Path]:
    """Write the blocks as Markdown to ``md`` and, given ``page``, as HTML there, each atomically."""
    paths = [Path(md)]
    atomic_write(paths[0], markdown(blocks).encode())
    if page is not None:
        paths.append(Path(page))
        atomic_write(paths[1], html(blocks, title).encode())
    return paths


def code_text(recorded: dict[str, Any] | None) -> str:
    """'Code: teeter 0.1.0 at commit 1a2b3c4d (with uncommitted changes).' from a versions record."""
    if not recorded:
        return "Code: not recorded."
    git = recorded.get("git")
    where = (
        ""
        if not git
        else f" at commit {git['commit'][:10]}" + (" with uncommitted changes" if git["dirty"] else "")
    )
    return f"Code: teeter {recorded.get('teeter')}{where}."
