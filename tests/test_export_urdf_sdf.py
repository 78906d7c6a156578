"""``--to urdf`` and ``--to sdf``: the tractor's mass properties, joints and limits.

The URDF is read by yourdfpy, and by libsdformat (Gazebo's own URDF reader); the SDF is
read by libsdformat 12 (Debian's libsdformat-dev), the SDFormat project's reference
parser, through a small C++ program compiled here: with warnings, unknown and deprecated
elements made errors, it checks every element and attribute against the SDFormat 1.7
specification, converts the model to 1.9, builds its frame and pose graphs (every
joint's parent and child exist, no cycles, every ``relative_to`` resolves) and checks
each link's mass matrix (positive, triangle inequalities).  Those tests skip, saying
why, where libsdformat-dev or a C++ compiler is absent.  The composite mass, CoG and yaw
inertia are computed here from what each parser read (parallel-axis theorem) and
compared with the parameters file.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import subprocess
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from gtrac_id.cli import main
from gtrac_id.errors import ParamsError
from gtrac_id.export import TractorGeometry, export_params
from gtrac_id.export.geometry import tractor_model
from gtrac_id.model.params import Params, save_params

DEG = math.pi / 180

FIT = Params().replace(mass_kg=5312.5, yaw_inertia_kgm2=7840.0, wheelbase_m=2.56, cog_to_front_axle_m=1.47,
                       rolling_radius_m=0.731, steer_limit_front_deg=41.5, steer_limit_rear_deg=19.25,
                       steer_rate_limit_front_deg_s=27.5, steer_rate_limit_rear_deg_s=18.0, antenna_x_m=1.31,
                       antenna_y_m=-0.05, tyre_friction_coeff=0.74)


@pytest.fixture
def fit_file(tmp_path):
    return save_params(tmp_path / "fit.json", FIT, std={"mass_kg": 40.0, "yaw_inertia_kgm2": 250.0},
                       model="dynamic-linear", fit={"logs": ["logs/real/turn_20_0.blf"], "rmse": {"yaw_rate_dps": 0.4}})


def _composite(bodies):
    """Mass, CoG (3,) and inertia tensor (3, 3) about the CoG of [(mass, com (3,), R (3, 3), I (3, 3))]."""
    mass = sum(m for m, _, _, _ in bodies)
    cog = sum(m * c for m, c, _, _ in bodies) / mass
    inertia = np.zeros((3, 3))
    for m, c, rot, i_local in bodies:
        d = c - cog
        inertia += rot @ i_local @ rot.T + m * (d @ d * np.eye(3) - np.outer(d, d))
    return mass, cog, inertia


def _expected_cog(p, geometry=TractorGeometry()):
    """The model's CoG in base_link: lr ahead of the rear axle, cog_height above ground."""
    return np.array([p.wheelbase_m - p.cog_to_front_axle_m, 0.0, geometry.cog_height_m - p.rolling_radius_m])


# -- URDF through yourdfpy ----------------------------------------------------------------

def test_urdf_has_the_fitted_mass_cog_and_yaw_inertia(tmp_path, fit_file):
    yourdfpy = pytest.importorskip("yourdfpy")
    out = export_params(fit_file, "urdf", tmp_path / "gtrac.urdf")
    robot = yourdfpy.URDF.load(str(out), load_meshes=False)
    assert robot.validate(), robot.errors
    assert robot.base_link == "base_footprint"
    bodies = []
    for name, link in robot.link_map.items():
        if link.inertial is None:
            continue
        T = robot.get_transform(name, "base_link") @ link.inertial.origin
        bodies.append((link.inertial.mass, T[:3, 3], T[:3, :3], link.inertial.inertia))
        i = link.inertial.inertia  # every link a rigid body: triangle inequalities
        assert i[0, 0] + i[1, 1] >= i[2, 2] and i[0, 0] + i[2, 2] >= i[1, 1] and i[1, 1] + i[2, 2] >= i[0, 0], name
    mass, cog, inertia = _composite(bodies)
    assert mass == pytest.approx(FIT.mass_kg, rel=1e-12)
    np.testing.assert_allclose(cog, _expected_cog(FIT), atol=1e-9)
    assert inertia[2, 2] == pytest.approx(FIT.yaw_inertia_kgm2, rel=1e-10)
    # left-right symmetric: no xy or yz products (xz is not 0: the body's CoG is above the wheels')
    np.testing.assert_allclose(inertia[[0, 1], [1, 2]], 0.0, atol=1e-6)
    # roll < pitch for a long body; both are the estimates'
    assert 0 < inertia[0, 0] < inertia[1, 1]
    text = out.read_text()
    assert "ixx, iyy ESTIMATED (uniform box)" in text and "mass_kg = 5312.5 kg (fitted, std 40)" in text
    assert "fitted to 1 log(s): logs/real/turn_20_0.blf" in text


