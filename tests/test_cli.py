"""The command line through its real entry points: errors are one line, exit 2."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gtrac_id import __version__
from gtrac_id.cli import main

REPO = Path(__file__).resolve().parents[1]


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("gtrac-id")
    cmd = [str(exe)] if exe.exists() else [sys.executable, str(REPO / "cli.py")]
    return subprocess.run(cmd + list(args), capture_output=True, text=True, cwd=cwd, timeout=600)


def test_version_and_cli_py_agree():
    a = run_cli("--version")
    b = subprocess.run([sys.executable, str(REPO / "cli.py"), "--version"], capture_output=True, text=True)
    assert a.returncode == 0 and b.returncode == 0
    assert a.stdout.strip() == b.stdout.strip() == f"gtrac-id {__version__}"


def test_unknown_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["frobnicate"])
    assert exc.value.code == 2


@pytest.mark.parametrize(
    "make, expect",
    [
        (lambda d: d / "missing.log", "no such file"),
        (lambda d: d, "holds no log"),
        (lambda d: _write(d / "empty.log", b""), "no readable"),
        (lambda d: _write(d / "garbage.blf", os.urandom(4096)), ""),
        (lambda d: _write(d / "garbage.bin", bytes(range(256)) * 64), ""),
        (lambda d: _write(d / "text.log", b"hello world\nthis is not a log\n"), "no readable"),
    ],
)
def test_bad_input_gives_one_line_and_exit_2(tmp_path, make, expect):
    target = make(tmp_path / "in") if (tmp_path / "in").mkdir() is None else None
    r = run_cli("decode", str(target), "-o", str(tmp_path / "out.parquet"))
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert str(target) in lines[0]
    assert expect in lines[0]
    assert "Traceback" not in r.stderr and not (tmp_path / "out.parquet").exists()


def test_debug_shows_the_traceback(tmp_path):
    r = run_cli("--debug", "decode", str(tmp_path / "missing.log"))
    assert r.returncode != 0 and "Traceback" in r.stderr


def test_unreadable_file(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root reads any file; permissions cannot make one unreadable")
    p = _write(tmp_path / "secret.log", b"(1.0) can0 18FEF100#0011223344556677\n")
    p.chmod(0)
    r = run_cli("decode", str(p))
    assert r.returncode == 2 and r.stderr.startswith("error: ")


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def test_truncated_binary_logs_decode_what_they_hold(tmp_path):
    from gtrac_id.can.dbc import load_database
    from gtrac_id.can.io import write_log
    from gtrac_id.sim.synthetic import SyntheticDrive, synthetic_bus

    frames, _ = synthetic_bus(load_database(), SyntheticDrive(duration_s=10.0))
    for suffix in (".blf", ".mcap"):
        whole = tmp_path / f"whole{suffix}"
        write_log(whole, [frames])
        cut = tmp_path / f"cut{suffix}"
        data = whole.read_bytes()
        cut.write_bytes(data[: int(len(data) * 0.6)])
        sj = tmp_path / f"{suffix[1:]}.json"
        r = run_cli("decode", str(cut), "-o", str(tmp_path / f"cut{suffix}.parquet"), "-q", "--summary-json", str(sj))
        if r.returncode == 0:
            lines = r.stderr.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith(f"warning: {cut}: stopped at"), r.stderr
            s = json.loads(sj.read_text())
            assert 0 < s["frames"] < len(frames)
            assert s["records"] == s["frames"] + s["malformed_records"]
        else:  # nothing readable before the damage: the one-line error
            assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert "Traceback" not in r.stderr


def test_malformed_records_are_counted_and_exit_0(tmp_path):
    log = tmp_path / "damaged.log"
    log.write_text(
        "# a comment line\n"
        "\n"
        "(1.000000) can0 0CF00400#F07D7DA01A00FF7D\n"
        "(1.010000) can0 0CF00400#F07D7DA01A00FF7\n"  # odd number of hex digits
        "(1.020000) can0 0CF00400#ZZ7D7DA01A00FF7D\n"  # bad hex
        "(1.030000) can0 0CF00400#F07D7DA01A00FF7D00\n"  # 9 bytes, classic CAN
        "garbage\n"
        "(1.040000) can0 0CF00400#F07D7DA01A00FF7D\n"
        "(1.050000) can0 0CF00400#F07D7D"  # truncated last line, no newline
    )
    sj = tmp_path / "s.json"
    r = run_cli("decode", str(log), "-o", str(tmp_path / "o.parquet"), "--summary-json", str(sj), "-q")
    assert r.returncode == 0, r.stderr
    s = json.loads(sj.read_text())
    assert (s["records"], s["frames"], s["malformed_records"], s["decoded_frames"]) == (7, 2, 5, 2)
    # EEC1 engine speed, bytes 4-5: 0x1AA0 * 0.125 rpm
    import pandas as pd

    t = pd.read_parquet(tmp_path / "o.parquet")
    assert list(t["engine_speed_rpm"]) == [0x1AA0 * 0.125] * 2


def test_channel_picks_one_bus_and_dbc_overrides_a_message(tmp_path):
    log = tmp_path / "two_buses.log"
    log.write_text(
        "(1.000000) can0 0CF00400#F07D7DA01A00FF7D\n"
        "(1.010000) can1 0CF00400#F07D7D401F00FF7D\n"
        "(1.020000) can1 18FF0010#0102030405060708\n"
    )
    sj = tmp_path / "s.json"
    r = run_cli("decode", str(log), "--channel", "can1", "-o", str(tmp_path / "o.parquet"), "--summary-json", str(sj), "-q")
    assert r.returncode == 0, r.stderr
    s = json.loads(sj.read_text())
    assert (s["records"], s["frames"], s["decoded_frames"], s["unknown_frames"]) == (2, 2, 1, 1)
    assert s["other_channel_frames"] == 1
    import pandas as pd

    assert list(pd.read_parquet(tmp_path / "o.parquet")["engine_speed_rpm"]) == [0x1F40 * 0.125]
    # A user's DBC redefines EEC1's engine speed (here: byte 4 only, 1 rpm/bit).
    dbc = tmp_path / "other.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: ECU\n\n'
        "BO_ 2364540158 EEC1: 8 ECU\n"
        ' SG_ EngSpeed : 24|8@1+ (1,0) [0|250] "rpm" Vector__XXX\n\n'
        'BA_DEF_  "ProtocolType" STRING ;\nBA_DEF_ BO_  "VFrameFormat" ENUM  "StandardCAN","ExtendedCAN","reserved","J1939PG";\n'
        'BA_DEF_DEF_  "ProtocolType" "J1939";\nBA_DEF_DEF_  "VFrameFormat" "J1939PG";\n'
        'BA_ "ProtocolType" "J1939";\nBA_ "VFrameFormat" BO_ 2364540158 3;\n'
    )
    r = run_cli("decode", str(log), "--channel", "can1", "--dbc", str(dbc), "-o", str(tmp_path / "d.parquet"), "-q")
    assert r.returncode == 0, r.stderr
    t = pd.read_parquet(tmp_path / "d.parquet")
    # The user's EEC1 has no percent torque: that channel is NaN, the speed is theirs.
    assert list(t["engine_speed_rpm"]) == [0x40] and t["engine_torque_pct"].isna().all()
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ this is not a dbc\n")
    r = run_cli("decode", str(log), "--dbc", str(bad), "-q")
    assert r.returncode == 2 and r.stderr.startswith(f"error: {bad}") and len(r.stderr.strip().splitlines()) == 1


def test_outputs_of_logs_with_the_same_name_do_not_collide(tmp_path):
    from gtrac_id.commands.decode import _output_paths

    logs = [tmp_path / "real" / "turn_20_0.blf", tmp_path / "twin" / "turn_20_0.blf"]
    out = _output_paths(logs, tmp_path / "out", "parquet")
    assert out == [tmp_path / "out" / "real" / "turn_20_0.parquet", tmp_path / "out" / "twin" / "turn_20_0.parquet"]
    logs = [tmp_path / "x.log", tmp_path / "x.blf"]
    assert _output_paths(logs, tmp_path / "out", "csv") == [tmp_path / "out" / "x.log.csv", tmp_path / "out" / "x.blf.csv"]
    assert _output_paths([tmp_path / "a.log.gz", tmp_path / "b.asc"], tmp_path / "o", "parquet") == [
        tmp_path / "o" / "a.parquet", tmp_path / "o" / "b.parquet"]


def test_decode_program_prints_its_whole_summary_before_it_exits(tmp_path, capsys):
    """As a program, ``decode`` ends without the interpreter's teardown (os._exit): what
    it printed to a pipe must still be complete, the file whole, the status kept."""
    from gtrac_id.can.dbc import load_database
    from gtrac_id.can.io import write_log
    from gtrac_id.sim.synthetic import SyntheticDrive, synthetic_bus

    frames, _ = synthetic_bus(load_database(), SyntheticDrive(duration_s=20.0))
    log = tmp_path / "drive.log"
    write_log(log, [frames])
    r = run_cli("decode", str(log), "-o", str(tmp_path / "a.parquet"))
    assert r.returncode == 0, r.stderr
    assert main(["decode", str(log), "-o", str(tmp_path / "b.parquet")]) == 0
    in_process = capsys.readouterr().out
    assert r.stdout == in_process and len(in_process.splitlines()) > 10
    import pandas as pd

    a, b = pd.read_parquet(tmp_path / "a.parquet"), pd.read_parquet(tmp_path / "b.parquet")
    assert len(a) > 1000 and a.equals(b)


def test_ctrl_c_inside_a_class_definition_is_an_interrupt(monkeypatch, capsys):
    """Ctrl-C that falls in an import while a class is made: Python hands it on as
    ``RuntimeError: Error calling __set_name__`` (its cause the KeyboardInterrupt); the
    command still ends as interrupted, 130 and one line, not as an internal error."""
    import gtrac_id.commands.decode as decode_command

    class Interrupting:
        def __set_name__(self, owner, name):
            raise KeyboardInterrupt

    def run(args):
        type("Made", (), {"field": Interrupting()})  # as `class Made: field = Interrupting()`
        return 0

    monkeypatch.setattr(decode_command, "run", run)
    assert main(["decode", "x.log"]) == 130
    assert capsys.readouterr().err == "error: interrupted\n"

    def bug(args):
        raise RuntimeError("a bug of ours")

    monkeypatch.setattr(decode_command, "run", bug)
    assert main(["decode", "x.log"]) == 1
    assert "internal error: RuntimeError: a bug of ours" in capsys.readouterr().err
