"""``--to sdf``: the tractor as an SDFormat 1.7 model (Gazebo classic 11 and gz-sim alike).

The links and joints are those of :func:`gtrac_id.export.geometry.tractor_model`.  The
model frame is on the ground under the rear-axle centre, so the model stands on its
wheels when included at ground level.  Link poses are relative to the model frame,
joint frames are their child links' (SDFormat 1.7's defaults), the GNSS antenna is a
``<frame>`` attached to the body.  The wheels' collisions carry the fitted
``tyre_friction_coeff`` as their friction.  SDFormat 1.7 has no ``mimic``: both knuckles
of an axle must be given the same angle by the simulator's controller (a comment says so).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

from gtrac_id.export.geometry import LinkSpec, TractorGeometry, TractorModel, tractor_model
from gtrac_id.export.xmlutil import comment, header_lines, num, vec, write_xml
from gtrac_id.model.params import ParamsFile

__all__ = ["SDF_VERSION", "sdf_element", "write_sdf"]

SDF_VERSION = "1.7"


def _text(parent: ET.Element, tag: str, text: str, **attrib: str) -> ET.Element:
    el = ET.SubElement(parent, tag, attrib)
    el.text = text
    return el


def _pose(xyz, rpy=(0.0, 0.0, 0.0)) -> str:
    return vec(tuple(xyz) + tuple(rpy))


def _shape(parent: ET.Element, link: LinkSpec, tag: str, mu: float) -> None:
    kind, size = link.shape  # type: ignore[misc]
    el = ET.SubElement(parent, tag, name=f"{link.name}_{tag}")
    geom_el: ET.Element
    if kind == "box":
        _text(el, "pose", _pose(link.shape_origin_m))
        geom_el = ET.SubElement(el, "geometry")
        _text(ET.SubElement(geom_el, "box"), "size", vec(size))
    else:  # an SDF cylinder's axis is z: roll it onto y
        _text(el, "pose", _pose(link.shape_origin_m, (math.pi / 2, 0.0, 0.0)))
        geom_el = ET.SubElement(el, "geometry")
        cyl = ET.SubElement(geom_el, "cylinder")
        _text(cyl, "radius", num(size[0]))
        _text(cyl, "length", num(size[1]))
    if tag == "collision" and kind != "box":
        ode = ET.SubElement(ET.SubElement(ET.SubElement(el, "surface"), "friction"), "ode")
        _text(ode, "mu", num(mu))
        _text(ode, "mu2", num(mu))
    if tag == "visual":
        rgba = "0.55 0.1 0.1 1" if kind == "box" else "0.08 0.08 0.08 1"
        mat = ET.SubElement(el, "material")
        _text(mat, "ambient", rgba)
        _text(mat, "diffuse", rgba)


def sdf_element(model: TractorModel, ground_offset_m: float) -> ET.Element:
    """The ``<sdf>`` element of ``model``; ``base_link`` is ``ground_offset_m`` above the model frame."""
    root = ET.Element("sdf", version=SDF_VERSION)
    m = ET.SubElement(root, "model", name="gtrac")
    m.append(comment("model frame on the ground under the rear-axle centre; x forward, y left, z up"))
    for link in model.links:
        if link.mass_kg is None:
            continue
        if link.note:
            m.append(comment(link.note))
        el = ET.SubElement(m, "link", name=link.name)
        x, y, z = link.origin_m
        _text(el, "pose", _pose((x, y, z + ground_offset_m)))
        inertial = ET.SubElement(el, "inertial")
        _text(inertial, "pose", _pose(link.com_m))
        _text(inertial, "mass", num(link.mass_kg))
        inertia = ET.SubElement(inertial, "inertia")
        for key, value in zip(("ixx", "ixy", "ixz", "iyy", "iyz", "izz"),
                              (link.inertia_kgm2[0], 0.0, 0.0, link.inertia_kgm2[1], 0.0, link.inertia_kgm2[2])):
            _text(inertia, key, num(value))
        if link.shape is not None:
            if link.shape[0] != "box":  # the body's box overlaps the wheels: a visual only
                _shape(el, link, "collision", model.friction_coeff)
            _shape(el, link, "visual", model.friction_coeff)
    for j in model.joints:
        if j.kind == "fixed" and model.link(j.child).mass_kg is None:
            frame = ET.SubElement(m, "frame", name=j.child, attached_to=j.parent)
            frame.insert(0, comment(model.link(j.child).note))
            _text(frame, "pose", _pose(j.origin_m), relative_to=j.parent)
            continue
        note = j.note
        if j.mimic is not None:
            note = note.replace(f"follows {j.mimic}", f"must follow {j.mimic} (SDFormat 1.7 has no mimic)")
        if note:
            m.append(comment(note))
        el = ET.SubElement(m, "joint", name=j.name, type=j.kind)
        _text(el, "parent", j.parent)
        _text(el, "child", j.child)
        axis = ET.SubElement(el, "axis")
        _text(axis, "xyz", vec(j.axis))
        limit = ET.SubElement(axis, "limit")
        if j.kind == "revolute":
            _text(limit, "lower", num(j.lower_rad))
            _text(limit, "upper", num(j.upper_rad))
            _text(limit, "effort", num(j.effort_nm))
            _text(limit, "velocity", num(j.velocity_radps))
        else:  # continuous: SDFormat 1.7 still requires the limit element; these mean none
            _text(limit, "lower", "-1e16")
            _text(limit, "upper", "1e16")
    return root


def write_sdf(pf: ParamsFile, out: Path, geometry: TractorGeometry | None = None,
              source: Path | None = None) -> Path:
    """Write the SDFormat model of ``pf`` to ``out``; returns ``out``.

    Parameters are those of :func:`gtrac_id.export.urdf.write_urdf`; ``tyre_friction_coeff``
    becomes the wheels' friction.
    """
    model = tractor_model(pf.params, geometry)
    root = sdf_element(model, pf.params.rolling_radius_m)
    return write_xml(root, out, header_lines(pf, source, "SDFormat model", model.notes))