def test_urdf_joints_carry_the_steering_limits_rates_and_wheel_radius(tmp_path, fit_file):
    yourdfpy = pytest.importorskip("yourdfpy")
    out = export_params(fit_file, "urdf", tmp_path / "gtrac.urdf", geometry=TractorGeometry(track_m=1.9))
    robot = yourdfpy.URDF.load(str(out), load_meshes=False)
    for axle, limit, rate in (("front", 41.5, 27.5), ("rear", 19.25, 18.0)):
        for side, y in (("left", 0.95), ("right", -0.95)):
            j = robot.joint_map[f"{axle}_{side}_steering_joint"]
            assert j.type == "revolute" and list(j.axis) == [0, 0, 1]
            assert j.limit.lower == pytest.approx(-limit * DEG, rel=1e-15)
            assert j.limit.upper == pytest.approx(limit * DEG, rel=1e-15)
            assert j.limit.velocity == pytest.approx(rate * DEG, rel=1e-15)
            assert j.limit.effort > 0
            np.testing.assert_allclose(j.origin[:3, 3], [FIT.wheelbase_m if axle == "front" else 0.0, y, 0.0])
            w = robot.joint_map[f"{axle}_{side}_wheel_joint"]
            assert w.type == "continuous" and list(w.axis) == [0, 1, 0]
            geom = robot.link_map[f"{axle}_{side}_wheel"].collisions[0].geometry.cylinder
            assert geom.radius == FIT.rolling_radius_m
        assert robot.joint_map[f"{axle}_right_steering_joint"].mimic.joint == f"{axle}_left_steering_joint"
    # only the left knuckles are driven; the right ones follow
    assert sorted(robot.actuated_joint_names) == sorted(
        [f"{a}_left_steering_joint" for a in ("front", "rear")]
        + [f"{a}_{s}_wheel_joint" for a in ("front", "rear") for s in ("left", "right")])
    # the wheels stand on the ground: centres rolling_radius_m above base_footprint
    for side in ("left", "right"):
        z = robot.get_transform(f"rear_{side}_wheel", "base_footprint")[2, 3]
        assert z == pytest.approx(FIT.rolling_radius_m)
    # ISO 8855: a positive steering angle turns the wheel to the left (its forward axis gains +y)
    robot.update_cfg({"front_left_steering_joint": 20 * DEG, "rear_left_steering_joint": -6 * DEG})
    for axle, angle in (("front", 20), ("rear", -6)):
        for side in ("left", "right"):
            fwd = robot.get_transform(f"{axle}_{side}_wheel", "base_link")[:3, 0]
            np.testing.assert_allclose(fwd, [math.cos(angle * DEG), math.sin(angle * DEG), 0], atol=1e-12)
    antenna = robot.get_transform("gnss_antenna", "base_link")[:3, 3]
    np.testing.assert_allclose(antenna[:2], [FIT.antenna_x_m, FIT.antenna_y_m])


