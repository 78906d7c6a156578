"""``build_report``: real and twin logs -> one self-contained HTML report (and a PDF beside it).

The logs are read, measured and paired by :func:`gtrac_id.report.collect.collect`, the
sections are made once as text blocks and figures (:mod:`gtrac_id.report.content`,
:mod:`gtrac_id.report.params_content`), then rendered twice: by the jinja2 template
``templates/report.html.j2`` (figures embedded as base64 PNG, CSS inline, no script, no
network) and, with ``pdf=True``, by :func:`gtrac_id.report.pdf.write_pdf` (the same
blocks on A4 pages with matplotlib's PDF backend, figures as vectors, text as text).
"""

from __future__ import annotations

import base64
import datetime as _dt
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, Mapping, Sequence

from gtrac_id import __version__
from gtrac_id.analysis.metrics import expand_log_args
from gtrac_id.errors import UsageError
from gtrac_id.outputs import AtomicOutput, check_not_input, commit_together
from gtrac_id.report.collect import Collection, collect
from gtrac_id.report.content import (
    acceleration_section,
    data_section,
    display_path,
    input_rows,
    min_turn_radius_section,
    other_section,
    summary_section,
    table1_section,
    turn_sections,
)
from gtrac_id.report.document import FIGURE_WIDTH_IN, Document, Para, Table
from gtrac_id.report.figures import figure_png
from gtrac_id.report.params_content import params_section
from gtrac_id.report.pdf import write_pdf_into
from gtrac_id.report.tolerances import resolve_tolerances

__all__ = ["REPORT_TITLE", "PNG_DPI", "build_document", "render_html", "build_report"]

REPORT_TITLE = "G-trac digital twin validation report"
#: Resolution of the HTML's figures (modest: the example report stays small).
PNG_DPI = 96


def build_document(coll: Collection, inputs: Sequence[str], params: Any = None,
                   user_tolerances: Mapping[str, float] | None = None, created: str | None = None) -> Document:
    """The report's blocks, in order (see :mod:`gtrac_id.report.content`)."""
    sections = [summary_section(coll, dict(user_tolerances or {})), table1_section(coll), turn_sections(coll),
                min_turn_radius_section(coll), acceleration_section(coll), other_section(coll),
                params_section(coll), data_section(coll)]
    banners = []
    if coll.manifest is not None and any(e.extra.get("synthetic") for e in coll.manifest.entries):
        banners.append(Para("The manifest marks the 'real' logs as synthetic: they were made by the built-in model, "
                            "not recorded on the tractor.", "warning"))
    header = Table(["input", "value"], input_rows(coll, list(inputs), params), id="inputs",
                   numeric=[False, False])
    created = created or _created()
    return Document(title=REPORT_TITLE, subtitle=f"Real tractor against its twin, made {created}.",
                    header=header, banners=banners, sections=[s for s in sections if s is not None], created=created)


def _created() -> str:
    """Now, local time; or ``SOURCE_DATE_EPOCH`` (UTC), the reproducible-builds convention,
    so that a nightly run over unchanged logs writes the very same HTML."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if epoch:
        try:
            when = _dt.datetime.fromtimestamp(int(epoch), _dt.timezone.utc)
        except (ValueError, OverflowError, OSError):
            raise UsageError(f"SOURCE_DATE_EPOCH={epoch!r}: expected whole seconds since 1970") from None
        return when.strftime("%Y-%m-%d %H:%M UTC")
    return _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z").strip()


def _figures(doc: Document) -> list:
    return [b for s in doc.sections for b in s.blocks if b.kind == "figure"]


def render_html(doc: Document, *, progress: bool = False) -> str:
    """The self-contained HTML of a document (figures drawn to PNG here)."""
    import jinja2
    from tqdm import tqdm

    for fig in tqdm(_figures(doc), unit="figure", desc="figures", disable=not progress, file=sys.stderr):
        png = figure_png(fig.draw, FIGURE_WIDTH_IN, fig.height_in, dpi=PNG_DPI)
        fig.png_b64 = base64.b64encode(png).decode("ascii")
    env = jinja2.Environment(loader=jinja2.PackageLoader("gtrac_id.report", "templates"),
                             autoescape=jinja2.select_autoescape(["html", "j2"], default=True),
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    template = env.get_template("report.html.j2")
    return template.render(doc=doc, version=__version__, created=doc.created)


def build_report(paths: Sequence[str | Path], out_html: str | Path, *, params: str | Path | None = None,
                 manifest: Any = None, pdf: bool = False, tolerances: Mapping[str, float] | None = None,
                 progress: bool | None = None, runner: Any = None) -> Path:
    """Write the validation report of real against twin logs.

    Parameters
    ----------
    paths : sequence of str or Path
        Log files, or folders searched recursively.  Real and twin logs are paired by
        test and setpoints (kinds from the manifest; logs without a label are real).
    out_html : str or Path
        The HTML file to write (``.html``); its folder is created.
    params : str or Path, optional
        A ``gtrac-id/params/1`` file: shows the fitted parameters (uncertainty,
        correlation, identifiability, residuals), gives the metrics the lever arm, and
        simulates the twin of every real log that has none by replaying its commands.
    manifest : str, Path or Manifest, optional
        Default: the manifest beside the logs, if any.
    pdf : bool
        Also write the same content as a PDF beside the HTML (same name, ``.pdf``).
    tolerances : mapping of str to float, optional
        Pass/fail tolerances that replace the defaults
        (:data:`gtrac_id.report.tolerances.DEFAULT_TOLERANCES`).
    progress : bool, optional
        tqdm bars (default: when stderr is a terminal).
    runner : gtrac_id.fleet.runner.Runner, optional
        Reads the logs in parallel and through its decode cache (see
        :func:`gtrac_id.report.collect.collect`).

    Returns
    -------
    Path
        The HTML file.

    Raises
    ------
    UsageError
        A bad output name or tolerance; the readers' errors for bad logs, and
        ParamsError for a bad params file.
    """
    out_html = Path(out_html)
    if out_html.suffix.lower() not in (".html", ".htm"):
        raise UsageError(f"the report must be an .html file, not {out_html.suffix or 'a name without suffix'}", out_html)
    user = resolve_tolerances(tolerances, option=True)
    show = sys.stderr.isatty() if progress is None else progress
    inputs = [display_path(p) for p in paths]
    # neither the HTML nor the PDF may be one of the report's inputs: one line, before any work
    read = [*expand_log_args(paths), params, manifest if isinstance(manifest, (str, os.PathLike)) else None]
    out_pdf = out_html.with_suffix(".pdf")
    for out in (out_html, out_pdf) if pdf else (out_html,):
        check_not_input(out, read)
    with tempfile.TemporaryDirectory(prefix="gtrac-id-report-") as work:
        coll = collect(paths, params=params, manifest=manifest, tolerances=user, workdir=Path(work), progress=show,
                       runner=runner)
        doc = build_document(coll, inputs, params, user)
        html = render_html(doc, progress=show)
        # both files whole or not at all, renamed into place together (gtrac_id.outputs):
        # a failure or Ctrl-C leaves the previous report (HTML and PDF) as it was
        targets = [AtomicOutput(out_html, inputs=read)]
        try:
            with targets[0].open("w", encoding="utf-8") as f:
                f.write(html)
            if pdf:
                targets.append(AtomicOutput(out_pdf, inputs=read))
                write_pdf_into(doc, targets[1], progress=show)
        except BaseException:
            for t in targets:
                t.abort()
            raise
        commit_together(*targets)
    return out_html
