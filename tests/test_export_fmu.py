"""``--to fmu``: an FMI 2.0 co-simulation FMU, validated and stepped by fmpy, and by a C host.

fmpy runs in a fresh Python process (as a simulation tool would), so the FMU imports its
slave and the model from its own resources.  Its outputs are compared with
:func:`gtrac_id.model.integrate` for the same inputs, parameters and start state.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest

from gtrac_id.export import export_params
from gtrac_id.export.fmu_slave import INPUTS, output_names
from gtrac_id.model import OUTPUT_NAMES, Params, initial_state, save_params, simulate
from gtrac_id.model.params import PARAM_NAMES
from gtrac_id.model.integrate import limit_acceleration

fmpy = pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")

FIT = Params().replace(mass_kg=5312.123456789012, yaw_inertia_kgm2=7012.5, cornering_stiffness_front_n_per_rad=91000.0,
                       steer_time_constant_front_s=0.27, steer_rate_limit_rear_deg_s=17.5, rolling_radius_m=0.731,
                       engine_torque_scale=0.93, antenna_x_m=1.1 / 3)

# Run in a separate interpreter: cases of (start values, communication step, inputs (n, 4)).
_RUNNER = r"""
import json, sys
import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

spec = json.load(open(sys.argv[1]))
md = read_model_description(spec["fmu"])
vr = {v.name: v.valueReference for v in md.modelVariables}
kind = {v.name: v.type for v in md.modelVariables}
folder = extract(spec["fmu"])
result = {}
for k, case in enumerate(spec["cases"]):
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=f"case{k}")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    for name, value in case["start"].items():
        if kind[name] == "Integer":
            fmu.setInteger([vr[name]], [int(value)])
        elif kind[name] == "Boolean":
            fmu.setBoolean([vr[name]], [bool(value)])
        else:
            fmu.setReal([vr[name]], [float(value)])
    fmu.exitInitializationMode()
    outs = [vr[n] for n in spec["outputs"]]
    ins = [vr[n] for n in spec["inputs"]]
    rows, t = [], 0.0
    for u in case["u"]:
        fmu.setReal(ins, u)
        rows.append(fmu.getReal(outs))  # the outputs at t, with the inputs of t (as simulate gives them)
        fmu.doStep(currentCommunicationPoint=t, communicationStepSize=case["h"])
        t += case["h"]
    result[f"case{k}"] = np.array(rows)
    fmu.terminate()
    fmu.freeInstance()
