"""The tractor as links and joints, shared by the URDF and SDF exports.

Frames (ROS REP 103, ISO 8855 alike): x forward, y left, z up.  ``base_link`` is the
body, its origin at the rear-axle centre at wheel-centre height (the point the model's
positions are of); the ground is ``rolling_radius_m`` below it.

Mass properties: the model's ``mass_kg`` and ``yaw_inertia_kgm2`` are the whole
vehicle's (wheels included), about its CoG, which lies ``wheelbase_m -
cog_to_front_axle_m`` ahead of the rear axle and ``TractorGeometry.cog_height_m`` above
the ground.  The four wheels and steering knuckles get estimated masses and inertias
(:class:`TractorGeometry`), and the body link gets the rest, placed and sized so that
the assembly has exactly the fitted mass, CoG and yaw inertia (parallel-axis theorem).
The body's roll and pitch inertias are not identified by any test: they are estimated
as those of a uniform box of the body's dimensions, and say so.

Steering: each axle has a knuckle per wheel (revolute about z) with the axle's
mechanical stop as the limits and its rate limit as the velocity limit; the model has
one angle per axle, so both knuckles of an axle take the same angle (parallel steering;
URDF ``mimic``).  Wheels are continuous joints about y with the rolling radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gtrac_id.errors import ParamsError, UsageError
from gtrac_id.model.params import Params
from gtrac_id.model.vehicle import DEFAULT_OPTIONS, G

__all__ = ["JointSpec", "LinkSpec", "TractorGeometry", "TractorModel", "tractor_model"]

DEG = math.pi / 180.0


@dataclass(frozen=True)
class TractorGeometry:
    """Dimensions and masses that the parameters file does not hold (SI units).

    The defaults are order-of-magnitude figures for a Lindner Lintrac 130 class tractor
    (about 4.0 m long, 2.0 m wide, 2.6 m to the cab roof; 540/65 R34 class tyres), not
    measurements of the G-trac: measure yours and pass them.

    Attributes
    ----------
    track_m : float
        Track width, centre to centre of the tyres, both axles (not a canonical
        parameter: the single-track model has none).  1.70 m: a common setting of this
        class with 540 mm tyres.
    body_length_m, body_width_m, body_height_m : float
        The body's box (bonnet to rear linkage, width of the cab and mudguards, ground to
        cab roof): the roll and pitch inertia estimates and the visual (the box overlaps
        the wheels, so it has no collision: the tractor touches the world with its wheels).
    ground_clearance_m : float
        Bottom of the body's box above the ground.
    cog_height_m : float
        CoG above the ground; the model's level 3 uses the same figure
        (``ModelOptions.cog_height_m``).
    wheel_mass_kg : float
        One wheel with its tyre (a 540/65 R34 tyre is about 130 kg, its rim about 70 kg).
    wheel_width_m : float
        Tyre section width.
    rim_radius_m : float
        Rim radius: the wheel's spin inertia is taken as a thick-walled cylinder from
        here to the rolling radius (34 in rim: 0.43 m).
    knuckle_mass_kg : float
        One steering knuckle with hub carrier and final drive housing share.
    knuckle_radius_m : float
        The knuckle's inertia is taken as a solid sphere of this radius.
    steer_effort_nm : float or None
        The steering joints' effort limit, N m (None: the estimate of
        :meth:`steer_effort_estimate_nm`, a tyre's bore torque at standstill).
    antenna_height_m : float
        GNSS antenna above the ground (on the cab roof).
    """

    track_m: float = 1.70
    body_length_m: float = 4.0
    body_width_m: float = 2.0
    body_height_m: float = 2.6
    ground_clearance_m: float = 0.45
    cog_height_m: float = DEFAULT_OPTIONS.cog_height_m
    wheel_mass_kg: float = 200.0
    wheel_width_m: float = 0.54
    rim_radius_m: float = 0.43
    knuckle_mass_kg: float = 40.0
    knuckle_radius_m: float = 0.15
    steer_effort_nm: float | None = None
    antenna_height_m: float = 2.75

    def check(self) -> TractorGeometry:
        """Every dimension positive and the box above the ground; returns ``self``."""
        for name in ("track_m", "body_length_m", "body_width_m", "body_height_m", "cog_height_m",
                     "wheel_mass_kg", "wheel_width_m", "rim_radius_m", "knuckle_mass_kg",
                     "knuckle_radius_m", "antenna_height_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise UsageError(f"geometry {name} = {value!r} must be a positive number")
        if not 0 <= self.ground_clearance_m < self.body_height_m:
            raise UsageError(f"geometry ground_clearance_m = {self.ground_clearance_m!r} must lie in "
                             f"[0, body_height_m = {self.body_height_m!r})")
        if self.steer_effort_nm is not None and not self.steer_effort_nm > 0:
            raise UsageError(f"geometry steer_effort_nm = {self.steer_effort_nm!r} must be > 0")
        return self

    def steer_effort_estimate_nm(self, params: Params) -> float:
        """Bore torque of the more loaded tyre at standstill, N m: ``2/3 mu Fz a``.

        ``a`` is the contact patch's equivalent radius, taken as half the tyre width;
        ``Fz`` the static load of one wheel of the heavier axle; ``mu`` the friction
        circle's ``tyre_friction_coeff``.  An estimate for the joint's effort limit, not
        a fitted value.
        """
        if self.steer_effort_nm is not None:
            return float(self.steer_effort_nm)
        lf = params.cog_to_front_axle_m
        lr = params.wheelbase_m - lf
        fz = params.mass_kg * G * max(lf, lr) / params.wheelbase_m / 2.0
        return 2.0 / 3.0 * params.tyre_friction_coeff * fz * self.wheel_width_m / 2.0


@dataclass(frozen=True)
class LinkSpec:
    """One link: its frame's origin in ``base_link``'s frame, and its mass properties.

    ``com_m`` is the CoG in the link's own frame; ``inertia_kgm2`` the principal moments
    ``(ixx, iyy, izz)`` about it, axes along the link frame's.  ``shape`` is ``("box",
    (lx, ly, lz))`` or ``("cylinder_y", (radius, length))`` (axis along y), in the
    link's frame at ``shape_origin_m``; None for a frame without geometry.
    """

    name: str
    origin_m: tuple[float, float, float]
    mass_kg: float | None
    com_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia_kgm2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shape: tuple[str, tuple[float, ...]] | None = None
    shape_origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    note: str = ""


@dataclass(frozen=True)
class JointSpec:
    """One joint: ``child``'s frame sits at ``origin_m`` in ``parent``'s frame (no rotation)."""

    name: str
    kind: str  # "revolute", "continuous" or "fixed"
    parent: str
    child: str
    origin_m: tuple[float, float, float]
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    lower_rad: float | None = None
    upper_rad: float | None = None
    velocity_radps: float | None = None
    effort_nm: float | None = None
    mimic: str | None = None
    note: str = ""


@dataclass(frozen=True)
class TractorModel:
    """The tractor's links and joints, the wheels' friction and notes on estimates."""

    links: tuple[LinkSpec, ...]
    joints: tuple[JointSpec, ...]
    wheel_radius_m: float
    wheel_width_m: float
    friction_coeff: float
    notes: tuple[str, ...] = field(default=())

    def link(self, name: str) -> LinkSpec:
        """The link called ``name``."""
        return next(link for link in self.links if link.name == name)


def _realisable(ixx: float, iyy: float, izz: float) -> tuple[float, float, str]:
    """Roll/pitch estimates moved into the triangle inequalities of a rigid body.

    ``izz`` (from the fit) is kept; ``ixx`` and ``iyy`` (estimates) are changed only if
    the three could not be one body's principal moments.  Returns the note saying so.
    """
    note = ""
    if izz > ixx + iyy:
        scale = izz / (ixx + iyy)
        ixx, iyy = ixx * scale, iyy * scale
        note = f"roll and pitch estimates scaled by {scale:.4g} to reach the fitted yaw inertia"
    if iyy > ixx + izz:
        iyy = ixx + izz
        note = "pitch estimate lowered to roll + yaw (the largest a rigid body allows)"
    if ixx > iyy + izz:
        ixx = iyy + izz
        note = "roll estimate lowered to pitch + yaw (the largest a rigid body allows)"
    return ixx, iyy, note


def _notes(g: TractorGeometry, box_h: float) -> list[str]:
    """What of the model is fitted and what is estimated, for the output's comments."""
    return [
        "yaw inertia: fitted (yaw_inertia_kgm2 is the whole vehicle's about its CoG; the body link holds it "
        "less the wheels' and knuckles' share)",
        f"roll and pitch inertia of the body: ESTIMATED as a uniform box {g.body_length_m:g} x {g.body_width_m:g} x "
        f"{box_h:g} m (length x width x height above the {g.ground_clearance_m:g} m ground clearance), not fitted",
        f"CoG height {g.cog_height_m:g} m above ground: ESTIMATED (the model's level 3 uses the same figure)",
        f"wheels {g.wheel_mass_kg:g} kg and knuckles {g.knuckle_mass_kg:g} kg each, their inertias: ESTIMATED",
        f"track {g.track_m:g} m: not a model parameter (set it with the track-m option of gtrac-id export)",
    ]


