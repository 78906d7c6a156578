"""The report as a PDF: the HTML's blocks laid out on A4 pages with matplotlib's PDF backend.

Why matplotlib (``PdfPages``) and not an HTML-to-PDF converter: the figures are
matplotlib drawings already, so they go into the PDF as vectors; the text is embedded as
TrueType text (``pdf.fonttype`` 42), so every number can be searched and copied; and it
needs nothing beyond matplotlib, which the figures need anyway.  WeasyPrint needs the
Pango system libraries and headless Chromium a browser, neither of which a plain
``pip install`` brings (on Windows in particular).

Layout: each section starts on a new page; paragraphs are wrapped by measured text
width; tables take their columns' natural widths, shrink their font down to 5 pt and
then wrap the widest columns to fit the text width, and continue on the next page with
the header repeated; a figure moves to the next page when it does not fit.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any

from gtrac_id.outputs import AtomicOutput
from gtrac_id.report.document import FIGURE_WIDTH_IN, Document, FigureBlock, Heading, Para, Table
from gtrac_id.report.figures import RC

__all__ = ["PAGE_SIZE_IN", "write_pdf"]

PAGE_SIZE_IN = (8.27, 11.69)  # A4 portrait
_MARGIN_X = (PAGE_SIZE_IN[0] - FIGURE_WIDTH_IN) / 2
_TOP, _BOTTOM = 0.6, 0.7
_TEXT_W = FIGURE_WIDTH_IN
_PAD_IN = 0.05
_FILL = {"pass": "#e3f4e3", "fail": "#fbe3e3", "na": "#f2f2f2", "warning": "#fff4d6", "note": None}
_SPACES = re.compile(r"[^ ]+ *| +")
_BREAKS = re.compile(r"[^ /_,]+[ /_,]*|[ /_,]+")  # table cells: paths and lists break after / _ ,
_INK = {"pass": "#1b5e20", "fail": "#b71c1c", "na": "#666666", "note": "#555555"}


class _Measure:
    """Text widths in inches, measured with matplotlib's own font machinery."""

    def __init__(self) -> None:
        from matplotlib.font_manager import FontProperties
        from matplotlib.textpath import TextToPath

        self._t2p = TextToPath()
        self._fp = {}
        self._Font = FontProperties
        self._cache: dict[tuple[str, float, str], float] = {}

    def width(self, text: str, size: float, weight: str = "normal") -> float:
        key = (text, size, weight)
        if key not in self._cache:
            fp = self._fp.get((size, weight))
            if fp is None:
                fp = self._fp[(size, weight)] = self._Font(family="DejaVu Sans", size=size, weight=weight)
            w, _, _ = self._t2p.get_text_width_height_descent(text, fp, ismath=False)
            self._cache[key] = w / 72.0
        return self._cache[key]

    def wrap(self, text: str, width_in: float, size: float, weight: str = "normal", breaks: re.Pattern | None = None
             ) -> list[str]:
        """Greedy wrap at spaces (``breaks``: also after other characters); a piece wider
        than the line is cut."""
        lines: list[str] = []
        for para in str(text).split("\n"):
            line = ""
            for piece in (breaks or _SPACES).findall(para):
                trial = line + piece
                if self.width(trial.rstrip(), size, weight) <= width_in:
                    line = trial
                    continue
                if line.strip():
                    lines.append(line.rstrip())
                line = piece
                while self.width(line.rstrip(), size, weight) > width_in and len(line) > 1:
                    k = len(line)
                    while k > 1 and self.width(line[:k], size, weight) > width_in:
                        k -= 1
                    lines.append(line[:k])
                    line = line[k:]
            lines.append(line.rstrip())
        return lines

    def min_width(self, text: str, size: float, weight: str = "normal") -> float:
        """The widest piece that wrapping cannot break."""
        return max((self.width(p.rstrip(), size, weight) for p in _SPACES.findall(str(text))), default=0.0)


