"""The one report writer: the same blocks as Markdown and HTML, tables for LaTeX, the paper's grid."""

from __future__ import annotations

from pathlib import Path

from teeter.base.report import Figure, Heading, Paragraph, Table, html, latex_table, markdown, percent, write
from teeter.judge import paper


def test_the_same_blocks_render_to_markdown_and_html(tmp_path: Path) -> None:
    png = tmp_path / "f.png"
    png.write_bytes(b"\x89PNG not really")
    blocks = [
        Heading("A <title>"),
        Paragraph("Made by `teeter x --a *b*` on *all* groups, **62.5** < 70."),
        Table(["group", "n"], [["4B-2D-Uni", "12"]], align="lr"),
        Figure("figures/f.png", "linked"),
        Figure("f.png", "embedded", file=png),
    ]
    md = markdown(blocks)
    assert md == (
        "# A <title>\n\nMade by `teeter x --a *b*` on *all* groups, **62.5** < 70.\n\n"
        "| group | n |\n|---|---:|\n| 4B-2D-Uni | 12 |\n\n![linked](figures/f.png)\n\n![embedded](f.png)\n"
    )
    page = html(blocks, "T & co")
    assert "<title>T &amp; co</title>" in page and "<h1>A &lt;title&gt;</h1>" in page
    assert "<code>teeter x --a *b*</code> on <em>all</em> groups, <b>62.5</b> &lt; 70." in page
    assert page.count("<table>") == 1 and "<td>4B-2D-Uni</td><td>12</td>" in page
    assert 'src="figures/f.png"' in page and 'src="data:image/png;base64,iVBORyBub3QgcmVhbGx5"' in page
    assert "<script" not in page
    md_path, html_path = write(blocks, tmp_path / "r.md", tmp_path / "r.html", title="T & co")
    assert md_path.read_text() == md and html_path.read_text() == page
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.png", "r.html", "r.md"]  # no temp files left


def test_latex_table_and_percentages() -> None:
    tex = latex_table(Table(["Setting", "a_b"], [["x → y", "50% – 60%"]], caption="c_1"), "tab:x")
    assert r"a\_b" in tex and r"x $\rightarrow$ y & 50\% -- 60\% \\" in tex
    assert r"\caption{c\_1}" in tex and r"\label{tab:x}" in tex and tex.count(r"\\") == 2
    assert percent(0.8766) == "87.7" and percent(87.66, scale=1) == "87.7"
    assert percent(None) == "–" and percent(float("nan")) == "–"


def test_the_paper_grid_is_blocks_by_depth_and_sizes() -> None:
    t = paper.grid(lambda g: g if g.endswith("3D-NonUni") or g.startswith("4B-") else None, skip_empty=True)
    assert list(t.header) == ["Blocks", "2D Uni", "3D Uni", "2D NonUni", "3D NonUni"]
    assert t.rows[0] == ["4B", "4B-2D-Uni", "4B-3D-Uni", "4B-2D-NonUni", "4B-3D-NonUni"]
    assert t.rows[1] == ["6B", "–", "–", "–", "6B-3D-NonUni"] and len(t.rows) == 4
    assert len(paper.grid(lambda g: None, skip_empty=True).rows) == 0
    assert len(paper.grid(lambda g: None).rows) == 4
