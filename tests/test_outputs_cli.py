"""Outputs through the real command line, written as the hostile user of issue 18 would.

* A symbolic link planted at the temporary name an output is going to use (the test
  plants it the moment the name is drawn, as an attacker who guessed it), at the fixed
  names older versions used (``OUT.partial``) and at the target itself never gets written
  through: the victim file is unchanged, for every command that writes.
* Two decodes racing to one ``-o``: both exit 0 and the output reads back as one decode.
* ``--dataset`` removes only the files its index says it wrote, never a user's file.
* No command writes over one of its inputs (also through a symbolic or a hard link).
* SIGINT and SIGTERM (subprocesses, at whatever moment): exit 130, one line, the
  target absent or as it was, no temporary file left; a fit writes no params file.
* A fit that does not converge writes only ``X.unconverged.json``, exit 1.
* OS errors are one line naming the file, exit 1; usage errors one line, exit 2;
  every subcommand's ``--help`` works; a broken manifest beside the logs is an error.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gtrac_id import outputs
from gtrac_id.cli import COMMANDS, main
from gtrac_id.outputs import TEMP_SUFFIX

REPO = Path(__file__).resolve().parents[1]
LOGS = REPO / "logs"
SMALL = LOGS / "real" / "acceleration.log.gz"  # 105 kB, decodes in 0.1 s
SMALL_TWIN = LOGS / "twin" / "acceleration.blf"
PARAMS = LOGS / "real" / "params_used.json"
#: An interrupted command that has not ended after this long hangs: a bound on a hang, not a
#: speed (how soon a command stops on a busy machine is no test's business), s.
HANG_S = 300.0
VICTIM = b"the victim's own precious bytes\n"
SLOW = os.environ.get("GTRAC_ID_SLOW_TESTS") == "1"


def cli(capsys, *args) -> tuple[int, str, str]:
    """``main([...])`` in this process: (status, stdout, stderr)."""
    status = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return status, out, err


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    assert "internal error" not in lines[0] and "Traceback" not in err, err
    return lines[0]


def temps(folder: Path) -> list[str]:
    """Temporary files left behind (not the links an attacker planted at such names)."""
    return sorted(str(p) for p in Path(folder).rglob("*") if p.name.endswith(TEMP_SUFFIX) and not p.is_symlink())


def digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture(autouse=True)
def _clean_interrupt_flag():
    outputs.clear_interrupt()
    yield
    outputs.clear_interrupt()


@pytest.fixture
def victim(tmp_path) -> Path:
    d = tmp_path / "elsewhere"
    d.mkdir()
    v = d / "victim.txt"
    v.write_bytes(VICTIM)
    return v


@pytest.fixture
def planted(monkeypatch, victim):
    """Plant a link to the victim at the first temporary name drawn for each target (an
    attacker who guessed it): the output must draw another, the victim stays."""
    real = outputs._temporary_name
    seen: dict[str, list[Path]] = {}
    import gtrac_id.outputs as mod

    original_init = mod.AtomicOutput.__init__

    def predicted(name):
        tmp = real(name)
        seen.setdefault(name, [])
        return tmp

    # wrap __init__ to know the folder: plant at folder / name before the open
    def init(self, path, *a, **k):
        folder = Path(path).parent

        def plant_then(name):
            tmp = real(name)
            if name not in seen and folder.is_dir():
                os.symlink(victim, folder / tmp)
                seen[name] = [folder / tmp]
            return tmp

        monkeypatch.setattr(mod, "_temporary_name", plant_then)
        try:
            original_init(self, path, *a, **k)
        finally:
            monkeypatch.setattr(mod, "_temporary_name", predicted)

    monkeypatch.setattr(mod.AtomicOutput, "__init__", init)
    return seen


def plant_fixed(target: Path, victim: Path) -> list[Path]:
    """Links at the names an older gtrac-id (and other tools) used for a temporary file."""
    target.parent.mkdir(parents=True, exist_ok=True)
    names = [f"{target.name}.partial", f".{target.name}.partial", f"{target.name}.tmp", f".{target.name}.tmp"]
    links = []
    for n in names:
        p = target.parent / n
        os.symlink(victim, p)
        links.append(p)
    return links


def assert_victim_safe(victim: Path, *folders: Path) -> None:
    assert victim.read_bytes() == VICTIM
    for f in folders:
        assert temps(f) == []


# --- 1. symbolic links are never written through ------------------------------------------------


@pytest.mark.parametrize("suffix", [".parquet", ".csv", ".mcap"])
def test_decode_never_writes_through_a_planted_link(tmp_path, capsys, victim, planted, suffix):
    out = tmp_path / "out" / f"a{suffix}"
    links = plant_fixed(out, victim)
    status, _, err = cli(capsys, "decode", SMALL, "-o", out, "-q", "-j", "1")
    assert status == 0, err
    assert planted, "no temporary name was drawn"
    assert_victim_safe(victim, out.parent)
    assert out.stat().st_size > 1000 and not out.is_symlink()
    assert all(p.is_symlink() for p in links)


@pytest.mark.parametrize("suffix", [".parquet", ".csv", ".mcap"])
def test_decode_replaces_a_link_at_the_target_and_leaves_what_it_pointed_to(tmp_path, capsys, victim, suffix):
    out = tmp_path / f"a{suffix}"
    os.symlink(victim, out)
    status, _, err = cli(capsys, "decode", SMALL, "-o", out, "-q", "-j", "1")
    assert status == 0, err
    assert_victim_safe(victim, tmp_path)
    assert not out.is_symlink() and out.stat().st_size > 1000


def test_decode_summary_json_never_writes_through_a_link(tmp_path, capsys, victim, planted):
    out, summary = tmp_path / "a.parquet", tmp_path / "s.json"
    plant_fixed(summary, victim)
    status, _, err = cli(capsys, "decode", SMALL, "-o", out, "--summary-json", summary, "-q", "-j", "1")
    assert status == 0, err
    assert_victim_safe(victim, tmp_path)
    assert json.loads(summary.read_text())["frames"] > 0


@pytest.mark.parametrize("suffix", [".asc", ".log", ".blf", ".csv", ".mcap"])
def test_simulate_never_writes_through_a_link(tmp_path, capsys, victim, planted, suffix):
    out = tmp_path / f"x{suffix}"
    plant_fixed(out, victim)
    status, _, err = cli(capsys, "simulate", "--scenario", "acceleration", "--model", "kinematic", "-o", out)
    assert status == 0, err
    assert planted
    assert_victim_safe(victim, tmp_path)
    assert out.stat().st_size > 1000


def test_simulate_link_at_the_target(tmp_path, capsys, victim):
    out = tmp_path / "x.asc"
    os.symlink(victim, out)
    status, _, err = cli(capsys, "simulate", "--scenario", "acceleration", "--model", "kinematic", "-o", out)
    assert status == 0, err
    assert_victim_safe(victim, tmp_path)
    assert not out.is_symlink()


def test_metrics_json_never_writes_through_a_link(tmp_path, capsys, victim, planted):
    out = tmp_path / "m.json"
    plant_fixed(out, victim)
    status, _, err = cli(capsys, "metrics", SMALL, "--json", out, "-j", "1")
    assert status == 0, err
    assert planted
    assert_victim_safe(victim, tmp_path)
    assert json.loads(out.read_text())


@pytest.mark.parametrize("fmt, suffix", [("json", ".json"), ("yaml", ".yaml"), ("urdf", ".urdf"), ("sdf", ".sdf"),
                                         ("twin", ".json")])
def test_export_never_writes_through_a_link(tmp_path, capsys, victim, planted, fmt, suffix):
    out = tmp_path / f"p{suffix}"
    plant_fixed(out, victim)
    status, _, err = cli(capsys, "export", PARAMS, "--to", fmt, "-o", out)
    assert status == 0, err
    assert planted
    assert_victim_safe(victim, tmp_path)
    assert out.stat().st_size > 100


def test_export_link_at_the_target(tmp_path, capsys, victim):
    out = tmp_path / "p.json"
    os.symlink(victim, out)
    status, _, err = cli(capsys, "export", PARAMS, "--to", "json", "-o", out)
    assert status == 0, err
    assert_victim_safe(victim, tmp_path)


def test_report_never_writes_through_a_link(tmp_path, capsys, victim, planted):
    out = tmp_path / "r.html"
    plant_fixed(out, victim)
    plant_fixed(out.with_suffix(".pdf"), victim)
    status, _, err = cli(capsys, "report", SMALL, SMALL_TWIN, "-o", out, "--pdf", "-q", "-j", "1")
    assert status == 0, err
    assert len(planted) >= 2  # the HTML's and the PDF's temporary files
    assert_victim_safe(victim, tmp_path)
    assert out.read_text().lstrip().lower().startswith("<!doctype html")
    assert out.with_suffix(".pdf").read_bytes().startswith(b"%PDF")


def test_report_links_at_both_targets(tmp_path, capsys, victim):
    out = tmp_path / "r.html"
    os.symlink(victim, out)
    os.symlink(victim, out.with_suffix(".pdf"))
    status, _, err = cli(capsys, "report", SMALL, SMALL_TWIN, "-o", out, "--pdf", "-q", "-j", "1")
    assert status == 0, err
    assert_victim_safe(victim, tmp_path)
    assert not out.is_symlink() and not out.with_suffix(".pdf").is_symlink()


# --- 2. never over an input --------------------------------------------------------------------


@pytest.fixture(scope="module")
def csv_and_mcap_logs(tmp_path_factory) -> dict[str, Path]:
    """acceleration.log.gz converted to a CSV and an MCAP CAN log."""
    from gtrac_id.can.io import read_log, write_log

    d = tmp_path_factory.mktemp("logs")
    chunks = list(read_log(SMALL))
    out = {}
    for suffix in ("csv", "mcap"):
        p = d / f"x.{suffix}"
        write_log(p, chunks)
        out[suffix] = p
    return out


def _refused(capsys, args, protected: Path) -> None:
    before = digest(protected)
    status, out, err = cli(capsys, *args)
    line = one_line(err)
    assert status == 2, err
    assert "is an input of this command" in line, line
    assert digest(protected) == before
    assert temps(protected.parent) == []


@pytest.mark.parametrize("kind", ["csv", "mcap"])
@pytest.mark.parametrize("how", ["same", "symlink", "hardlink"])
def test_decode_refuses_to_write_over_its_log(tmp_path, capsys, csv_and_mcap_logs, kind, how):
    log = tmp_path / f"y.{kind}"
    shutil.copy(csv_and_mcap_logs[kind], log)
    out = {"same": log, "symlink": tmp_path / f"link.{kind}", "hardlink": tmp_path / f"hard.{kind}"}[how]
    if how == "symlink":
        os.symlink(log, out)
    elif how == "hardlink":
        os.link(log, out)
    _refused(capsys, ["decode", log, "-o", out, "-q", "-j", "1"], log)


def test_decode_refuses_summary_over_its_log(tmp_path, capsys, csv_and_mcap_logs):
    log = tmp_path / "y.csv"
    shutil.copy(csv_and_mcap_logs["csv"], log)
    _refused(capsys, ["decode", log, "-o", tmp_path / "o.parquet", "--summary-json", log, "-q", "-j", "1"], log)
    assert not (tmp_path / "o.parquet").exists()


@pytest.mark.parametrize("how", ["same", "symlink", "hardlink"])
def test_export_refuses_to_write_over_its_params(tmp_path, capsys, how):
    p = tmp_path / "p.json"
    shutil.copy(PARAMS, p)
    out = {"same": p, "symlink": tmp_path / "link.json", "hardlink": tmp_path / "hard.json"}[how]
    if how == "symlink":
        os.symlink(p, out)
    elif how == "hardlink":
        os.link(p, out)
    _refused(capsys, ["export", p, "--to", "json", "-o", out], p)


def test_metrics_refuses_to_write_over_its_log(tmp_path, capsys):
    log = tmp_path / "a.log.gz"
    shutil.copy(SMALL, log)
    _refused(capsys, ["metrics", log, "--json", log, "-j", "1"], log)


def test_simulate_refuses_to_write_over_its_params(tmp_path, capsys):
    p = tmp_path / "p.json"
    shutil.copy(PARAMS, p)
    os.symlink(p, tmp_path / "p.asc")
    _refused(capsys, ["simulate", "--params", p, "--scenario", "acceleration", "-o", tmp_path / "p.asc"], p)


def test_report_refuses_to_write_over_its_log(tmp_path, capsys):
    log = tmp_path / "a.log.gz"
    shutil.copy(SMALL, log)
    os.link(log, tmp_path / "r.html")
    _refused(capsys, ["report", log, "-o", tmp_path / "r.html", "-q", "-j", "1"], log)


def test_fit_refuses_to_write_over_its_start_values(tmp_path, capsys):
    p = tmp_path / "p.json"
    shutil.copy(PARAMS, p)
    _refused(capsys, ["fit", SMALL, "--params", p, "-o", p, "-q", "-j", "1"], p)


# --- 5. errors: one line -----------------------------------------------------------------------


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_subcommand_help_works(capsys, name):
    status, out, err = cli(capsys, name, "--help")
    assert status == 0, err
    assert out.startswith(f"usage: gtrac-id {name}") and err == ""


#: What a subcommand's ``--help`` must not import (seconds of start-up: python-can's import
#: loads asammdf and pandas, 1.5 s here).  ``export`` lists its targets with the model's
#: parameter defaults and imports CasADi for them.
HEAVY = ("casadi", "can", "matplotlib", "pandas", "pyarrow", "scipy", "distributed")


@pytest.mark.parametrize("name", [c for c in COMMANDS if c != "export"])
def test_a_subcommand_s_help_imports_no_heavy_stage(name):
    probe = ("import contextlib, io, sys\n"
             "from gtrac_id.cli import main\n"
             "with contextlib.redirect_stdout(io.StringIO()):\n"
             f"    status = main([{name!r}, '--help'])\n"
             f"print(status, [m for m in {HEAVY!r} if m in sys.modules])\n")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=600, check=True).stdout
    assert out.split() == ["0", "[]"], out


@pytest.mark.parametrize("args, option", [
    (["fit", SMALL, "--max-iter", "-1"], "--max-iter"),
    (["fit", SMALL, "--max-iter", "0"], "--max-iter"),
    (["fit", SMALL, "--max-iter", "1.5"], "--max-iter"),
    (["fit", SMALL, "--threads", "0"], "--threads"),
    (["fit", SMALL, "--jobs", "0"], "--jobs"),
    (["decode", SMALL, "--jobs", "0"], "--jobs"),
    (["decode", SMALL, "--jobs", "-3"], "--jobs"),
    (["metrics", SMALL, "-j", "0"], "--jobs"),
    (["decode", SMALL, "--rate", "-5"], "--rate"),
    (["decode", SMALL, "--rate", "nan"], "--rate"),
    (["decode", SMALL, "--rate", "0"], "--rate"),
    (["report", SMALL, "-o", "r.html", "--tolerance", "radius_pct=-1"], "--tolerance"),
    (["report", SMALL, "-o", "r.html", "--tolerance", "radius_pct=nan"], "--tolerance"),
    (["report", SMALL, "-o", "r.html", "--tolerance", "nonsense=1"], "--tolerance"),
    (["report", SMALL, "-o", "r.html", "--tolerance", "radius_pct"], "--tolerance"),
    (["simulate", "--drop-fraction", "1.5", "-o", "x.asc"], "--drop-fraction"),
])
def test_numeric_options_are_checked_before_any_work(tmp_path, capsys, monkeypatch, args, option):
    monkeypatch.chdir(tmp_path)
    status, out, err = cli(capsys, *args)
    line = one_line(err)
    assert status == 2, err
    assert option in line, line
    assert "ipopt" not in (out + err).lower() and out == ""
    assert list(tmp_path.iterdir()) == []


def test_output_under_a_file_is_one_os_error_line(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("out").mkdir()
    Path("out/a.txt").write_text("a file\n")
    for args in (["decode", SMALL, "-o", "out/a.txt/b.parquet", "-q", "-j", "1"],
                 ["metrics", SMALL, "--json", "out/a.txt/m.json", "-j", "1"],
                 ["export", PARAMS, "--to", "json", "-o", "out/a.txt/p.json"],
                 ["simulate", "--scenario", "acceleration", "--model", "kinematic", "-o", "out/a.txt/x.asc"]):
        status, _, err = cli(capsys, *args)
        assert status == 1, (args, err)
        assert one_line(err) == "error: out/a.txt: Not a directory", (args, err)
    assert Path("out/a.txt").read_text() == "a file\n"


def test_output_in_a_missing_folder_is_made(tmp_path, capsys):
    out = tmp_path / "new" / "deeper" / "m.json"
    status, _, err = cli(capsys, "metrics", SMALL, "--json", out, "-j", "1")
    assert status == 0, err
    assert json.loads(out.read_text())


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
@pytest.mark.parametrize("args", [
    ["metrics", SMALL, "--json", "/dev/full", "-j", "1"],
    ["decode", SMALL, "-o", "/dev/full", "-q", "-j", "1"],
    ["decode", SMALL, "-o", "/dev/full", "--output-format", "csv", "-q", "-j", "1"],
    ["decode", SMALL, "-o", os.devnull, "--summary-json", "/dev/full", "-q", "-j", "1"],
    ["export", PARAMS, "--to", "json", "-o", "/dev/full"],
])
def test_a_full_disk_is_one_os_error_line(capsys, args):
    status, _, err = cli(capsys, *args)
    line = one_line(err)
    assert status == 1, err
    assert line == "error: /dev/full: No space left on device", line


def test_full_disk_keeps_the_previous_good_file(tmp_path, capsys, monkeypatch):
    """ENOSPC injected at every write of the outputs module: m.json stays the good one."""
    import errno

    out = tmp_path / "m.json"
    out.write_text('{"good": true}\n')
    real_write = os.write

    def full(fd, data):
        if fd > 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, data)

    monkeypatch.setattr(outputs.os, "write", full)
    status, _, err = cli(capsys, "metrics", SMALL, "--json", out, "-j", "1")
    monkeypatch.undo()
    assert status == 1, err
    assert one_line(err) == f"error: {out}: No space left on device"
    assert out.read_text() == '{"good": true}\n'
    assert temps(tmp_path) == []


def test_full_disk_at_fsync_keeps_the_previous_decode(tmp_path, capsys, monkeypatch):
    import errno

    out = tmp_path / "a.parquet"
    status, _, err = cli(capsys, "decode", SMALL, "-o", out, "-q", "-j", "1")
    assert status == 0, err
    before = digest(out)

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(outputs.os, "fsync", full)
    status, _, err = cli(capsys, "decode", SMALL, "-o", out, "-q", "-j", "1")
    monkeypatch.undo()
    assert status == 1, err
    assert one_line(err) == f"error: {out}: No space left on device"
    assert digest(out) == before
    assert temps(tmp_path) == []


def test_cache_naming_a_file_is_one_line(tmp_path, capsys):
    cache = tmp_path / "cache"
    cache.write_text("a file\n")
    status, _, err = cli(capsys, "decode", SMALL, "-o", tmp_path / "a.parquet", "--cache", cache, "-q", "-j", "1")
    line = one_line(err)
    assert status in (1, 2), err
    assert str(cache) in line and ("Not a directory" in line or "folder" in line), line
    assert cache.read_text() == "a file\n"


# --- 5. the manifest rule ----------------------------------------------------------------------


BROKEN_MANIFESTS = {
    "bad_yaml": "schema: gtrac-id/manifest/1\nlogs: [ {log: a.log.gz, kind: real\n",
    "python_tag": "schema: gtrac-id/manifest/1\nlogs: !!python/object/apply:os.system ['touch PWNED']\n",
    "bad_entry": "schema: gtrac-id/manifest/1\nlogs:\n- log: a.log.gz\n  kind: imaginary\n",
}


@pytest.mark.parametrize("broken", list(BROKEN_MANIFESTS))
@pytest.mark.parametrize("command", ["decode", "metrics", "fit", "report"])
def test_a_broken_manifest_beside_the_logs_is_an_error(tmp_path, capsys, monkeypatch, broken, command):
    monkeypatch.chdir(tmp_path)
    d = tmp_path / "logs"
    d.mkdir()
    shutil.copy(SMALL, d / "a.log.gz")
    (d / "manifest.yaml").write_text(BROKEN_MANIFESTS[broken])
    extra = {"decode": ["-o", "out/", "--dataset", "-q"], "metrics": [], "fit": ["-o", "p.json", "-q"],
             "report": ["-o", "r.html", "-q"]}[command]
    results = []
    for given in ([d], [d / "a.log.gz"], [d, "--manifest", d / "manifest.yaml"]):
        status, out, err = cli(capsys, command, *given, *extra, "-j", "1")
        results.append((status, one_line(err)))
    assert all(s == 2 for s, _ in results), results
    assert all("manifest.yaml" in line for _, line in results), results
    assert not (tmp_path / "PWNED").exists()
    assert not (tmp_path / "p.json").exists() and not (tmp_path / "r.html").exists()


# --- 3. interrupts: exit 130, one line, nothing committed ------------------------------------------


def _program(*args) -> list[str]:
    return [sys.executable, "-m", "gtrac_id", *[str(a) for a in args]]


def _default_signals() -> None:
    """In the child: SIGINT and SIGTERM as a terminal gives them (a shell's background job,
    as CI may run the tests in, starts with SIGINT ignored, and Python keeps it so)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def interrupted_run(args, cwd: Path, sig: int, *, watch: Path | None = None, delay: float | None = None,
                    stdout_has: str | None = None, attempts: int = 4) -> tuple[int, str, str, float]:
    """Run the program and send ``sig`` once it works: when a temporary file appears under
    ``watch``, when its stdout shows ``stdout_has``, or ``delay`` seconds after the start.
    A run that ended before the moment came (it was quicker than this machine usually
    is) is tried again with half the delay.  Returns (status, stdout, stderr, seconds
    from the signal to the end)."""
    import threading

    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    for _ in range(attempts):
        proc = subprocess.Popen(_program(*args), cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, env=env, preexec_fn=_default_signals)
        streams: dict[str, list[str]] = {"out": [], "err": []}
        readers = [threading.Thread(target=lambda f=f, k=k: streams[k].extend(iter(f.readline, "")), daemon=True)
                   for f, k in ((proc.stdout, "out"), (proc.stderr, "err"))]
        for r in readers:
            r.start()
        start = time.monotonic()
        sent = None
        while proc.poll() is None and time.monotonic() - start < 120:
            if (watch is not None and watch.exists() and temps(watch)) or (
                    delay is not None and time.monotonic() - start >= delay) or (
                    stdout_has is not None and any(stdout_has in line for line in list(streams["out"]))):
                proc.send_signal(sig)
                sent = time.monotonic()
                break
            time.sleep(0.001)
        proc.wait(timeout=600)
        for r in readers:
            r.join(30)
        proc.stdout.close()
        proc.stderr.close()
        out, err = "".join(streams["out"]), "".join(streams["err"])
        if sent is not None and proc.returncode != 0:
            return proc.returncode, out, err, time.monotonic() - sent
        if delay is not None:
            delay /= 2  # done before the signal (or the signal fell after the work): earlier
    pytest.skip("the command ended before every signal on this machine")