class _Pages:
    """A cursor over A4 pages: ``y`` is inches from the top of the current page."""

    def __init__(self, pdf, title: str) -> None:
        self.pdf, self.title = pdf, title
        self.page = None
        self.count = 0
        self.y = 0.0
        self.m = _Measure()

    def new_page(self) -> None:
        from matplotlib.figure import Figure

        self.flush()
        self.page = Figure(figsize=PAGE_SIZE_IN)
        self.count += 1
        self.y = _TOP
        self.text(_MARGIN_X, PAGE_SIZE_IN[1] - 0.35, f"{self.title} - page {self.count}", 7, color="#777777")

    def flush(self) -> None:
        if self.page is not None:
            self.pdf.savefig(self.page)
            self.page = None

    def room(self) -> float:
        return PAGE_SIZE_IN[1] - _BOTTOM - self.y

    def ensure(self, h: float) -> None:
        if self.page is None or (h > self.room() and self.y > _TOP + 1e-9):
            self.new_page()

    def text(self, x_in: float, y_in: float, s: str, size: float, weight: str = "normal", color: str = "black",
             ha: str = "left", style: str = "normal") -> None:
        W, H = PAGE_SIZE_IN
        self.page.text(x_in / W, 1.0 - y_in / H, s, fontsize=size, weight=weight, color=color, ha=ha, va="top",
                       style=style, family="DejaVu Sans")

    def rect(self, x_in: float, y_in: float, w_in: float, h_in: float, color: str, edge: str | None = None) -> None:
        from matplotlib.patches import Rectangle

        W, H = PAGE_SIZE_IN
        self.page.add_artist(Rectangle((x_in / W, 1.0 - (y_in + h_in) / H), w_in / W, h_in / H,
                                       transform=self.page.transFigure, facecolor=color or "none",
                                       edgecolor=edge or "none", lw=0.4))

    def lines(self, lines: list[str], size: float, *, weight: str = "normal", color: str = "black",
              fill: str | None = None, style: str = "normal", x: float = _MARGIN_X, gap: float = 0.06) -> None:
        step = size * 1.35 / 72.0
        for line in lines:
            self.ensure(step)
            if fill:
                self.rect(x - 0.03, self.y - 0.02, _TEXT_W + 0.06, step + 0.01, fill)
            self.text(x, self.y, line, size, weight, color, style=style)
            self.y += step
        self.y += gap

    def para(self, p: Para, size: float = 8.5) -> None:
        weight = "bold" if p.cls in ("pass", "fail") else "normal"
        fill = _FILL.get(p.cls or "", None)
        self.lines(self.m.wrap(p.text, _TEXT_W - 0.1, size, weight), size, weight=weight, fill=fill,
                   color=_INK.get(p.cls or "", "black"), style="italic" if p.cls == "note" else "normal", gap=0.08)

    def heading(self, text: str, size: float) -> None:
        self.ensure(size * 1.6 / 72.0 + 1.2)  # keep a heading with what follows it
        self.y += 0.08
        self.lines(self.m.wrap(text, _TEXT_W, size, "bold"), size, weight="bold", gap=0.06)

    def figure(self, f: FigureBlock) -> None:
        caption = self.m.wrap(f.caption, _TEXT_W, 7.5)
        h = f.height_in + len(caption) * 7.5 * 1.35 / 72.0 + 0.15
        self.ensure(h)
        W, H = PAGE_SIZE_IN
        n = int(round(H * 100))
        gs = self.page.add_gridspec(n, 1, left=_MARGIN_X / W, right=1 - _MARGIN_X / W, top=1.0, bottom=0.0, hspace=0)
        i0 = int(round(self.y * 100))
        sub = self.page.add_subfigure(gs[i0:min(n, i0 + int(round(f.height_in * 100))), 0])
        f.draw(sub, FIGURE_WIDTH_IN, f.height_in)
        self.y += f.height_in + 0.04
        self.lines(caption, 7.5, style="italic", color="#444444", gap=0.12)

    def table(self, t: Table) -> None:
        size, widths, header, rows = self._fit_table(t)
        line = size * 1.3 / 72.0

        def row_h(cells: list[list[str]]) -> float:
            return max(len(c) for c in cells) * line + 2 * _PAD_IN

        def draw_row(cells: list[list[str]], classes: list, bold: bool) -> None:
            x = _MARGIN_X
            h = row_h(cells)
            for j, (lines, w) in enumerate(zip(cells, widths)):
                k = classes[j] if classes else None
                self.rect(x, self.y, w, h, "#eeeeee" if bold else _FILL.get(k or "", None), edge="#bbbbbb")
                right = bool(t.numeric[j]) and not bold
                for i, s in enumerate(lines):
                    tx = x + w - _PAD_IN if right else x + _PAD_IN
                    self.text(tx, self.y + _PAD_IN + i * line, s, size, "bold" if bold or k in ("pass", "fail")
                              else "normal", _INK.get(k or "", "black"), ha="right" if right else "left")
                x += w
            self.y += h

        self.ensure(row_h(header) + (row_h(rows[0][0]) if rows else 0) + 0.1)
        draw_row(header, [], True)
        for cells, classes in rows:
            if row_h(cells) > self.room():
                self.new_page()
                draw_row(header, [], True)
            draw_row(cells, classes, False)
        self.y += 0.04
        if t.caption:
            self.lines(self.m.wrap(t.caption, _TEXT_W, 7), 7, style="italic", color="#444444", gap=0.12)
        else:
            self.y += 0.1

    def _fit_table(self, t: Table):
        """Font size, column widths and wrapped cells that fit the text width."""
        ncol = len(t.columns)
        size = 7.0
        while True:
            # Headers wrap at their spaces: only their longest word sets a column's width.
            nat = [max([self.m.min_width(str(c), size, "bold")] + [self.m.width(r[j], size) for r in t.rows])
                   + 2 * _PAD_IN for j, c in enumerate(t.columns)]
            if sum(nat) <= _TEXT_W or size <= 5.0:
                break
            size -= 0.5
        widths = list(nat)
        if sum(widths) > _TEXT_W:
            # Shrink the widest columns to a common cap that makes the sum fit (cells then wrap).
            lo, hi = 0.3, max(widths)
            for _ in range(40):
                cap = 0.5 * (lo + hi)
                if sum(min(w, cap) for w in nat) > _TEXT_W:
                    hi = cap
                else:
                    lo = cap
            widths = [min(w, lo) for w in nat]
        scale = min(1.0, _TEXT_W / sum(widths))
        widths = [w * scale for w in widths]
        inner = [w - 2 * _PAD_IN + 1e-6 for w in widths]  # the natural width must fit despite rounding
        header = [self.m.wrap(str(c), inner[j], size, "bold") for j, c in enumerate(t.columns)]
        rows = [([self.m.wrap(r[j], inner[j], size, breaks=_BREAKS) for j in range(ncol)], t.classes[i])
                for i, r in enumerate(t.rows)]
        return size, widths, header, rows