def _corner(p: Params, g: TractorGeometry, corner: str, xy: tuple[float, float], wheel_i: tuple, knuckle_i: tuple,
            effort: float) -> tuple[list[LinkSpec], list[JointSpec]]:
    """The knuckle and wheel links of one corner (e.g. ``front_left`` at ``xy`` in base_link),
    and their steering and wheel joints (the right wheel's steering mimics the left's)."""
    x, y = xy
    axle = corner.split("_")[0]
    limit = getattr(p, f"steer_limit_{axle}_deg") * DEG
    rate = getattr(p, f"steer_rate_limit_{axle}_deg_s") * DEG
    links = [
        LinkSpec(f"{corner}_knuckle", (x, y, 0.0), g.knuckle_mass_kg, inertia_kgm2=knuckle_i,
                 note="steering knuckle: mass and inertia ESTIMATED"),
        LinkSpec(f"{corner}_wheel", (x, y, 0.0), g.wheel_mass_kg, inertia_kgm2=wheel_i,
                 shape=("cylinder_y", (p.rolling_radius_m, g.wheel_width_m)),
                 note="wheel: radius = fitted rolling_radius_m; mass and inertia ESTIMATED"),
    ]
    master = f"{axle}_left_steering_joint"
    joints = [
        JointSpec(
            f"{corner}_steering_joint", "revolute", "base_link", f"{corner}_knuckle", (x, y, 0.0),
            axis=(0.0, 0.0, 1.0), lower_rad=-limit, upper_rad=limit, velocity_radps=rate, effort_nm=effort,
            mimic=None if corner.endswith("left") else master,
            note=f"limits: steer_limit_{axle}_deg (mechanical stop); velocity: steer_rate_limit_{axle}_deg_s; "
                 "effort: ESTIMATED bore torque" + ("" if corner.endswith("left") else f"; follows {master}"),
        ),
        JointSpec(f"{corner}_wheel_joint", "continuous", f"{corner}_knuckle", f"{corner}_wheel",
                  (0.0, 0.0, 0.0), axis=(0.0, 1.0, 0.0)),
    ]
    return links, joints