#: What a shell shows as 130 ($? after Ctrl-C): the exit status 130, or (rarely, when the
#: signal falls in the interpreter's start) the process ended by SIGINT itself, as
#: Python ends a program whose KeyboardInterrupt it saw unhandled.
INTERRUPTED_STATUSES = (130, -signal.SIGINT)


def assert_interrupted(status: int, err: str, folder: Path, previous: dict[Path, bytes | None]) -> None:
    assert status in INTERRUPTED_STATUSES, err
    assert err.strip().splitlines() == ["error: interrupted"], err
    for path, before in previous.items():
        if before is None:
            assert not path.exists(), path
        else:
            assert path.read_bytes() == before, path
    assert temps(folder) == []


SIGNALS = [pytest.param(signal.SIGINT, id="SIGINT"), pytest.param(signal.SIGTERM, id="SIGTERM")]


@pytest.mark.parametrize("sig", SIGNALS)
@pytest.mark.parametrize("moment", ["writing", pytest.param("simulating", marks=pytest.mark.skipif(not SLOW, reason="GTRAC_ID_SLOW_TESTS=1"))])
def test_interrupted_simulate_leaves_the_previous_log(tmp_path, sig, moment):
    out = tmp_path / "x.asc"
    out.write_bytes(b"previous log\n")
    watch, delay = (tmp_path, None) if moment == "writing" else (None, 1.2)
    status, _, err, after = interrupted_run(["simulate", "--scenario", "identification", "-o", out], tmp_path,
                                            sig, watch=watch, delay=delay)
    if out.read_bytes() == b"previous log\n":
        assert_interrupted(status, err, tmp_path, {out: b"previous log\n"})
    else:  # the signal fell after the log was renamed into place: then it is the whole log
        assert_interrupted(status, err, tmp_path, {})
        from gtrac_id.can.io import read_log

        whole = tmp_path / "whole" / "x.asc"
        assert main(["simulate", "--scenario", "identification", "-o", str(whole)]) == 0
        assert sum(map(len, read_log(out))) == sum(map(len, read_log(whole)))
    assert after < HANG_S


