"""The report as plain blocks, rendered once to HTML (jinja2) and once to PDF (matplotlib).

Every number is formatted to text here, once, so the HTML and the PDF say the same thing
character for character; figures are drawing functions that both renderers call.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

__all__ = ["Heading", "Para", "Table", "FigureBlock", "Section", "Document", "FIGURE_WIDTH_IN"]

#: Width of every figure, inches (the PDF's text width on A4).
FIGURE_WIDTH_IN = 7.0


@dataclass
class Heading:
    """A sub-heading inside a section (level 3)."""

    text: str
    id: str | None = None
    kind: str = "heading"


@dataclass
class Para:
    """A paragraph; ``cls`` is None, ``note``, ``warning``, ``pass`` or ``fail``."""

    text: str
    cls: str | None = None
    kind: str = "para"


@dataclass
class Table:
    """A table of text cells.

    Attributes
    ----------
    columns : list of str
    rows : list of list of str
        Every cell is text (numbers formatted with an ASCII minus).
    id : str or None
        The HTML id (tests find tables by it).
    caption : str or None
    numeric : list of bool
        Right-align these columns (default: every column but the first).
    classes : list of list of (str or None), optional
        A CSS class per cell (``pass``, ``fail``, ``na``), same shape as ``rows``.
    """

    columns: Sequence[str]
    rows: list[list[str]]
    id: str | None = None
    caption: str | None = None
    numeric: Sequence[bool] | None = None
    classes: list[list[str | None]] | None = None
    kind: str = "table"

    def __post_init__(self) -> None:
        if self.numeric is None:
            self.numeric = [i > 0 for i in range(len(self.columns))]
        if self.classes is None:
            self.classes = [[None] * len(self.columns) for _ in self.rows]

    def cells(self) -> list[list[tuple[str, str | None]]]:
        """Rows of (text, class) pairs."""
        return [list(zip(r, c)) for r, c in zip(self.rows, self.classes)]


@dataclass
class FigureBlock:
    """A figure: ``draw(fig, width_in, height_in)`` draws it into a Figure or SubFigure."""

    draw: Callable[[Any, float, float], None]
    height_in: float
    caption: str
    id: str | None = None
    kind: str = "figure"
    png_b64: str | None = None  # filled in by the HTML renderer


@dataclass
class Section:
    """A numbered section of the report."""

    id: str
    title: str
    blocks: list = field(default_factory=list)


@dataclass
class Document:
    """The whole report: title, a header table and the sections in order."""

    title: str
    subtitle: str
    header: Table
    banners: list[Para]
    sections: list[Section]
    created: str = ""