def tractor_model(params: Params, geometry: TractorGeometry | None = None) -> TractorModel:
    """Links and joints of the tractor for ``params`` (see the module docstring).

    Raises
    ------
    ParamsError
        The wheels and knuckles weigh more than ``mass_kg``, or their yaw inertia about
        the CoG exceeds ``yaw_inertia_kgm2`` (give a lighter :class:`TractorGeometry`).
    """
    g = (geometry or TractorGeometry()).check()
    p = params
    L, R = p.wheelbase_m, p.rolling_radius_m
    half = g.track_m / 2.0
    if g.rim_radius_m >= R:
        raise UsageError(f"geometry rim_radius_m = {g.rim_radius_m:g} m must be below the rolling radius {R:g} m")
    # the vehicle's CoG in base_link
    cog = (L - p.cog_to_front_axle_m, 0.0, g.cog_height_m - R)
    mw, mk = g.wheel_mass_kg, g.knuckle_mass_kg
    r2 = R * R + g.rim_radius_m * g.rim_radius_m
    wheel_i = (mw * (3 * r2 + g.wheel_width_m ** 2) / 12.0, mw * r2 / 2.0, mw * (3 * r2 + g.wheel_width_m ** 2) / 12.0)
    knuckle_i = (0.4 * mk * g.knuckle_radius_m ** 2,) * 3
    corners = {
        "front_left": (L, half), "front_right": (L, -half),
        "rear_left": (0.0, half), "rear_right": (0.0, -half),
    }
    m_body = p.mass_kg - 4 * (mw + mk)
    if m_body <= 0:
        raise ParamsError(f"mass_kg {p.mass_kg:g} kg does not exceed the four wheels and knuckles "
                          f"({4 * (mw + mk):g} kg of the geometry)")
    # body CoG so that the assembly's CoG is the model's
    sum_x = sum((mw + mk) * x for x, _ in corners.values())
    body_com = ((p.mass_kg * cog[0] - sum_x) / m_body, 0.0, p.mass_kg * cog[2] / m_body)
    # yaw inertia of the wheels, knuckles and the body's offset, about the vehicle's CoG
    izz_parts = sum(wheel_i[2] + knuckle_i[2] + (mw + mk) * ((x - cog[0]) ** 2 + y * y) for x, y in corners.values())
    izz_parts += m_body * (body_com[0] - cog[0]) ** 2
    izz_body = p.yaw_inertia_kgm2 - izz_parts
    if izz_body <= 0:
        raise ParamsError(f"yaw_inertia_kgm2 {p.yaw_inertia_kgm2:g} kg m^2 is below what the wheels and knuckles "
                          f"alone give about the CoG ({izz_parts:.6g} kg m^2)")
    box_h = g.body_height_m - g.ground_clearance_m
    ixx_est = m_body * (g.body_width_m ** 2 + box_h ** 2) / 12.0
    iyy_est = m_body * (g.body_length_m ** 2 + box_h ** 2) / 12.0
    ixx_body, iyy_body, adjusted = _realisable(ixx_est, iyy_est, izz_body)
    notes = _notes(g, box_h)
    if adjusted:
        notes.append(adjusted)
    body_z0 = g.ground_clearance_m - R  # bottom of the box in base_link
    links = [LinkSpec(
        "base_link", (0.0, 0.0, 0.0), m_body, body_com, (ixx_body, iyy_body, izz_body),
        shape=("box", (g.body_length_m, g.body_width_m, box_h)),
        shape_origin_m=(L / 2.0, 0.0, body_z0 + box_h / 2.0),
        note="body: mass = mass_kg less wheels and knuckles; izz from the fitted yaw inertia; "
             "ixx, iyy ESTIMATED (uniform box)" + (f"; {adjusted}" if adjusted else ""),
    )]
    joints = []
    effort = g.steer_effort_estimate_nm(p)
    for corner, (x, y) in corners.items():
        corner_links, corner_joints = _corner(p, g, corner, (x, y), wheel_i, knuckle_i, effort)
        links += corner_links
        joints += corner_joints
    antenna = (p.antenna_x_m, p.antenna_y_m, g.antenna_height_m - R)
    links.append(LinkSpec("gnss_antenna", antenna, None,
                          note="GNSS antenna: x, y fitted (antenna_x_m, antenna_y_m); height ESTIMATED"))
    joints.append(JointSpec("gnss_antenna_joint", "fixed", "base_link", "gnss_antenna", antenna))
    return TractorModel(tuple(links), tuple(joints), R, g.wheel_width_m, p.tyre_friction_coeff, tuple(notes))