np.savez(spec["out"], **result)
"""


def _run_fmu(tmp_path: Path, fmu: Path, cases: list[dict]) -> list[np.ndarray]:
    runner = tmp_path / "runner.py"
    runner.write_text(_RUNNER)
    spec = tmp_path / "spec.json"
    out = tmp_path / "fmu_out.npz"
    spec.write_text(json.dumps({"fmu": str(fmu), "out": str(out), "inputs": list(INPUTS),
                                "outputs": list(output_names()),
                                "cases": [{**c, "u": np.asarray(c["u"]).tolist()} for c in cases]}))
    r = subprocess.run([sys.executable, str(runner), str(spec)], capture_output=True, text=True, timeout=300,
                       cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    data = np.load(out)
    return [data[f"case{k}"] for k in range(len(cases))]


def _profile(t: np.ndarray) -> np.ndarray:
    """Inputs (n, 4): steer steps on both axles, a speed step, no acceleration limit."""
    return np.c_[np.where(t >= 1.0, 20.0, 0.0) - np.where(t >= 4.0, 35.0, 0.0), np.where(t >= 2.0, -6.0, 0.0),
                 np.where(t >= 0.5, 1.5, 0.0) + np.where(t >= 3.0, 1.0, 0.0), np.zeros_like(t)]


def _reference(sim: dict, t: np.ndarray, dt: float) -> np.ndarray:
    idx = np.round((t - t[0]) / dt).astype(int)
    return np.column_stack([sim[n][idx] for n in OUTPUT_NAMES])


def _assert_same(fmu_rows: np.ndarray, ref: np.ndarray, rtol: float, atol: float) -> None:
    assert fmu_rows.shape == ref.shape
    for i, name in enumerate(OUTPUT_NAMES):
        a, b = fmu_rows[:, i], ref[:, i]
        if name in ("heading_deg", "course_deg"):  # compass: compare modulo 360
            a, b = np.unwrap(a, period=360.0), np.unwrap(b, period=360.0)
        np.testing.assert_allclose(a, b, rtol=rtol, atol=atol, err_msg=name)


@pytest.fixture(scope="module")
def fitted_fmu(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fmu")
    src = save_params(folder / "fit.json", FIT, std={"mass_kg": 41.0}, model="dynamic-linear")
    return export_params(src, "fmu", folder / "gtrac.fmu"), src


def test_fmu_is_a_valid_fmi2_cosimulation_fmu(fitted_fmu):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    fmu, _ = fitted_fmu
    assert validate_fmu(str(fmu)) == []  # fmpy's check against the FMI 2.0 schema and rules
    md = read_model_description(str(fmu))
    assert md.fmiVersion == "2.0" and md.coSimulation is not None and md.modelExchange is None
    assert md.coSimulation.modelIdentifier == "GtracTwin"
    var = {v.name: v for v in md.modelVariables}
    for name in PARAM_NAMES:  # every parameter, starting at the file's value to the last digit
        assert var[name].causality == "parameter" and float(var[name].start) == getattr(FIT, name), name
    assert var["mass_kg"].unit == "kg" and var["yaw_inertia_kgm2"].unit == "kg.m2"
    assert int(var["model_level"].start) == 2 and var["stepped_transmission"].start in ("false", False)
    assert [v.name for v in md.modelVariables if v.causality == "input"] == list(INPUTS)
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    assert outputs == list(output_names()) and {"x_m", "y_m", "heading_deg", "yaw_rate_dps", "ground_speed_mps",
                                                "front_axle_angle_deg", "engine_speed_rpm"} <= set(outputs)
    assert var["yaw_rate_dps"].unit == "deg/s" and var["speed_cmd_mps"].unit == "m/s"
    names = zipfile.ZipFile(fmu).namelist()
    assert {"binaries/linux64/GtracTwin.so", "binaries/win64/GtracTwin.dll", "resources/gtrac_twin_slave.py",
            "resources/gtrac_id/model/vehicle.py", "resources/gtrac_twin_params.json"} <= set(names)


def test_fmu_steps_exactly_like_simulate(tmp_path, fitted_fmu):
    fmu, _ = fitted_fmu
    h, dt = 0.01, 0.001
    t = np.arange(600) * h
    u = _profile(t)
    # case B: other start values, a parameter changed through the FMU, the acceleration limit
    start_b = {"mass_kg": 6100.0, "initial_speed_mps": 2.0, "initial_heading_deg": 30.0, "initial_x_m": 5.0,
               "initial_y_m": -3.0, "initial_front_axle_angle_deg": 4.0}
    u_b = u.copy()
    u_b[:, 2] = np.where(t >= 1.0, 4.0, 2.0)
    u_b[:, 3] = 0.5
    # case C: communication steps that are not a multiple of the internal step
    h_c = 0.0125
    t_c = np.arange(320) * h_c
    rows_a, rows_b, rows_c = _run_fmu(tmp_path, fmu, [
        {"start": {}, "h": h, "u": u}, {"start": start_b, "h": h, "u": u_b}, {"start": {}, "h": h_c, "u": _profile(t_c)}])

    sim_a = simulate("dynamic-linear", FIT, t, u[:, :3], dt=dt, jit=False)
    _assert_same(rows_a, _reference(sim_a, t, dt), rtol=1e-12, atol=1e-9)
    assert np.ptp(rows_a[:, OUTPUT_NAMES.index("x_m")]) > 5 and np.ptp(rows_a[:, OUTPUT_NAMES.index("yaw_rate_dps")]) > 10

    params_b = FIT.replace(mass_kg=6100.0)
    x0 = initial_state(2, params_b, speed_mps=2.0, front_deg=4.0, x_m=5.0, y_m=-3.0, yaw_deg=90.0 - 30.0)
    ramped = limit_acceleration(t, u_b[:, 2], 0.5, v0=2.0)  # the tractor's speed controller
    assert ramped[150] == pytest.approx(2.255)  # 51 samples of 10 ms at 0.5 m/s^2 since the step at 1.0 s
    sim_b = simulate("dynamic-linear", params_b, t, np.c_[u_b[:, :2], ramped], x0=x0, dt=dt, jit=False)
    _assert_same(rows_b, _reference(sim_b, t, dt), rtol=1e-12, atol=1e-9)

    # C: the remainders are integrated (dropping them would lose 4 % of the time: metres by the end)
    sim_c = simulate("dynamic-linear", FIT, t_c, _profile(t_c)[:, :3], dt=0.0005, jit=False)
    ref_c = _reference(sim_c, t_c, 0.0005)
    for name, tol in (("x_m", 1e-5), ("y_m", 1e-5), ("yaw_rate_dps", 1e-3), ("front_axle_angle_deg", 1e-3)):
        i = OUTPUT_NAMES.index(name)
        assert np.max(np.abs(rows_c[:, i] - ref_c[:, i])) < tol, name


@pytest.mark.parametrize("model, transmission", [("kinematic", "stepped"), ("dynamic-lugre", "cvt")])
def test_fmu_of_other_levels_and_the_stepped_box(tmp_path, model, transmission):
    src = save_params(tmp_path / "p.json", FIT, model=model, transmission=transmission)
    fmu = export_params(src, "fmu", tmp_path / "p.fmu")
    h, dt = 0.01, 0.001
    t = np.arange(300) * h
    u = _profile(t)
    u[:, 2] *= 3  # up to 7.5 m/s: the stepped box shifts
    (rows,) = _run_fmu(tmp_path, fmu, [{"start": {}, "h": h, "u": u}])
    from gtrac_id.model import ModelOptions

    sim = simulate(model, FIT, t, u[:, :3], dt=dt, jit=False, options=ModelOptions(transmission=transmission))
    _assert_same(rows, _reference(sim, t, dt), rtol=1e-11, atol=1e-8)


def test_fmu_runs_in_a_host_that_is_not_python(tmp_path, fitted_fmu):
    """As Simulink or Dymola load it: a C master, libpython preloaded, numpy/casadi on PYTHONPATH."""
    cc = shutil.which("gcc") or shutil.which("cc")
    libdir, ldlib = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY")
    if cc is None:
        pytest.skip("no C compiler for the C host")
    if not sysconfig.get_config_var("Py_ENABLE_SHARED") or not (Path(libdir) / ldlib).exists():
        pytest.skip("this Python has no shared libpython to preload")
    from fmpy import extract, read_model_description

    fmu, _ = fitted_fmu
    host = tmp_path / "host"
    headers = Path(fmpy.__file__).parent / "c-code"
    src = tmp_path / "host.c"
    src.write_text(_C_HOST)
    build = subprocess.run([cc, "-O1", f"-I{headers}", "-o", str(host), str(src), "-ldl"], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    folder = Path(extract(str(fmu), unzipdir=str(tmp_path / "unzipped")))
    h, t = 0.01, np.arange(300) * 0.01
    u = _profile(t)[:, :3]
    names = ("x_m", "y_m", "heading_deg", "yaw_rate_dps", "engine_speed_rpm", "front_axle_angle_deg")
    site = [p for p in sys.path if p.endswith("site-packages")]
    env = {"PATH": "/usr/bin:/bin", "LD_PRELOAD": str(Path(libdir) / ldlib),
           "PYTHONHOME": sys.base_prefix, "PYTHONPATH": ":".join(site)}
    args = [str(host), str(folder / "binaries" / "linux64" / "GtracTwin.so"), md.guid, (folder / "resources").as_uri(),
            str(len(t)), repr(h)] + [str(vr[n]) for n in INPUTS[:3]] + [str(vr[n]) for n in names]
    r = subprocess.run(args, input="\n".join(" ".join(repr(float(x)) for x in row) for row in u) + "\n",
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    rows = np.array([[float(x) for x in line.split()] for line in r.stdout.splitlines()])
    sim = simulate("dynamic-linear", FIT, t, u, dt=0.001, jit=False)
    idx = np.round(t / 0.001).astype(int)
    for i, name in enumerate(names):
        np.testing.assert_allclose(rows[:, i], sim[name][idx], rtol=1e-12, atol=1e-9, err_msg=name)


def test_fmu_of_a_partial_file_needs_allow_defaults(tmp_path):
    src = tmp_path / "partial.json"
    src.write_text(json.dumps({"model": "kinematic", "parameters": {"mass_kg": {"value": 5100.0}}}))
    from gtrac_id.errors import ParamsError

    with pytest.raises(ParamsError, match="missing parameters that --to fmu needs: wheelbase_m"):
        export_params(src, "fmu", tmp_path / "x.fmu")
    fmu = export_params(src, "fmu", tmp_path / "x.fmu", allow_defaults=True)
    from fmpy import read_model_description

    var = {v.name: v for v in read_model_description(str(fmu)).modelVariables}
    assert float(var["mass_kg"].start) == 5100.0 and int(var["model_level"].start) == 1
    assert float(var["wheelbase_m"].start) == Params().wheelbase_m
    assert math.isfinite(float(var["internal_step_s"].start))


_C_HOST = r"""
/* A minimal FMI 2.0 co-simulation master in C (not Python, as Simulink or Dymola are). */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...) {
  va_list args; va_start(args, message); fprintf(stderr, "[%s] ", category); vfprintf(stderr, message, args);
  fprintf(stderr, "\n"); va_end(args);
}

