"""``--to urdf``: the tractor as a URDF robot (ROS, Gazebo, PyBullet, MATLAB's importrobot).

The links and joints are those of :func:`gtrac_id.export.geometry.tractor_model`; the root
is ``base_footprint`` on the ground under the rear-axle centre (REP 120 style), with
``base_link`` (the body) ``rolling_radius_m`` above it.  Angles in rad, rates in rad/s,
efforts in N m.  What is estimated rather than fitted is said in a comment beside it.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

from gtrac_id.export.geometry import LinkSpec, TractorGeometry, TractorModel, tractor_model
from gtrac_id.export.xmlutil import comment, header_lines, num, vec, write_xml
from gtrac_id.model.params import ParamsFile

__all__ = ["urdf_element", "write_urdf"]

_COLOURS = {"body": (0.55, 0.1, 0.1, 1.0), "tyre": (0.08, 0.08, 0.08, 1.0)}


def _geometry(parent: ET.Element, link: LinkSpec, tag: str) -> None:
    kind, size = link.shape  # type: ignore[misc]
    el = ET.SubElement(parent, tag)
    if kind == "box":
        ET.SubElement(el, "origin", xyz=vec(link.shape_origin_m), rpy="0 0 0")
        geom = ET.SubElement(el, "geometry")
        ET.SubElement(geom, "box", size=vec(size))
    else:  # a URDF cylinder's axis is z: roll it onto y
        ET.SubElement(el, "origin", xyz=vec(link.shape_origin_m), rpy=f"{num(math.pi / 2)} 0 0")
        geom = ET.SubElement(el, "geometry")
        ET.SubElement(geom, "cylinder", radius=num(size[0]), length=num(size[1]))
    if tag == "visual":
        ET.SubElement(el, "material", name="body" if kind == "box" else "tyre")


def _link(robot: ET.Element, link: LinkSpec) -> None:
    if link.note:
        robot.append(comment(link.note))
    el = ET.SubElement(robot, "link", name=link.name)
    if link.mass_kg is not None:
        inertial = ET.SubElement(el, "inertial")
        ET.SubElement(inertial, "origin", xyz=vec(link.com_m), rpy="0 0 0")
        ET.SubElement(inertial, "mass", value=num(link.mass_kg))
        ixx, iyy, izz = link.inertia_kgm2
        ET.SubElement(inertial, "inertia", ixx=num(ixx), ixy="0", ixz="0", iyy=num(iyy), iyz="0", izz=num(izz))
    if link.shape is not None:
        _geometry(el, link, "visual")
        if link.shape[0] != "box":  # the body's box overlaps the wheels: a visual only
            _geometry(el, link, "collision")


def urdf_element(model: TractorModel, ground_offset_m: float) -> ET.Element:
    """The ``<robot>`` element of ``model``; ``base_link`` is ``ground_offset_m`` above the root."""
    robot = ET.Element("robot", name="gtrac")
    for name, rgba in _COLOURS.items():
        mat = ET.SubElement(robot, "material", name=name)
        ET.SubElement(mat, "color", rgba=vec(rgba))
    robot.append(comment("root frame on the ground under the rear-axle centre"))
    ET.SubElement(robot, "link", name="base_footprint")
    joint = ET.SubElement(robot, "joint", name="base_footprint_joint", type="fixed")
    ET.SubElement(joint, "parent", link="base_footprint")
    ET.SubElement(joint, "child", link="base_link")
    ET.SubElement(joint, "origin", xyz=vec((0.0, 0.0, ground_offset_m)), rpy="0 0 0")
    for link in model.links:
        _link(robot, link)
    for j in model.joints:
        if j.note:
            robot.append(comment(j.note))
        el = ET.SubElement(robot, "joint", name=j.name, type=j.kind)
        ET.SubElement(el, "parent", link=j.parent)
        ET.SubElement(el, "child", link=j.child)
        ET.SubElement(el, "origin", xyz=vec(j.origin_m), rpy="0 0 0")
        if j.kind != "fixed":
            ET.SubElement(el, "axis", xyz=vec(j.axis))
        if j.kind == "revolute":
            ET.SubElement(el, "limit", lower=num(j.lower_rad), upper=num(j.upper_rad),
                          effort=num(j.effort_nm), velocity=num(j.velocity_radps))
        if j.mimic is not None:
            ET.SubElement(el, "mimic", joint=j.mimic, multiplier="1", offset="0")
    return robot


def write_urdf(pf: ParamsFile, out: Path, geometry: TractorGeometry | None = None,
               source: Path | None = None) -> Path:
    """Write the URDF of ``pf`` to ``out``; returns ``out``.

    Parameters
    ----------
    pf : ParamsFile
        The parameters (:data:`~gtrac_id.export.source.GEOMETRY_PARAMETERS` are used).
    out : Path
        The file to write.
    geometry : TractorGeometry, optional
        Track, body dimensions and wheel masses (default: Lintrac 130 class estimates).
    source : Path, optional
        The parameters file, named in the header comment.
    """
    model = tractor_model(pf.params, geometry)
    root = urdf_element(model, pf.params.rolling_radius_m)
    return write_xml(root, out, header_lines(pf, source, "URDF", model.notes, extra=()))