def write_pdf(doc: Document, out: str | Path, *, progress: bool = False, inputs: Any = ()) -> int:
    """Write the document as an A4 PDF.

    Parameters
    ----------
    doc : Document
    out : str or Path
        The PDF file (written whole or not at all; never one of ``inputs``).
    progress : bool
        A tqdm bar over the sections.
    inputs : sequence of paths
        Files ``out`` must not be (:func:`gtrac_id.outputs.check_not_input`).

    Returns
    -------
    int
        Number of pages.
    """
    # whole or not at all: an interrupted PDF is never left looking complete (gtrac_id.outputs)
    with AtomicOutput(out, inputs=inputs) as target:
        return write_pdf_into(doc, target, progress=progress)


def write_pdf_into(doc: Document, target: Any, *, progress: bool = False) -> int:
    """:func:`write_pdf` into an uncommitted :class:`gtrac_id.outputs.AtomicOutput` (the
    caller commits it, e.g. together with the HTML); the number of pages."""
    import matplotlib
    from matplotlib.backends.backend_pdf import PdfPages
    from tqdm import tqdm

    with matplotlib.rc_context(RC), PdfPages(target.open("wb"),
                                             metadata={"Title": doc.title, "Creator": "gtrac-id"}) as pdf:
        pages = _Pages(pdf, doc.title)
        pages.new_page()
        pages.lines([doc.title], 18, weight="bold", gap=0.04)
        pages.lines(pages.m.wrap(doc.subtitle, _TEXT_W, 9), 9, color="#555555", gap=0.1)
        for b in doc.banners:
            pages.para(b)
        pages.table(doc.header)
        pages.lines(["Contents"], 10, weight="bold", gap=0.02)
        pages.lines([f"{i} {s.title}" for i, s in enumerate(doc.sections, 1)], 8.5, gap=0.1)
        for i, s in enumerate(tqdm(doc.sections, unit="section", desc="pdf", disable=not progress, file=sys.stderr), 1):
            if i > 1:
                pages.new_page()
            pages.heading(f"{i} {s.title}", 14)
            for b in s.blocks:
                if isinstance(b, Heading):
                    pages.heading(b.text, 11)
                elif isinstance(b, Para):
                    pages.para(b)
                elif isinstance(b, Table):
                    pages.table(b)
                elif isinstance(b, FigureBlock):
                    pages.figure(b)
        pages.flush()
        return pages.count
