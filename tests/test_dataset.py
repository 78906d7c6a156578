"""decode --dataset: one Hive-partitioned parquet dataset (vehicle, date, test) that pandas
and dask.dataframe read directly; and the pandas conventions of every parquet output."""

from __future__ import annotations

import datetime as dt
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml

from gtrac_id.can.frames import concat_chunks
from gtrac_id.can.io import read_log, write_log
from gtrac_id.cli import main
from gtrac_id.decoding.pipeline import decode_to_file
from gtrac_id.decoding.rows import COLUMN_UNITS
from scale_helpers import tecu_name_hex, write_synthetic

REPO = Path(__file__).resolve().parents[1]
START = 1_781_000_000.0  # 2026-06-09 10:13:20 UTC
OTHER_TECU = 0xA0023A00002099F0


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("fleet")
    write_synthetic(d / "tractor_a" / "day1" / "run.log", duration_s=8.0, start_s=START)
    write_synthetic(d / "tractor_a" / "day2" / "run.log", duration_s=8.0, start_s=START + 86_400.0)
    write_synthetic(d / "tractor_b" / "run.blf", duration_s=6.0, start_s=START, tecu_name=OTHER_TECU)
    write_synthetic(d / "tractor_c" / "run.log", duration_s=6.0, start_s=START + 3 * 86_400.0, tecu_name=OTHER_TECU)
    (d / "samples").mkdir()
    for src in ("real/acceleration.log.gz", "twin/turn_35_0.blf", "real/turn_20_0.asc.gz"):
        shutil.copy(REPO / "logs" / src, d / "samples" / Path(src).name)
    (d / "manifest.yaml").write_text(yaml.safe_dump({"schema": "gtrac-id/manifest/1", "logs": [
        {"log": "tractor_b/run.blf", "kind": "real", "vehicle": "G-trac 2", "test": "field/run"}]}))
    return d


# The partitions each log must land in: vehicles from the manifest or the TECU's NAME,
# dates from the first frame (UTC), tests from the manifest or the commands (the sample
# logs' manifest names; the synthetic drive changes setpoints every 5 s: no test).
SAMPLE_NAME = f"name-{tecu_name_hex()}"
EXPECTED = {
    "tractor_a/day1/run.log": (SAMPLE_NAME, "2026-06-09", "other"),
    "tractor_a/day2/run.log": (SAMPLE_NAME, "2026-06-10", "other"),
    "tractor_b/run.blf": ("G-trac 2", "2026-06-09", "field/run"),
    "tractor_c/run.log": (f"name-{tecu_name_hex(OTHER_TECU)}", "2026-06-12", "other"),
    "samples/acceleration.log.gz": (SAMPLE_NAME, None, "acceleration"),
    "samples/turn_35_0.blf": (SAMPLE_NAME, None, "turn_35_0"),
    "samples/turn_20_0.asc.gz": (SAMPLE_NAME, "unknown", "turn_20_0"),  # ASC: no epoch clock
}


def _first_frame_date(path: Path) -> str:
    t0 = float(concat_chunks(list(read_log(path))).timestamp_s.min())
    return dt.datetime.fromtimestamp(t0, dt.timezone.utc).date().isoformat()