def test_track_option_moves_the_wheels(tmp_path, fit_file):
    yourdfpy = pytest.importorskip("yourdfpy")
    out = tmp_path / "wide.urdf"
    assert main(["export", str(fit_file), "--to", "urdf", "-o", str(out), "--track-m", "2.05"]) == 0
    robot = yourdfpy.URDF.load(str(out), load_meshes=False)
    assert robot.joint_map["rear_right_steering_joint"].origin[1, 3] == pytest.approx(-1.025)
    assert "track 2.05 m: not a model parameter" in out.read_text()


def test_estimates_are_made_realisable_and_impossible_masses_refused():
    # a low fitted yaw inertia: the box's pitch estimate would break the triangle inequality
    low = tractor_model(FIT.replace(yaw_inertia_kgm2=3200.0))
    ixx, iyy, izz = low.link("base_link").inertia_kgm2
    assert iyy == pytest.approx(ixx + izz) and any("pitch estimate lowered" in n for n in low.notes)
    with pytest.raises(ParamsError, match="yaw_inertia_kgm2 900 kg m\\^2 is below what the wheels"):
        tractor_model(FIT.replace(yaw_inertia_kgm2=900.0))
    with pytest.raises(ParamsError, match="does not exceed the four wheels"):
        tractor_model(FIT.replace(mass_kg=900.0))


# -- libsdformat -----------------------------------------------------------------------------

_CHECKER = r"""
#include <sdf/sdf.hh>
#include <cmath>
#include <iomanip>
#include <iostream>

static void num(double x) { if (std::isfinite(x)) std::cout << x; else std::cout << "null"; }
static void vec(const ignition::math::Vector3d &v) {
  std::cout << "["; num(v.X()); std::cout << ","; num(v.Y()); std::cout << ","; num(v.Z()); std::cout << "]";
}

int main(int argc, char **argv) {
  if (argc != 2) return 2;
  sdf::ParserConfig config;
  config.SetWarningsPolicy(sdf::EnforcementPolicy::ERR);
  config.SetUnrecognizedElementsPolicy(sdf::EnforcementPolicy::ERR);
  config.SetDeprecatedElementsPolicy(sdf::EnforcementPolicy::ERR);
  sdf::Root root;
  sdf::Errors errors = root.Load(argv[1], config);
  for (const auto &e : errors) std::cerr << "error: " << e.Message() << "\n";
  if (!errors.empty()) return 1;
  const sdf::Model *model = root.Model();
  if (!model) { std::cerr << "error: no model\n"; return 1; }
  std::cout << std::setprecision(17) << "{\"version\":\"" << root.Version() << "\",\"links\":[";
  for (uint64_t i = 0; i < model->LinkCount(); ++i) {
    const sdf::Link *link = model->LinkByIndex(i);
    ignition::math::Pose3d pose;
    sdf::Errors pe = link->SemanticPose().Resolve(pose, "__model__");
    if (!pe.empty()) { std::cerr << "error: " << pe[0].Message() << "\n"; return 1; }
    const auto &mm = link->Inertial().MassMatrix();
    if (!mm.IsValid()) { std::cerr << "error: invalid inertia of " << link->Name() << "\n"; return 1; }
    std::cout << (i ? "," : "") << "{\"name\":\"" << link->Name() << "\",\"xyz\":"; vec(pose.Pos());
    std::cout << ",\"rpy\":"; vec(pose.Rot().Euler());
    std::cout << ",\"mass\":"; num(mm.Mass()); std::cout << ",\"com\":"; vec(link->Inertial().Pose().Pos());
    std::cout << ",\"com_rpy\":"; vec(link->Inertial().Pose().Rot().Euler());
    std::cout << ",\"inertia\":["; num(mm.Ixx()); std::cout << ","; num(mm.Iyy()); std::cout << ","; num(mm.Izz());
    std::cout << ","; num(mm.Ixy()); std::cout << ","; num(mm.Ixz()); std::cout << ","; num(mm.Iyz()); std::cout << "]}";
  }
  std::cout << "],\"joints\":[";
  for (uint64_t i = 0; i < model->JointCount(); ++i) {
    const sdf::Joint *j = model->JointByIndex(i);
    ignition::math::Pose3d pose;
    sdf::Errors pe = j->SemanticPose().Resolve(pose, "__model__");
    if (!pe.empty()) { std::cerr << "error: " << pe[0].Message() << "\n"; return 1; }
    std::cout << (i ? "," : "") << "{\"name\":\"" << j->Name() << "\",\"type\":" << static_cast<int>(j->Type())
              << ",\"parent\":\"" << j->ParentLinkName() << "\",\"child\":\"" << j->ChildLinkName() << "\",\"xyz\":";
    vec(pose.Pos());
    if (const sdf::JointAxis *a = j->Axis(0)) {
      ignition::math::Vector3d axis;
      sdf::Errors ae = a->ResolveXyz(axis, "__model__");
      if (!ae.empty()) { std::cerr << "error: " << ae[0].Message() << "\n"; return 1; }
      std::cout << ",\"axis\":"; vec(axis);
      std::cout << ",\"lower\":"; num(a->Lower()); std::cout << ",\"upper\":"; num(a->Upper());
      std::cout << ",\"effort\":"; num(a->Effort()); std::cout << ",\"velocity\":"; num(a->MaxVelocity());
    }
    std::cout << "}";
  }
  std::cout << "],\"frames\":[";
  for (uint64_t i = 0; i < model->FrameCount(); ++i) {
    const sdf::Frame *f = model->FrameByIndex(i);
    ignition::math::Pose3d pose;
    sdf::Errors pe = f->SemanticPose().Resolve(pose, "__model__");
    if (!pe.empty()) { std::cerr << "error: " << pe[0].Message() << "\n"; return 1; }
    std::cout << (i ? "," : "") << "{\"name\":\"" << f->Name() << "\",\"xyz\":"; vec(pose.Pos()); std::cout << "}";
  }
  std::cout << "]}\n";
  return 0;
}
"""


