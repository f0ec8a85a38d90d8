"""A small document model rendered to HTML (``xml.etree``) and to Markdown, same content.

The report of ``capsule-cosim reproduce`` is built as a list of blocks
(:class:`Heading`, :class:`Paragraph`, :class:`Table`, :class:`Figure`,
:class:`BulletList`) whose inline content is text, :class:`Code`, :class:`Strong` or
:class:`Link`. :func:`render_html` builds an element tree, so every piece of data is
escaped by the serializer; :func:`render_markdown` escapes Markdown's special
characters. Images and links are written as given (relative paths keep the report
folder self-contained).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass

STYLE = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 1100px; padding: 0 1em; color: #222; line-height: 1.45; }
table { border-collapse: collapse; margin: 0.6em 0 1.4em; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.55em; text-align: left; vertical-align: top; }
th { background: #eee; }
caption { caption-side: top; text-align: left; font-weight: bold; padding-bottom: 0.3em; }
td.pass { background: #dff3df; } td.fail { background: #f7dcdc; }
td.inconclusive { background: #f6f0d0; }
figure { margin: 1em 0 2em; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.9em; color: #444; }
code { background: #f3f3f3; padding: 0 0.2em; }
"""


@dataclass(frozen=True)
class Code:
    """Inline code (identifiers, commands, file names)."""

    text: str


@dataclass(frozen=True)
class Strong:
    """Bold text."""

    text: str


@dataclass(frozen=True)
class Link:
    """A hyperlink (relative ``href`` for files of the report)."""

    text: str
    href: str


Inline = str | Code | Strong | Link


@dataclass(frozen=True)
class Heading:
    """Section heading; ``level`` 1-4; ``anchor`` the HTML id."""

    text: str
    level: int = 2
    anchor: str | None = None


@dataclass(frozen=True)
class Paragraph:
    """A paragraph of inline parts."""

    parts: tuple[Inline, ...]


@dataclass(frozen=True)
class Cell:
    """A table cell; ``status`` (pass, fail, inconclusive) colours it in HTML."""

    content: tuple[Inline, ...]
    status: str | None = None


@dataclass(frozen=True)
class Table:
    """A table with a header row; ``anchor`` the HTML id."""

    header: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]
    caption: str = ""
    anchor: str | None = None


@dataclass(frozen=True)
class Figure:
    """An image with a caption (``src`` relative to the report folder)."""

    src: str
    alt: str
    caption: str


@dataclass(frozen=True)
class BulletList:
    """An unordered list of inline items."""

    items: tuple[tuple[Inline, ...], ...]


Block = Heading | Paragraph | Table | Figure | BulletList


def cell(*content: Inline, status: str | None = None) -> Cell:
    """Shorthand for :class:`Cell`."""
    return Cell(tuple(content), status)


def para(*parts: Inline) -> Paragraph:
    """Shorthand for :class:`Paragraph`."""
    return Paragraph(tuple(parts))


# ------------------------------------------------------------------------ HTML
def _inline_html(parent: ET.Element, parts: Sequence[Inline]) -> None:
    """Append inline parts to ``parent`` (text goes to .text / .tail, escaped on output)."""
    last: ET.Element | None = None
    for p in parts:
        if isinstance(p, str):
            if last is None:
                parent.text = (parent.text or "") + p
            else:
                last.tail = (last.tail or "") + p
            continue
        if isinstance(p, Code):
            el = ET.SubElement(parent, "code")
        elif isinstance(p, Strong):
            el = ET.SubElement(parent, "strong")
        else:
            el = ET.SubElement(parent, "a", href=p.href)
        el.text = p.text
        last = el