@pytest.mark.parametrize("sig, jobs", [(signal.SIGINT, "1"), (signal.SIGTERM, "2"),
                                       pytest.param(signal.SIGINT, "2", marks=pytest.mark.skipif(not SLOW, reason="GTRAC_ID_SLOW_TESTS=1"))])
def test_interrupted_decode_commits_only_whole_files(tmp_path, sig, jobs):
    """Seventeen logs into a folder: every output is a complete one, or as it was."""
    import pyarrow.parquet as pq

    out = tmp_path / "out"
    (out / "real").mkdir(parents=True)
    sentinel = out / "real" / "identification.parquet"
    sentinel.write_bytes(b"previous\n")
    status, _, err, after = interrupted_run(["decode", LOGS / "real", LOGS / "twin", "-o", out, "-q", "-j", jobs],
                                            tmp_path, sig, watch=out)
    assert status in INTERRUPTED_STATUSES, err
    assert err.strip().splitlines() == ["error: interrupted"], err
    assert temps(tmp_path) == []
    for f in out.rglob("*"):
        if f.is_file() and f != sentinel:
            assert pq.ParquetFile(f).metadata.num_rows > 0, f  # whole, or not there
    assert sentinel.read_bytes() == b"previous\n" or pq.ParquetFile(sentinel).metadata.num_rows > 0
    assert after < HANG_S