#define LOAD(f) f##TYPE *f = (f##TYPE *)dlsym(lib, #f); if (!f) { fprintf(stderr, "no %s\n", #f); return 3; }

/* host BINARY GUID RESOURCE_URI N H VR_IN0 VR_IN1 VR_IN2 VR_OUT...; N lines of 3 inputs on stdin */
int main(int argc, char **argv) {
  if (argc < 10) return 2;
  void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
  if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 3; }
  LOAD(fmi2Instantiate) LOAD(fmi2SetupExperiment) LOAD(fmi2EnterInitializationMode)
  LOAD(fmi2ExitInitializationMode) LOAD(fmi2SetReal) LOAD(fmi2GetReal) LOAD(fmi2DoStep)
  LOAD(fmi2Terminate) LOAD(fmi2FreeInstance)
  fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
  fmi2Component c = fmi2Instantiate("host", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, fmi2True);
  if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 4; }
  int n = atoi(argv[4]); double h = atof(argv[5]);
  fmi2ValueReference vin[3];
  for (int i = 0; i < 3; ++i) vin[i] = (fmi2ValueReference)atoi(argv[6 + i]);
  int nout = argc - 9;
  fmi2ValueReference *vout = malloc(sizeof(fmi2ValueReference) * nout);
  double *y = malloc(sizeof(double) * nout);
  for (int i = 0; i < nout; ++i) vout[i] = (fmi2ValueReference)atoi(argv[9 + i]);
  if (fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) > fmi2Warning) return 5;
  if (fmi2EnterInitializationMode(c) > fmi2Warning || fmi2ExitInitializationMode(c) > fmi2Warning) return 5;
  for (int k = 0; k < n; ++k) {
    double u[3];
    if (scanf("%lf %lf %lf", &u[0], &u[1], &u[2]) != 3) return 6;
    if (fmi2SetReal(c, vin, 3, u) > fmi2Warning || fmi2GetReal(c, vout, nout, y) > fmi2Warning) return 7;
    for (int i = 0; i < nout; ++i) printf(i ? " %.17g" : "%.17g", y[i]);
    printf("\n");
    if (fmi2DoStep(c, k * h, h, fmi2True) > fmi2Warning) return 8;
  }
  fmi2Terminate(c);
  fmi2FreeInstance(c);
  return 0;
}
"""