@pytest.fixture(scope="module")
def dataset(fleet, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ds") / "dataset"
    assert main(["decode", str(fleet), "-o", str(root), "--dataset", "-q", "--jobs", "2",
                 "--summary-json", str(root.parent / "s.json")]) == 0
    return root


def test_each_log_is_one_file_in_its_partition(fleet, dataset):
    from gtrac_id.fleet.dataset import INDEX_NAME

    files = sorted(p.relative_to(dataset).as_posix() for p in dataset.rglob("*") if p.is_file())
    assert files.pop(0) == INDEX_NAME  # the dataset's index of its own files, a dot-name readers skip
    assert len(files) == len(EXPECTED) and not any(Path(f).name.startswith(".") for f in files)
    from urllib.parse import quote

    for label, (vehicle, date, test) in EXPECTED.items():
        date = date or _first_frame_date(fleet / label)
        want = f"vehicle={quote(vehicle, safe='')}/date={date}/test={quote(test, safe='')}/{label.replace('/', '__')}.parquet"
        assert want in files, (label, files)
    doc = json.loads((dataset.parent / "s.json").read_text())
    assert {Path(s["dataset"]["file"]).relative_to(dataset).as_posix() for s in doc["logs"]} == set(files)


def test_pandas_and_dask_read_the_folder_as_one_table(fleet, dataset, tmp_path):
    dd = pytest.importorskip("dask.dataframe")
    table = pd.read_parquet(dataset)
    for key in ("vehicle", "date", "test", "log"):
        assert isinstance(table[key].dtype, pd.CategoricalDtype), key
    assert str(table["time"].dtype) == "datetime64[ns, UTC]" and table["time_s"].dtype == np.float64
    assert set(table["log"].astype(str)) == set(EXPECTED)
    for label, (vehicle, date, test) in EXPECTED.items():
        rows = table[table["log"] == label]
        decode_to_file(fleet / label, tmp_path / "one.parquet")
        one = pd.read_parquet(tmp_path / "one.parquet")
        assert len(rows) == len(one) > 0, label
        assert set(rows["vehicle"].astype(str)) == {vehicle} and set(rows["test"].astype(str)) == {test}
        assert set(rows["date"].astype(str)) == {date or _first_frame_date(fleet / label)}
        got = rows.sort_values("time_s", kind="stable")[one.columns].reset_index(drop=True)
        pd.testing.assert_frame_equal(got, one.sort_values("time_s", kind="stable").reset_index(drop=True))
    ddf = dd.read_parquet(dataset)
    assert len(ddf) == len(table)
    sub = ddf[ddf["test"] == "turn_35_0"].compute()
    assert len(sub) == (table["test"] == "turn_35_0").sum()
    assert sub["yaw_rate_dps"].mean() == pytest.approx(table.loc[table["test"] == "turn_35_0", "yaw_rate_dps"].mean())


def test_a_log_that_changes_partition_leaves_the_old_one(fleet, dataset, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(dataset, root)
    man = fleet / "manifest.yaml"
    text = man.read_text()
    try:
        man.write_text(text.replace("field/run", "field_run_2"))
        assert main(["decode", str(fleet / "tractor_b"), str(fleet / "samples"), "-o", str(root), "--dataset", "-q",
                     "--manifest", str(man)]) == 0
    finally:
        man.write_text(text)
    files = [p for p in root.rglob("*.parquet")]
    # Labels are below the inputs' common folder (here the fleet's): the same names as before.
    assert sorted(p.name for p in files) == sorted(label.replace("/", "__") + ".parquet" for label in EXPECTED)
    moved = [p for p in files if p.name == "tractor_b__run.blf.parquet"]
    assert [p.parent.name for p in moved] == ["test=field_run_2"]


def test_dataset_option_errors(fleet, tmp_path, capsys):
    assert main(["decode", str(fleet), "--dataset"]) == 2
    assert main(["decode", str(fleet), "-o", str(tmp_path / "d"), "--dataset", "--rate", "10"]) == 2
    f = tmp_path / "file.parquet"
    f.write_bytes(b"")
    assert main(["decode", str(fleet), "-o", str(f), "--dataset"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("error: ") for line in err)


# -- parquet conventions ------------------------------------------------------------------

def _unit_of(name: str) -> str:
    """Units read off the channel names (docs/formats.md, 'Canonical channels': units in the name)."""
    for suffix, unit in (("_mps2", "m/s^2"), ("_radps", "rad/s"), ("_per_m", "1/m"), ("_dps", "deg/s"),
                         ("_mps", "m/s"), ("_deg", "deg"), ("_rpm", "rpm"), ("_pct", "%"), ("_nm", "N m"),
                         ("_m", "m"), ("_s", "s")):
        if name.endswith(suffix):
            return unit
    return "1"


def test_parquet_has_a_utc_time_column_units_and_pandas_metadata(fleet, tmp_path):
    log = fleet / "tractor_a" / "day1" / "run.log"
    out = tmp_path / "o.parquet"
    decode_to_file(log, out)
    schema = pq.read_schema(out)
    names = schema.names
    assert names[:2] == ["time_s", "time"] and schema.field("time").type == pa.timestamp("ns", tz="UTC")
    for f in schema:
        if pa.types.is_floating(f.type):
            assert f.metadata[b"unit"].decode() == _unit_of(f.name) == COLUMN_UNITS[f.name], f.name
    df = pd.read_parquet(out)
    assert str(df["time"].dtype) == "datetime64[ns, UTC]" and df["pgn"].dtype == np.uint32
    assert df["source_address"].dtype == np.uint8 and isinstance(df.index, pd.RangeIndex)
    # time is time_s as UTC, to the microsecond the log writes (candump: 6 decimals).
    us = np.rint(df["time_s"].to_numpy() * 1e6).astype(np.int64)
    ns = pq.read_table(out, columns=["time"]).column(0).cast(pa.int64()).to_numpy()
    np.testing.assert_array_equal(ns, us * 1000)
    # The first sample is EEC1, 7.1 ms into the log (the encoder's schedule), written as
    # (1781000000.007100) by candump: 2026-06-09 10:13:20.0071 UTC, not a ns off.
    assert df["time"].iloc[0] == pd.Timestamp("2026-06-09T10:13:20.007100Z") and df["pgn"].iloc[0] == 61444
    # The pandas metadata is what pyarrow itself writes for that frame.
    ours = json.loads(schema.metadata[b"pandas"])
    theirs = json.loads(pa.Table.from_pandas(df, preserve_index=False).schema.metadata[b"pandas"])
    assert ours["columns"] == theirs["columns"] and ours["index_columns"] == theirs["index_columns"] == []
    # The existing columns are unchanged: the same as gtrac_id.decode gives.
    from gtrac_id import decode

    table, _ = decode(log)
    pd.testing.assert_frame_equal(df.drop(columns=["time"]), table)


def test_relative_clocks_grids_and_empty_logs_keep_the_schema(fleet, tmp_path):
    asc = fleet / "samples" / "turn_20_0.asc.gz"
    decode_to_file(asc, tmp_path / "asc.parquet")
    df = pd.read_parquet(tmp_path / "asc.parquet")
    assert str(df["time"].dtype) == "datetime64[ns, UTC]" and df["time"].isna().all() and len(df) > 0
    decode_to_file(fleet / "tractor_a" / "day1" / "run.log", tmp_path / "grid.parquet", rate_hz=10.0)
    grid = pd.read_parquet(tmp_path / "grid.parquet")
    assert list(grid.columns[:2]) == ["time_s", "time"] and grid["time"].notna().all()
    # A log of address claims only: no rows, the same columns and types.
    frames = concat_chunks(list(read_log(fleet / "tractor_a" / "day1" / "run.log")))
    claims = (frames.can_id >> 8) & 0x3FF00 == 0xEE00
    from gtrac_id.can.frames import FrameChunk

    only = FrameChunk(timestamp_s=frames.timestamp_s[claims], can_id=frames.can_id[claims], flags=frames.flags[claims],
                      dlc=frames.dlc[claims], data=frames.data[claims], channel=frames.channel[claims],
                      channels=frames.channels, records=int(claims.sum()))
    write_log(tmp_path / "claims.log", [only])
    decode_to_file(tmp_path / "claims.log", tmp_path / "empty.parquet")
    assert pq.read_schema(tmp_path / "empty.parquet") == pq.read_schema(tmp_path / "asc.parquet")
    assert pq.read_metadata(tmp_path / "empty.parquet").num_rows == 0


def test_the_decode_path_still_imports_no_pandas(fleet, tmp_path):
    import subprocess
    import sys

    code = ("import sys; from gtrac_id.decoding.pipeline import decode_to_file; "
            f"decode_to_file({str(fleet / 'tractor_a' / 'day1' / 'run.log')!r}, {str(tmp_path / 'o.parquet')!r}); "
            "print('pandas' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"  # README 'Speed and memory': numpy and pyarrow only
    assert pq.read_schema(tmp_path / "o.parquet").names[1] == "time"