@pytest.mark.parametrize("sig", SIGNALS)
def test_interrupted_single_decode(tmp_path, sig):
    out = tmp_path / "id.csv"
    status, _, err, _ = interrupted_run(["decode", LOGS / "real" / "identification.asc.gz", "-o", out, "-q"],
                                        tmp_path, sig, watch=tmp_path)
    assert_interrupted(status, err, tmp_path, {out: None})


@pytest.mark.parametrize("sig", [pytest.param(signal.SIGINT, id="SIGINT"),
                                 pytest.param(signal.SIGTERM, id="SIGTERM",
                                              marks=pytest.mark.skipif(not SLOW, reason="GTRAC_ID_SLOW_TESTS=1"))])
def test_interrupted_report_leaves_no_pdf(tmp_path, sig):
    out = tmp_path / "r.html"
    out.write_bytes(b"previous html\n")
    status, _, err, after = interrupted_run(["report", LOGS / "real" / "turn_35_-12.asc.gz",
                                             LOGS / "twin" / "turn_35_-12.blf", SMALL, SMALL_TWIN, "-o", out,
                                             "--pdf", "-q", "-j", "1"], tmp_path, sig, delay=2.0)
    assert_interrupted(status, err, tmp_path, {out: b"previous html\n", out.with_suffix(".pdf"): None})
    assert after < HANG_S