@pytest.fixture(scope="module")
def sdformat_checker(request, tmp_path_factory):
    """The compiled libsdformat checker (cached across runs by its source's hash)."""
    cxx = shutil.which("g++") or shutil.which("c++")
    pkg = shutil.which("pkg-config")
    if cxx is None or pkg is None:
        pytest.skip("no C++ compiler or pkg-config: cannot build the libsdformat checker")
    flags = subprocess.run([pkg, "--cflags", "--libs", "sdformat12"], capture_output=True, text=True)
    if flags.returncode != 0:
        pytest.skip("libsdformat 12 is not installed (Debian: apt-get install libsdformat-dev)")
    key = hashlib.sha256((_CHECKER + flags.stdout).encode()).hexdigest()[:16]
    cache = getattr(request.config, "cache", None)  # None under -p no:cacheprovider
    folder = cache.mkdir("gtrac_sdformat_checker") if cache is not None else tmp_path_factory.mktemp("sdformat")
    exe = folder / f"check-{key}"
    if not exe.exists():
        src = folder / f"check-{key}.cc"
        src.write_text(_CHECKER)
        build = subprocess.run([cxx, "-O1", "-o", str(exe), str(src), *flags.stdout.split()],
                               capture_output=True, text=True)
        if build.returncode != 0:
            pytest.fail(f"the libsdformat checker does not build:\n{build.stderr[-2000:]}")

    def check(path):
        r = subprocess.run([str(exe), str(path)], capture_output=True, text=True, timeout=600)
        assert r.returncode == 0 and r.stderr == "", r.stderr
        return json.loads(r.stdout)

    return check


def _rot(rpy):
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("xyz", rpy).as_matrix()


def _sdf_composite(model):
    bodies = []
    for link in model["links"]:
        rot = _rot(link["rpy"]) @ _rot(link["com_rpy"])
        com = np.array(link["xyz"]) + _rot(link["rpy"]) @ np.array(link["com"])
        ixx, iyy, izz, ixy, ixz, iyz = link["inertia"]
        bodies.append((link["mass"], com, rot, np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])))
    return _composite(bodies)


