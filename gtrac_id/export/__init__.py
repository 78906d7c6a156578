"""Fitted parameters into simulators: ``gtrac-id export params.json --to T -o OUT``.

Targets (:data:`TARGETS`):

- ``json``, ``yaml``: the parameters file in the other format, exactly
  (:mod:`gtrac_id.export.document`);
- ``twin``: the config ``gtrac-id simulate --params`` and ``gtrac-id twin --params`` read,
  with the model level, transmission and every parameter written out;
- ``urdf``, ``sdf``: the tractor's links and joints with the fitted mass, yaw inertia,
  wheelbase, CoG, rolling radius, steering stops and rates
  (:mod:`gtrac_id.export.geometry`, :mod:`~gtrac_id.export.urdf`, :mod:`~gtrac_id.export.sdf`);
- ``fmu``: an FMI 2.0 co-simulation FMU that steps the model's own CasADi RK4
  (:mod:`gtrac_id.export.fmu`, built with pythonfmu).

Every target but ``json``/``yaml`` needs certain parameters in the file
(:func:`~gtrac_id.export.source.required_parameters`); a file without them is refused
with their names, unless ``allow_defaults`` takes the model's defaults for them.
"""

from __future__ import annotations

from pathlib import Path

from gtrac_id.errors import UsageError
from gtrac_id.export.document import document_format, params_file_document, twin_document, write_document
from gtrac_id.export.fmu import write_fmu
from gtrac_id.export.geometry import TractorGeometry
from gtrac_id.export.sdf import write_sdf
from gtrac_id.export.source import check_required, load_source, required_parameters
from gtrac_id.export.urdf import write_urdf
from gtrac_id.model.params import ParamsFile
from gtrac_id.outputs import check_not_input

__all__ = ["TARGETS", "TractorGeometry", "export_params"]

#: The export targets, in the order the command lists them.
TARGETS: tuple[str, ...] = ("json", "yaml", "urdf", "sdf", "twin", "fmu")


def export_params(
    params_path_or_file: str | Path | ParamsFile,
    to: str,
    out: str | Path,
    *,
    geometry: TractorGeometry | None = None,
    allow_defaults: bool = False,
) -> Path:
    """Export a ``gtrac-id/params/1`` file to ``to`` (one of :data:`TARGETS`) at ``out``.

    Parameters
    ----------
    params_path_or_file : str, Path or ParamsFile
        The parameters file (JSON or YAML), or one loaded with
        :func:`gtrac_id.model.load_params`.
    to : str
        The target format.
    out : str or Path
        The file to write (its folder is made).  ``json``: ``.json``; ``yaml``:
        ``.yaml``/``.yml``; ``twin``: either; ``fmu``: ``.fmu``; ``urdf``, ``sdf``: any.
    geometry : TractorGeometry, optional
        ``urdf``/``sdf``: track width, body dimensions and wheel masses (not parameters
        of the model); default: Lintrac 130 class estimates.
    allow_defaults : bool
        Take the model's defaults for parameters the target needs and the file lacks
        (they are marked as defaults in the output's comments) instead of refusing.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    ParamsError
        Unreadable or invalid file, unknown parameter names (all named), missing
        parameters the target needs (all named).
    UsageError
        Unknown target, an output name the target cannot be read back from, or ``out``
        is the parameters file itself.

    The output is written whole or not at all (:mod:`gtrac_id.outputs`).
    """
    if to not in TARGETS:
        raise UsageError(f"unknown export target {to!r} (expected {', '.join(TARGETS)})")
    out = Path(out)
    if isinstance(params_path_or_file, (str, Path)):
        check_not_input(out, (params_path_or_file,))  # never over the file exported: one line
    pf, source = load_source(params_path_or_file)
    check_required(pf, required_parameters(to, pf), to, source, allow_defaults)
    if to in ("json", "yaml", "twin"):
        fmt = document_format(out, to)
        doc = twin_document(pf) if to == "twin" else params_file_document(pf)
        return write_document(doc, out, fmt)
    if to == "urdf":
        return write_urdf(pf, out, geometry, source)
    if to == "sdf":
        return write_sdf(pf, out, geometry, source)
    return write_fmu(pf, out, source)