def html_tree(title: str, blocks: Sequence[Block]) -> ET.Element:
    """The ``<html>`` element of a document."""
    root = ET.Element("html", lang="en")
    head = ET.SubElement(root, "head")
    ET.SubElement(head, "meta", charset="utf-8")
    ET.SubElement(head, "meta", name="viewport", content="width=device-width, initial-scale=1")
    ET.SubElement(head, "title").text = title
    ET.SubElement(head, "style").text = STYLE
    body = ET.SubElement(root, "body")
    ET.SubElement(body, "h1").text = title
    for b in blocks:
        if isinstance(b, Heading):
            el = ET.SubElement(body, f"h{min(max(b.level, 1), 6)}")
            if b.anchor:
                el.set("id", b.anchor)
            el.text = b.text
        elif isinstance(b, Paragraph):
            _inline_html(ET.SubElement(body, "p"), b.parts)
        elif isinstance(b, BulletList):
            ul = ET.SubElement(body, "ul")
            for item in b.items:
                _inline_html(ET.SubElement(ul, "li"), item)
        elif isinstance(b, Figure):
            fig = ET.SubElement(body, "figure")
            ET.SubElement(fig, "img", src=b.src, alt=b.alt)
            ET.SubElement(fig, "figcaption").text = b.caption
        else:
            table = ET.SubElement(body, "table")
            if b.anchor:
                table.set("id", b.anchor)
            if b.caption:
                ET.SubElement(table, "caption").text = b.caption
            tr = ET.SubElement(ET.SubElement(table, "thead"), "tr")
            for h in b.header:
                ET.SubElement(tr, "th").text = h
            tbody = ET.SubElement(table, "tbody")
            for row in b.rows:
                tr = ET.SubElement(tbody, "tr")
                for c in row:
                    td = ET.SubElement(tr, "td")
                    if c.status:
                        td.set("class", c.status)
                    _inline_html(td, c.content)
    return root


def render_html(title: str, blocks: Sequence[Block]) -> str:
    """The document as an HTML5 page (UTF-8 text)."""
    root = html_tree(title, blocks)
    ET.indent(root, space=" ")
    return "<!DOCTYPE html>\n" + ET.tostring(root, encoding="unicode", method="html") + "\n"


# -------------------------------------------------------------------- Markdown
_MD_ALWAYS = re.compile(r"([\\`*\[\]|])")
_MD_LT = re.compile(r"([<&])(?=[A-Za-z/!?#])")
_MD_UNDERSCORE = re.compile(r"(?<![A-Za-z0-9])_|_(?![A-Za-z0-9])")


def md_escape(text: str) -> str:
    """Escape what Markdown would read as markup (and ``|`` for table cells).

    Backslashes, backticks, ``*``, brackets and ``|`` always; ``<`` and ``&`` before what could
    open an HTML tag or entity; ``_`` unless inside a word (``mpc_cam30`` stays readable); a
    leading ``#``.
    """
    out = _MD_ALWAYS.sub(r"\\\1", text)
    out = _MD_LT.sub(r"\\\1", out)
    out = _MD_UNDERSCORE.sub(r"\\_", out)
    if out.startswith("#"):
        out = "\\" + out
    return out.replace("\n", " ")


def _md_code(text: str) -> str:
    """Inline code span that survives backticks and table pipes."""
    ticks = "``" if "`" in text else "`"
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{ticks}{pad}{text}{pad}{ticks}".replace("|", "\\|")


def _md_url(href: str) -> str:
    """A relative URL safe inside Markdown link syntax."""
    return href.replace(" ", "%20").replace("(", "%28").replace(")", "%29")


def _inline_md(parts: Sequence[Inline]) -> str:
    """Inline parts as Markdown text."""
    out = []
    for p in parts:
        if isinstance(p, str):
            out.append(md_escape(p))
        elif isinstance(p, Code):
            out.append(_md_code(p.text))
        elif isinstance(p, Strong):
            out.append(f"**{md_escape(p.text)}**")
        else:
            out.append(f"[{md_escape(p.text)}]({_md_url(p.href)})")
    return "".join(out)


def render_markdown(title: str, blocks: Sequence[Block]) -> str:
    """The document as Markdown (GitHub flavour: pipe tables)."""
    lines = [f"# {md_escape(title)}", ""]
    for b in blocks:
        if isinstance(b, Heading):
            lines += [f"{'#' * min(max(b.level, 1), 6)} {md_escape(b.text)}", ""]
        elif isinstance(b, Paragraph):
            lines += [_inline_md(b.parts), ""]
        elif isinstance(b, BulletList):
            lines += [f"- {_inline_md(item)}" for item in b.items] + [""]
        elif isinstance(b, Figure):
            lines += [
                f"![{md_escape(b.alt)}]({_md_url(b.src)})",
                "",
                f"*{md_escape(b.caption)}*",
                "",
            ]
        else:
            if b.caption:
                lines += [f"**{md_escape(b.caption)}**", ""]
            lines.append("| " + " | ".join(md_escape(h) for h in b.header) + " |")
            lines.append("|" + "---|" * len(b.header))
            for row in b.rows:
                lines.append("| " + " | ".join(_inline_md(c.content) for c in row) + " |")
            lines.append("")
    return "\n".join(lines).rstrip() + "\n"
