"""The project DBC, the format-free database model, users' DBCs and the parse cache."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from gtrac_id.can.dbc import (
    Database,
    MessageLayout,
    SignalLayout,
    cache_dir,
    load_database,
    missing_range,
    parse_dbc,
    pgn_from_can_id,
    project_dbc_path,
)
from gtrac_id.errors import DbcError

REPO = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"

EXPECTED_PGNS = {61444, 65251, 65096, 65097, 61449, 44032, 44288, 129025, 129026, 127250, 129029,
                 65267, 60928, 59904, 65296, 65297, 65298, 65299}


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("GTRAC_ID_CACHE_DIR", str(d))
    return d


def test_project_dbc_loads_strictly_as_j1939():
    import cantools

    path = project_dbc_path()
    assert Path(str(path)).resolve() == (REPO / "dbc" / "gtrac_isobus.dbc").resolve()
    db = cantools.database.load_file(str(path), strict=True)
    assert db.dbc.attributes["ProtocolType"].value == "J1939"
    for m in db.messages:
        assert m.is_extended_frame and m.protocol == "j1939", m.name
    assert {pgn_from_can_id(m.frame_id) for m in db.messages} == EXPECTED_PGNS
    # the long messages keep their full length
    assert db.get_message_by_name("EC1").length == 40
    assert db.get_message_by_name("GNSSPositionData").length == 43
    ref = db.get_message_by_name("EC1").get_signal_by_name("EngReferenceTorque")
    assert (ref.start, ref.length, ref.scale, ref.unit) == (152, 16, 1, "Nm")  # bytes 20-21 (1-based)


def test_database_model(cache):
    db = load_database()
    assert set(db.messages_by_pgn) == EXPECTED_PGNS
    eec1 = db[61444]
    assert eec1.name == "EEC1" and eec1.length_bytes == 8 and not eec1.is_multipacket
    speed = eec1.signal("EngSpeed")
    assert (speed.start_bit, speed.length, speed.scale, speed.offset, speed.unit) == (24, 16, 0.125, 0, "rpm")
    assert speed.missing_rule == "j1939" and speed.missing_range() == (0xFE00, 0xFFFF)
    assert eec1.signal("ActualEngPercentTorque").missing_range() == (0xFE, 0xFF)
    assert db[65251].is_multipacket and db[129029].is_multipacket
    rules = {m.name: {s.name: s.missing_rule for s in m.signals} for m in db.messages_by_pgn.values()}
    assert set(rules["GNSSPositionData"].values()) == {"nmea2000"}
    assert rules["COGSOGRapidUpdate"]["COGReference"] == "j1939"
    assert set(rules["AddressClaimed"].values()) == {"none"}
    assert rules["Request"] == {"RequestedPGN": "none"}
    assert rules["GTRAC_SteerCommand"]["Counter"] == "none"
    assert rules["GTRAC_SteerCommand"]["Checksum"] == "none"
    assert rules["GTRAC_SteerCommand"]["FrontAxleAngleCmd"] == "j1939"
    assert db[65296].signal("SteerMode").choices[14] == "Error"
    assert "counterclockwise" in db[61449].signal("YawRate").comment
    assert db.by_name("VDC2").pgn == 61449


def test_missing_rules():
    assert missing_range("j1939", 1, False) is None
    assert missing_range("j1939", 2, False) == (2, 3)
    assert missing_range("j1939", 4, False) == (14, 15)
    assert missing_range("j1939", 8, False) == (0xFE, 0xFF)
    assert missing_range("j1939", 16, False) == (0xFE00, 0xFFFF)
    assert missing_range("j1939", 32, False) == (0xFE000000, 0xFFFFFFFF)
    assert missing_range("nmea2000", 2, False) == (3, 3)
    assert missing_range("nmea2000", 8, False) == (0xFE, 0xFF)
    assert missing_range("nmea2000", 32, True) == (0x7FFFFFFE, 0x7FFFFFFF)
    assert missing_range("nmea2000", 64, True) == (2**63 - 2, 2**63 - 1)
    assert missing_range("none", 16, False) is None


def test_pgn_from_can_id():
    assert pgn_from_can_id(0x0CF00400) == 61444
    assert pgn_from_can_id(0x18EAFF21) == 59904  # PDU1: PS (destination) cleared
    assert pgn_from_can_id(0x0CAC1C80) == 44032
    assert pgn_from_can_id(0x19F8051C) == 129029  # data page
    assert pgn_from_can_id(0x18FF1303) == 65299


def _user_dbc(tmp_path, body: str, name="user.dbc") -> Path:
    p = tmp_path / name
    p.write_text('VERSION ""\nNS_ :\nBS_:\nBU_: X\n' + body)
    return p


def test_user_dbc_overrides_and_adds_pgns(cache, tmp_path):
    user = _user_dbc(
        tmp_path,
        # the same PGN as GTRAC_AxleSteerStatus, from another source address and priority
        "BO_ 2566852610 MyAxles: 8 X\n"
        ' SG_ Front : 0|16@1+ (0.1,-3200) [-3200|3353.5] "deg" Vector__XXX\n'
        "BO_ 2566913825 Extra: 8 X\n"
        ' SG_ Level : 8|8@1+ (0.4,0) [0|100] "%" Vector__XXX\n'
        # an 11-bit message has no PGN and is skipped
        "BO_ 100 Std: 8 X\n"
        ' SG_ A : 0|8@1+ (1,0) [0|255] "" Vector__XXX\n',
    )
    db = load_database([user])
    over = db[65296]
    assert over.name == "MyAxles" and [s.name for s in over.signals] == ["Front"]
    assert over.signal("Front").missing_rule == "j1939"  # the default for users' DBCs
    assert db[65535].name == "Extra" and db[65535].signal("Level").scale == 0.4
    assert db[61444].name == "EEC1"  # the project's messages stay
    assert len(db.sources) == 2
    # a later file wins over an earlier one
    user2 = _user_dbc(tmp_path, "BO_ 2566913825 Extra2: 8 X\n SG_ L : 0|8@1+ (1,0) [0|255] \"\" Vector__XXX\n", "u2.dbc")
    assert load_database([user, user2])[65535].name == "Extra2"


def test_user_dbc_rule_attributes(cache, tmp_path):
    user = _user_dbc(
        tmp_path,
        "BO_ 2566913825 Extra: 8 X\n"
        ' SG_ A : 0|8@1+ (1,0) [0|255] "" Vector__XXX\n'
        ' SG_ B : 8|8@1+ (1,0) [0|255] "" Vector__XXX\n'
        'BA_DEF_ BO_ "GtracMsgMissingRule" ENUM "j1939","nmea2000","none";\n'
        'BA_DEF_ SG_ "GtracMissingRule" ENUM "j1939","nmea2000","none";\n'
        'BA_DEF_DEF_ "GtracMsgMissingRule" "j1939";\n'
        'BA_DEF_DEF_ "GtracMissingRule" "j1939";\n'
        'BA_ "GtracMsgMissingRule" BO_ 2566913825 1;\n'
        'BA_ "GtracMissingRule" SG_ 2566913825 B 2;\n',
    )
    m = load_database([user])[65535]
    assert m.signal("A").missing_rule == "nmea2000" and m.signal("B").missing_rule == "none"


def test_bad_dbc_raises_dbc_error(cache, tmp_path):
    bad = tmp_path / "bad.dbc"
    bad.write_text('VERSION ""\nBO_ 2566913825 Extra: 8 X\n SG_ A : 0|8@1+ (1,0) [0|255] "" Vector__XXX\n SG_ B : 4|8@1+ (1,0) [0|255] "" Vector__XXX\n')
    with pytest.raises(DbcError) as err:
        load_database([bad])
    assert err.value.path == str(bad) and "\n" not in str(err.value)
    with pytest.raises(DbcError) as err:
        load_database([tmp_path / "missing.dbc"])
    assert "no such file" in str(err.value)
    garbage = tmp_path / "garbage.dbc"
    garbage.write_bytes(b"\x00\x01 this is not a dbc {{{")
    with pytest.raises(DbcError):
        parse_dbc(garbage)


def test_cache_round_trip_and_hit_without_cantools(cache, tmp_path):
    parsed = load_database(use_cache=False)
    first = load_database()
    files = list(cache.glob("dbc-*.json"))
    assert len(files) == 1
    assert Database.from_json(files[0].read_text()).messages_by_pgn == parsed.messages_by_pgn
    assert first.messages_by_pgn == parsed.messages_by_pgn
    code = (
        "import sys\n"
        "from gtrac_id.can.dbc import load_database\n"
        "db = load_database()\n"
        "assert 61444 in db.messages_by_pgn\n"
        "print('cantools' in sys.modules)\n"
    )
    env = dict(os.environ, GTRAC_ID_CACHE_DIR=str(cache))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stderr
    # a changed DBC is a new key: parsed again, not served stale
    user = _user_dbc(tmp_path, 'BO_ 2566913825 Extra: 8 X\n SG_ A : 0|8@1+ (1,0) [0|255] "" Vector__XXX\n')
    load_database([user])
    user.write_text(user.read_text().replace("Extra", "Other"))
    assert load_database([user])[65535].name == "Other"


def test_unwritable_or_corrupt_cache_is_not_an_error(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("GTRAC_ID_CACHE_DIR", str(blocker / "sub"))
    assert 61444 in load_database().messages_by_pgn
    good = tmp_path / "c"
    monkeypatch.setenv("GTRAC_ID_CACHE_DIR", str(good))
    load_database()
    for f in good.glob("dbc-*.json"):
        f.write_text("{not json")
    assert 61444 in load_database().messages_by_pgn


def test_cache_dir_defaults(monkeypatch):
    monkeypatch.delenv("GTRAC_ID_CACHE_DIR", raising=False)
    d = cache_dir()
    if sys.platform.startswith("win"):
        assert d.name == "gtrac-id"
    else:
        assert d == Path.home() / ".cache" / "gtrac-id"


def test_layout_spans():
    le = SignalLayout("a", 60, 8)
    assert le.bit_span() == (7, 8)
    be = SignalLayout("b", 7, 12, byte_order="big_endian")
    assert be.bit_span() == (0, 1)
    m = MessageLayout("M", 65280, 8, signals=(le,))
    with pytest.raises(KeyError):
        m.signal("zz")


# -- vendors' J1939 DBCs: SPNs -------------------------------------------------------

def test_vendor_j1939_dbc_overrides_by_pgn_and_keeps_its_spns(cache, tmp_path):
    from vendor_dbc import write_vendor_dbc

    db = load_database([write_vendor_dbc(tmp_path)])
    eec1 = db[61444]
    assert eec1.name == "EEC1" and eec1.frame_id == 0x0CF004FE  # the 0x80000000 flag is not an id bit
    assert [s.name for s in eec1.signals][:3] == ["EngineTorqueMode", "ActualEnginePercentTorque", "EngineSpeed"]
    assert eec1.signal_by_spn(190).name == "EngineSpeed" and eec1.signal_by_spn(513).name == "ActualEnginePercentTorque"
    assert eec1.signal_by_spn(4444) is None
    assert eec1.signal("EngineTorqueMode").choices[1] == "Accelerator pedal/operator selection"
    assert db[65096].signal_by_spn(1864).name == "MachineDirection"
    assert db[65265].name == "CCVS1" and db[65265].signal("WheelBasedVehicleSpeed").spn == 84  # added
    assert eec1.source_address is None and eec1.sender_function is None
    # the project's other messages keep theirs; signals the DBC gives no SPN have None
    assert db[65251].signal("EngReferenceTorque").spn == 544
    assert db[129025].signal("Latitude").spn is None and db[65296].signal("FrontAxleAngle").spn is None


def test_a_signal_with_the_default_spn_0_has_none(cache, tmp_path):
    from vendor_dbc import VENDOR_J1939_DBC, write_vendor_dbc

    text = VENDOR_J1939_DBC.replace('BA_ "SPN" SG_ 2364540158 EngineTorqueMode 899;\n', "")
    text = text.replace('BA_ "SPN" SG_ 2364540158 EngineSpeed 190;', 'BA_ "SPN" SG_ 2364540158 EngineSpeed 0;')
    eec1 = load_database([write_vendor_dbc(tmp_path, text=text)])[61444]
    assert eec1.signal("EngineTorqueMode").spn is None and eec1.signal("EngineSpeed").spn is None


def test_project_dbc_spns_are_the_channels_table():
    from gtrac_id.bus.channels import MESSAGE_CHANNELS, SIGNAL_SPNS

    db = load_database(use_cache=False)
    for pgn, names in SIGNAL_SPNS.items():
        for name, spn in names.items():
            assert db[pgn].signal(name).spn == spn, (pgn, name)
    for pgn, specs in MESSAGE_CHANNELS.items():
        for spec in specs:
            assert spec.spn == db[pgn].signal(spec.signal).spn, (pgn, spec.signal)
    # every channel of a J1939 / ISO 11783 message has its SPN
    assert {p for p, specs in MESSAGE_CHANNELS.items() if any(s.spn for s in specs)} == set(SIGNAL_SPNS)


@pytest.mark.parametrize("attr,value,words", [
    ('BA_DEF_ SG_ "SPN" INT -10 600000;', 'BA_ "SPN" SG_ 2566913825 A 600000;', "SPN 600000"),
    ('BA_DEF_ SG_ "SPN" INT -10 600000;', 'BA_ "SPN" SG_ 2566913825 A -3;', "SPN -3"),
    ('BA_DEF_ BO_ "GtracSourceAddress" INT 0 1000;', 'BA_ "GtracSourceAddress" BO_ 2566913825 300;',
     "GtracSourceAddress 300"),
    ('BA_DEF_ BO_ "GtracSenderFunction" INT 0 255;', 'BA_ "GtracSenderFunction" BO_ 2566913825 130;',
     "needs GtracSourceAddress"),
])
def test_bad_sender_or_spn_attribute_is_one_line(cache, tmp_path, attr, value, words):
    user = _user_dbc(tmp_path, 'BO_ 2566913825 Extra: 8 X\n SG_ A : 0|8@1+ (1,0) [0|255] "" Vector__XXX\n'
                     + attr + "\n" + value + "\n")
    with pytest.raises(DbcError) as err:
        load_database([user])
    assert err.value.path == str(user) and words in str(err.value) and "\n" not in str(err.value)


def test_project_proprietary_messages_name_their_senders():
    db = load_database(use_cache=False)
    senders = {p: (db[p].source_address, db[p].sender_function) for p in db.pgns}
    assert {p: s for p, s in senders.items() if s != (None, None)} == {
        65296: (0x13, None), 65297: (0x80, 130), 65298: (0x80, 130), 65299: (0x03, None)}


def test_a_user_dbc_sets_its_own_senders(cache, tmp_path):
    user = _user_dbc(
        tmp_path,
        "BO_ 2566852610 MyAxles: 8 X\n"
        ' SG_ Front : 0|16@1+ (0.1,-3200) [-3200|3353.5] "deg" Vector__XXX\n'
        "BO_ 2566913825 Extra: 8 X\n"
        ' SG_ Level : 8|8@1+ (0.4,0) [0|100] "%" Vector__XXX\n'
        'BA_DEF_ BO_ "GtracSourceAddress" INT 0 255;\n'
        'BA_DEF_DEF_ "GtracSourceAddress" 255;\n'
        'BA_ "GtracSourceAddress" BO_ 2566913825 39;\n',
    )
    db = load_database([user])
    # overriding 65296 drops the G-trac sender rule with the G-trac layout
    assert db[65296].name == "MyAxles" and db[65296].source_address is None
    assert db[65535].source_address == 39 and db[65297].source_address == 0x80


def test_a_cache_entry_without_the_new_fields_is_parsed_again(cache):
    import json

    load_database()
    (f,) = cache.glob("dbc-*.json")
    doc = json.loads(f.read_text())
    assert doc["schema"] == 2 and doc["messages"][0]["signals"][0].keys() >= {"spn"}
    # an old entry (no spn, no senders) planted under the current key
    for m in doc["messages"]:
        m.pop("source_address")
        m.pop("sender_function")
        for s in m["signals"]:
            s.pop("spn")
    stale = json.dumps(doc)
    with pytest.raises(ValueError):
        Database.from_json(stale)
    with pytest.raises(ValueError):
        Database.from_json(stale.replace('"schema":2', '"schema":1', 1))
    f.write_text(stale)
    db = load_database()
    assert db[61444].signal("EngSpeed").spn == 190 and db[65296].source_address == 0x13
    assert json.loads(f.read_text())["messages"][0]["signals"][0].keys() >= {"spn"}  # written again