@pytest.mark.parametrize("sig, moment", [
    pytest.param(signal.SIGINT, "reading", id="SIGINT-reading"),
    pytest.param(signal.SIGINT, "ipopt", id="SIGINT-ipopt"),
    pytest.param(signal.SIGTERM, "ipopt", id="SIGTERM-ipopt", marks=pytest.mark.skipif(not SLOW, reason="GTRAC_ID_SLOW_TESTS=1")),
    pytest.param(signal.SIGTERM, "reading", id="SIGTERM-reading",
                 marks=pytest.mark.skipif(not SLOW, reason="GTRAC_ID_SLOW_TESTS=1")),
    pytest.param(signal.SIGINT, "later", id="SIGINT-later",
                 marks=pytest.mark.skipif(not SLOW, reason="GTRAC_ID_SLOW_TESTS=1")),
])
def test_interrupted_fit_writes_no_params(tmp_path, sig, moment):
    """Ctrl-C while the logs are read, while IPOPT runs (CasADi catches it: IPOPT ends
    with NonIpopt_Exception_Thrown, CasADi warns) or between stages: exit 130 with the one
    line, no params.json, no params.unconverged.json, and the fit stops at once."""
    out = tmp_path / "params.json"
    out.write_bytes(b"previous params\n")
    when = {"reading": {"delay": 2.0}, "ipopt": {"stdout_has": "iter    objective"},
            "later": {"delay": 12.0}}[moment]
    # the whole sample suite, or one log where IPOPT's first solve starts within 2 s
    logs = [LOGS] if moment != "ipopt" else [LOGS / "real" / "turn_35_-12.asc.gz"]
    status, stdout, err, after = interrupted_run(["fit", *logs, "-o", out, "--verbose"], tmp_path, sig, **when)
    assert_interrupted(status, err, tmp_path, {out: b"previous params\n", tmp_path / "params.unconverged.json": None})
    assert "fitted" not in stdout
    assert after < HANG_S, f"the fit took {after:.1f} s to stop"