def test_sdf_is_valid_sdformat_with_the_fitted_mass_properties(tmp_path, fit_file, sdformat_checker):
    out = export_params(fit_file, "sdf", tmp_path / "gtrac.sdf")
    model = sdformat_checker(out)
    assert model["version"] == "1.9"  # read as 1.7 and converted without a warning
    mass, cog, inertia = _sdf_composite(model)
    assert mass == pytest.approx(FIT.mass_kg, rel=1e-12)
    # the model frame is on the ground: base_link at rolling_radius_m
    np.testing.assert_allclose(cog, _expected_cog(FIT) + [0, 0, FIT.rolling_radius_m], atol=1e-9)
    assert inertia[2, 2] == pytest.approx(FIT.yaw_inertia_kgm2, rel=1e-10)
    joints = {j["name"]: j for j in model["joints"]}
    for axle, limit, rate in (("front", 41.5, 27.5), ("rear", 19.25, 18.0)):
        for side in ("left", "right"):
            j = joints[f"{axle}_{side}_steering_joint"]
            assert j["parent"] == "base_link" and j["child"] == f"{axle}_{side}_knuckle"
            np.testing.assert_allclose(j["axis"], [0, 0, 1])
            assert j["lower"] == pytest.approx(-limit * DEG, rel=1e-15) and j["upper"] == pytest.approx(limit * DEG, rel=1e-15)
            assert j["velocity"] == pytest.approx(rate * DEG, rel=1e-15) and j["effort"] > 0
            np.testing.assert_allclose(j["xyz"][0], FIT.wheelbase_m if axle == "front" else 0.0, atol=1e-12)
            w = joints[f"{axle}_{side}_wheel_joint"]
            np.testing.assert_allclose(w["axis"], [0, 1, 0])
            assert w["xyz"][2] == pytest.approx(FIT.rolling_radius_m)  # wheel centre above the ground
    frames = {f["name"]: f for f in model["frames"]}
    np.testing.assert_allclose(frames["gnss_antenna"]["xyz"][:2], [FIT.antenna_x_m, FIT.antenna_y_m])
    # the wheels' friction is the fitted friction circle's
    tree = ET.parse(out)
    mus = [float(e.text) for e in tree.iter("mu")]
    assert len(mus) == 4 and set(mus) == {FIT.tyre_friction_coeff}
    assert "must follow front_left_steering_joint (SDFormat 1.7 has no mimic)" in out.read_text()


def test_urdf_loads_in_gazebos_reader_with_the_same_mass(tmp_path, fit_file, sdformat_checker):
    out = export_params(fit_file, "urdf", tmp_path / "gtrac.urdf")
    model = sdformat_checker(out)  # libsdformat's URDF parser, as gz-sim uses it
    mass, cog, inertia = _sdf_composite(model)
    assert mass == pytest.approx(FIT.mass_kg, rel=1e-12)
    assert inertia[2, 2] == pytest.approx(FIT.yaw_inertia_kgm2, rel=1e-10)
    assert {j["name"] for j in model["joints"]} >= {"front_left_steering_joint", "rear_right_wheel_joint"}


def test_sdf_checker_rejects_what_the_specification_does(tmp_path, fit_file, sdformat_checker):
    """The checker is not a rubber stamp: an unknown element and a bad inertia fail."""
    good = export_params(fit_file, "sdf", tmp_path / "gtrac.sdf").read_text()
    for bad_text in (good.replace('<link name="base_link">', '<link name="base_link"><spin_rate>1</spin_rate>', 1),
                     good.replace("<izz>", "<izz>-", 1)):
        bad = tmp_path / "bad.sdf"
        bad.write_text(bad_text)
        with pytest.raises(AssertionError, match="error"):
            sdformat_checker(bad)
