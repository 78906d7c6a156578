"""Vectorised decode/encode of the project DBC's messages.

The frames of the first test are written byte by byte from the standards' layouts
(J1939-71, ISO 11783-7, NMEA 2000 via canboat, the project DBC) or copied from public
logs whose values other decoders agree on, never generated from the DBC.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gtrac_id.can.dbc import SignalLayout, load_database, pgn_from_can_id
from gtrac_id.can.decode import decode_message, decode_reference_stations
from gtrac_id.can.encode import encode_message

NAN = float("nan")


@pytest.fixture(scope="module")
def db():
    return load_database(use_cache=False)  # leave the user's cache alone


def h(text: str) -> bytes:
    return bytes.fromhex(text.replace(" ", ""))


# (message name, payload, {signal: expected value}); every signal of the message is listed.
CASES = [
    ("EEC1", h("31 AF 96 E0 2E 00 F0 7D"), dict(
        EngTorqueMode=1, ActlEngPrcntTorqueHighResolution=0.375, DriversDemandEngPercentTorque=50,
        ActualEngPercentTorque=25, EngSpeed=1500, SrcAddrssOfCtrllngDvcForEngCtrl=0,
        EngStarterMode=0, EngDemandPercentTorque=0)),
    # error and not-available ranges; 0xFA (250) and 0xFAFF are the largest valid values
    ("EEC1", h("FE FF FE 00 FE FF FF FA"), dict(
        EngTorqueMode=NAN, ActlEngPrcntTorqueHighResolution=NAN, DriversDemandEngPercentTorque=NAN,
        ActualEngPercentTorque=NAN, EngSpeed=NAN, SrcAddrssOfCtrllngDvcForEngCtrl=NAN,
        EngStarterMode=NAN, EngDemandPercentTorque=125)),
    ("EEC1", h("00 00 00 FF FA 00 0D 00"), dict(
        EngTorqueMode=0, ActlEngPrcntTorqueHighResolution=0, DriversDemandEngPercentTorque=-125,
        ActualEngPercentTorque=-125, EngSpeed=8031.875, SrcAddrssOfCtrllngDvcForEngCtrl=0,
        EngStarterMode=13, EngDemandPercentTorque=-125)),
    ("WBSD", h("C4 09 15 CD 5B 07 05 35"), dict(
        WheelBasedMachineSpeed=2.5, WheelBasedMachineDistance=123456.789, MaxTimeOfTractorPower=5,
        WheelBasedMachineDirection=1, KeySwitchState=1, ImplementStartStopOperations=NAN,
        OperatorDirectionReversed=0)),
    ("WBSD", h("FF FE FF FF FF FE FE FE"), dict(
        WheelBasedMachineSpeed=NAN, WheelBasedMachineDistance=NAN, MaxTimeOfTractorPower=NAN,
        WheelBasedMachineDirection=NAN, KeySwitchState=NAN, ImplementStartStopOperations=NAN,
        OperatorDirectionReversed=NAN)),
    ("GBSD", h("FF FF 00 00 00 FE FF FC"), dict(
        GroundBasedMachineSpeed=NAN, GroundBasedMachineDistance=NAN, GroundBasedMachineDirection=0)),
    ("GBSD", h("01 00 FF FF FF FD FF FD"), dict(
        GroundBasedMachineSpeed=0.001, GroundBasedMachineDistance=4261412.863, GroundBasedMachineDirection=1)),
    ("VDC2", h("7F 7D 60 A4 80 80 7D 7D"), dict(
        SteerWheelAngle=32127 / 1024 - 31.374, SteerWheelTurnCounter=0, SteerWheelAngleSensorType=1,
        YawRate=32932 / 8192 - 3.92, LateralAcceleration=32128 / 2048 - 15.687, LongitudinalAcceleration=0.0)),
    ("VDC2", h("FF FF FF FF FF 00 FE FE"), dict(
        SteerWheelAngle=NAN, SteerWheelTurnCounter=NAN, SteerWheelAngleSensorType=NAN,
        YawRate=NAN, LateralAcceleration=NAN, LongitudinalAcceleration=NAN)),
    ("GuidanceMachineStatus", h("A8 7D 14 1F 7F FF FF FF"), dict(
        EstimatedCurvature=10.0, MechanicalSystemLockout=0, GuidanceSteeringSystemReadiness=1,
        SteeringInputPositionStatus=1, RequestResetCommandStatus=0, GuidanceLimitStatus=0,
        GuidanceSystemCmdExitReasonCode=NAN, GuidanceSystemRemoteEngageSwitchStatus=1)),
    ("GuidanceMachineStatus", h("00 FE AE DF 3E FF FF FF"), dict(
        EstimatedCurvature=NAN, MechanicalSystemLockout=NAN, GuidanceSteeringSystemReadiness=NAN,
        SteeringInputPositionStatus=NAN, RequestResetCommandStatus=NAN, GuidanceLimitStatus=NAN,
        GuidanceSystemCmdExitReasonCode=NAN, GuidanceSystemRemoteEngageSwitchStatus=0)),
    ("GuidanceSystemCommand", h("80 7D FD FF FF FF FF FF"), dict(CurvatureCmd=0.0, CurvatureCmdStatus=1)),
    ("GuidanceSystemCommand", h("00 00 FC FF FF FF FF FF"), dict(CurvatureCmd=-8032.0, CurvatureCmdStatus=0)),
    ("GuidanceSystemCommand", h("00 FE FF FF FF FF FF FF"), dict(CurvatureCmd=NAN, CurvatureCmdStatus=NAN)),
    # candumpSample3.txt line 15 (canboat): 46.0008433 N, 1.3214066 W
    ("PositionRapidUpdate", h("F1 2B 6B 1B 8E 5E 36 FF"), dict(Latitude=460008433e-7, Longitude=-13214066e-7)),
    ("PositionRapidUpdate", h("FF FF FF 7F FE FF FF 7F"), dict(Latitude=NAN, Longitude=NAN)),
    ("PositionRapidUpdate", h("FD FF FF 7F 00 00 00 80"), dict(Latitude=2147483645e-7, Longitude=-2147483648e-7)),
    ("COGSOGRapidUpdate", h("01 FC 5C 3D FA 00 FF FF"), dict(SID=1, COGReference=0, COG=1.5708, SOG=2.5)),
    ("COGSOGRapidUpdate", h("FE FE FF FF FE FF FF FF"), dict(SID=NAN, COGReference=NAN, COG=NAN, SOG=NAN)),
    ("VesselHeading", h("FF 30 75 FF 7F 0C FE FC"), dict(SID=NAN, Heading=3.0, Deviation=NAN, Variation=-0.05, HeadingReference=0)),
    ("VesselHeading", h("00 FD FF 01 80 FE 7F FD"), dict(SID=0, Heading=6.5533, Deviation=-3.2767, Variation=NAN, HeadingReference=1)),
    # sample3_PCAN-View.trc, first 129029 from SA 3 (canboat reference decode)
    ("GNSSPositionData", h("FFDF40A6E9BB22C04B3666C18FBF0600A6C33CA5F84B01A0293B140000000010FC01AC26AC264A12000000"), dict(
        SID=NAN, Date=16607, Time=582740390 * 1e-4, Latitude=486265345585597376 * 1e-16,
        Longitude=93441605863974400 * 1e-16, Altitude=339421600 * 1e-6, GNSSType=0, Method=1, Integrity=0,
        NumberOfSVs=1, HDOP=99.0, PDOP=99.0, GeoidalSeparation=46.82, NumberOfReferenceStations=0)),
    # out-of-range and not-available sentinels, as that receiver sends later
    ("GNSSPositionData", h("00 FEFF FEFFFFFF FEFFFFFFFFFFFF7F FFFFFFFFFFFFFF7F FEFFFFFFFFFFFF7F FF FF FF FF7F FE7F FEFFFF7F FF"), dict(
        SID=0, Date=NAN, Time=NAN, Latitude=NAN, Longitude=NAN, Altitude=NAN, GNSSType=NAN, Method=NAN,
        Integrity=NAN, NumberOfSVs=NAN, HDOP=NAN, PDOP=NAN, GeoidalSeparation=NAN, NumberOfReferenceStations=NAN)),
    ("GNSSPositionData", h("00 0000 00000000 0000000000000080 0100000000000080 0000000000000000 32 FE 02 FDFF 0080 00000080 02"), dict(
        SID=0, Date=0, Time=0.0, Latitude=-(2**63) * 1e-16, Longitude=(1 - 2**63) * 1e-16, Altitude=0.0, GNSSType=2,
        Method=3, Integrity=2, NumberOfSVs=2, HDOP=-0.03, PDOP=-327.68, GeoidalSeparation=-21474836.48,
        NumberOfReferenceStations=2)),
    # pysobus jd.txt / case.txt
    ("VehiclePosition", h("3D 42 23 97 72 2E 72 4B"), dict(Latitude=2535670333e-7 - 210, Longitude=1265774194e-7 - 210)),
    ("VehiclePosition", h("FF FF FF FF 00 00 00 FE"), dict(Latitude=NAN, Longitude=NAN)),
    # TractorHacking engine NAME (Deere, industry group 2)
    ("AddressClaimed", h("56 F5 29 04 00 00 02 20"), dict(
        IdentityNumber=0x09F556, ManufacturerCode=33, ECUInstance=0, FunctionInstance=0, Function=0,
        NameReserved=0, VehicleSystem=1, VehicleSystemInstance=0, IndustryGroup=2, ArbitraryAddressCapable=0)),
    ("AddressClaimed", h("FF FF FF FF FF FF FF FF"), dict(
        IdentityNumber=2**21 - 1, ManufacturerCode=2047, ECUInstance=7, FunctionInstance=31, Function=255,
        NameReserved=1, VehicleSystem=127, VehicleSystemInstance=15, IndustryGroup=7, ArbitraryAddressCapable=1)),
    ("Request", h("00 EE 00"), dict(RequestedPGN=60928)),
    ("Request", h("E3 FE 00"), dict(RequestedPGN=65251)),
    ("GTRAC_AxleSteerStatus", h("D0 84 A8 7A 11 FF FF F5"), dict(
        FrontAxleAngle=20.0, RearAxleAngle=-6.0, SteerMode=1, SteerState=1, Counter=5)),
    ("GTRAC_AxleSteerStatus", h("FF FF 00 FE 2E FF FF FF"), dict(
        FrontAxleAngle=NAN, RearAxleAngle=NAN, SteerMode=NAN, SteerState=2, Counter=15)),
    ("GTRAC_SteerCommand", h("AC 8A 50 78 D1 FF FF 03"), dict(
        FrontAxleAngleCmd=35.0, RearAxleAngleCmd=-12.0, SteerModeCmd=1, CommandStatus=1, Counter=3, Checksum=0)),
    ("GTRAC_SteerCommand", h("00 00 FF FA FF FF FF FE"), dict(
        FrontAxleAngleCmd=-320.0, RearAxleAngleCmd=0xFAFF * 0.01 - 320,
        SteerModeCmd=NAN, CommandStatus=NAN, Counter=14, Checksum=15)),
    ("GTRAC_SpeedCommand", h("B8 0B FD 19 FF FF FF D7"), dict(
        TargetSpeed=3.0, Direction=1, MaxAcceleration=0.5, Counter=7, Checksum=13)),
    ("GTRAC_SpeedCommand", h("FF FF FC FF FF FF FF 00"), dict(
        TargetSpeed=NAN, Direction=0, MaxAcceleration=NAN, Counter=0, Checksum=0)),
    ("GTRAC_DriveStatus", h("29 09 00 7F 80 7B FB F9"), dict(
        DriveSpeedRatio=0.02345, FrontWheelSpeed=2.0, RearWheelSpeed=-1.5, CurrentGear=126, Counter=9)),
    ("GTRAC_DriveStatus", h("FF FE FF FF 00 00 FE F0"), dict(
        DriveSpeedRatio=NAN, FrontWheelSpeed=NAN, RearWheelSpeed=-125.0, CurrentGear=NAN, Counter=0)),
]

EC1_FULL = bytearray(b"\xff" * 40)
EC1_FULL[0:2] = (6400).to_bytes(2, "little")  # idle speed 800 rpm
EC1_FULL[2] = 0x96  # 25 % at idle
EC1_FULL[15:17] = (17600).to_bytes(2, "little")  # high idle 2200 rpm
EC1_FULL[17:19] = (1280).to_bytes(2, "little")  # governor gain 1280 * 0.0007813
EC1_FULL[19:21] = (1200).to_bytes(2, "little")  # SPN 544: 1200 Nm (1-based bytes 20-21)
EC1_FULL[23] = 50  # override time limit 5.0 s
EC1_FULL[24] = 60  # 600 rpm
EC1_FULL[30:32] = (1000).to_bytes(2, "little")  # inertia 4 kg m2
EC1_FULL[34] = 0x01  # variable-rate TSC1 supported (a bit field)
EC1_FULL[35] = 0xFF
EC1_EXPECT = {s: NAN for s in [
    "EngSpeedAtPoint2", "EngPercentTorqueAtPoint2", "EngSpeedAtPoint3", "EngPercentTorqueAtPoint3",
    "EngSpeedAtPoint4", "EngPercentTorqueAtPoint4", "EngSpeedAtPoint5", "EngPercentTorqueAtPoint5",
    "EngMaxMomentaryOverrideSpeedPoint7", "EngRqstdSpeedCtrlRangeUpperLimit",
    "EngRqstdTorqueCtrlRangeLowerLimit", "EngRqstdTorqueCtrlRangeUpperLimit",
    "EngExtRangeRqstdSpeedCtrlRangeUpperLimit", "EngDefaultTorqueLimit"]}
EC1_EXPECT.update(
    EngSpeedAtIdlePoint1=800.0, EngPercentTorqueAtIdlePoint1=25, EngSpeedAtHighIdlePoint6=2200.0,
    EngGainOfEndspeedGovernor=1280 * 0.0007813, EngReferenceTorque=1200, EngMaxMomentaryOverrideTimeLimit=5.0,
    EngRqstdSpeedCtrlRangeLowerLimit=600, EngMomentOfInertia=4.0, SupportVariableRateTSC1Message=1,
    SupportTSC1CtrlPurposeGroup1=255, SupportTSC1CtrlPurposeGroup2=255, SupportTSC1CtrlPurposeGroup3=255,
    SupportTSC1CtrlPurposeGroup4=255)
CASES.append(("EC1", bytes(EC1_FULL), EC1_EXPECT))


def _check(decoded: dict, expected: dict, row: int = 0, label: str = ""):
    for name, want in expected.items():
        got = decoded[name][row]
        if isinstance(want, float) and math.isnan(want):
            assert math.isnan(got), f"{label} {name}: expected NaN, got {got}"
        else:
            assert got == pytest.approx(want, rel=1e-12, abs=1e-12), f"{label} {name}: {got} != {want}"


@pytest.mark.parametrize("name,payload,expected", CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_hand_encoded_frame(db, name, payload, expected):
    layout = db.by_name(name)
    assert set(expected) == {s.name for s in layout.signals}, "every signal must be checked"
    assert len(payload) == layout.length_bytes
    data = np.frombuffer(payload, np.uint8).reshape(1, -1)
    _check(decode_message(layout, data, np.array([len(payload)])), expected, label=name)
    # the same frame inside a wider zero-padded array and among other rows
    wide = np.zeros((3, max(64, len(payload))), np.uint8)
    wide[1, : len(payload)] = data[0]
    dec = decode_message(layout, wide, np.array([len(payload), len(payload), 0]))
    _check(dec, expected, row=1, label=name)
    assert all(math.isnan(v[2]) for v in dec.values()), "a zero-length row has no values"


def test_every_message_has_a_hand_case(db):
    assert {c[0] for c in CASES} == {m.name for m in db.messages_by_pgn.values()}


def test_short_payload_gives_nan_beyond_its_length(db):
    ec1 = db.by_name("EC1")
    data = np.frombuffer(bytes(EC1_FULL), np.uint8).reshape(1, -1)
    out = decode_message(ec1, data, np.array([34]))  # the older 34-byte EC1 of the Deere logs
    assert out["EngReferenceTorque"][0] == 1200
    assert math.isnan(out["SupportVariableRateTSC1Message"][0])  # byte 35
    eec1 = db[61444]
    d = np.frombuffer(h("31 AF 96 E0 2E 00 F0 7D"), np.uint8).reshape(1, -1)
    out = decode_message(eec1, d, np.array([5]))
    assert out["EngSpeed"][0] == 1500 and math.isnan(out["SrcAddrssOfCtrllngDvcForEngCtrl"][0])
    out = decode_message(eec1, d[:, :4], np.array([4]))  # array narrower than the message
    assert out["ActualEngPercentTorque"][0] == 25 and math.isnan(out["EngSpeed"][0])


def _random_frames(rng, n, length):
    data = rng.integers(0, 256, (n, length), dtype=np.uint8)
    k = n // 8
    data[:k] = 0xFF
    data[k : 2 * k] = 0xFE
    data[2 * k : 3 * k] = 0x7F
    # sprinkle sentinel bytes into otherwise random rows
    pos = rng.integers(0, length, n)
    data[np.arange(n), pos] = rng.choice(np.array([0x00, 0x7F, 0x80, 0xFE, 0xFF], np.uint8), n)
    return data


def _compare_with_cantools(msg, layout, data):
    dec = decode_message(layout, data, np.full(len(data), layout.length_bytes))
    nan_seen = 0
    for i in range(len(data)):
        ref = msg.decode(bytes(data[i]), decode_choices=False, scaling=True)
        for sig in layout.signals:
            got = dec[sig.name][i]
            rng = sig.missing_range()
            raw = _raw_of(msg, sig.name, bytes(data[i]))
            should_be_missing = rng is not None and rng[0] <= raw <= rng[1]
            if should_be_missing:
                assert math.isnan(got), (msg.name, sig.name, i)
                nan_seen += 1
            else:
                assert got == float(ref[sig.name]), (msg.name, sig.name, i, got, ref[sig.name])
    return nan_seen


def _raw_of(msg, signal, payload):
    raw = msg.decode(payload, decode_choices=False, scaling=False)[signal]
    s = msg.get_signal_by_name(signal)
    return int(raw) & ((1 << s.length) - 1)  # the bit pattern, as missing ranges are given


def test_equals_cantools_on_random_frames_of_every_message(db):
    import cantools

    from gtrac_id.can.dbc import project_dbc_path

    cdb = cantools.database.load_file(str(project_dbc_path()), strict=True)
    rng = np.random.default_rng(20240601)
    for msg in cdb.messages:
        layout = db[pgn_from_can_id(msg.frame_id)]
        data = _random_frames(rng, 400, msg.length)
        nan_seen = _compare_with_cantools(msg, layout, data)
        if any(s.missing_rule != "none" for s in layout.signals):
            assert nan_seen > 0, msg.name


USER_DBC = """VERSION ""
NS_ :
BS_:
BU_: A
BO_ 2566856958 Mixed: 50 A
 SG_ be12 : 7|12@0+ (0.5,-10) [-10|2037.5] "" Vector__XXX
 SG_ be_s16 : 11|16@0- (1,0) [-32768|32767] "" Vector__XXX
 SG_ be_cross : 27|40@0+ (0.001,0) [0|1] "" Vector__XXX
 SG_ be_wide : 66|60@0+ (0.5,0) [0|1] "" Vector__XXX
 SG_ le64 : 137|64@1- (1e-09,0) [0|1] "" Vector__XXX
 SG_ le64u : 208|64@1+ (1,0) [0|1] "" Vector__XXX
 SG_ int_scaled : 272|24@1+ (10,5) [0|1] "" Vector__XXX
 SG_ s7 : 297|7@1- (0.25,1) [0|1] "" Vector__XXX
 SG_ f32 : 304|32@1+ (1,0) [0|1] "" Vector__XXX
 SG_ big_int : 336|60@1+ (3,7) [0|1] "" Vector__XXX
BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","J1939PG";
BA_DEF_DEF_ "VFrameFormat" "J1939PG";
BA_ "VFrameFormat" BO_ 2566856958 3;
SIG_VALTYPE_ 2566856958 f32 : 1;
"""


def test_big_endian_and_wide_signals_equal_cantools(tmp_path):
    import cantools

    from gtrac_id.can.dbc import parse_dbc

    p = tmp_path / "mixed.dbc"
    p.write_text(USER_DBC)
    cmsg = cantools.database.load_file(str(p), strict=True).messages[0]
    layout = next(iter(parse_dbc(p).values()))
    rng = np.random.default_rng(7)
    data = rng.integers(0, 256, (300, 50), dtype=np.uint8)
    dec = decode_message(layout, data)
    for i in range(len(data)):
        ref = cmsg.decode(bytes(data[i]), decode_choices=False, scaling=True)
        for sig in layout.signals:
            got, want = dec[sig.name][i], ref[sig.name]
            rng_ = sig.missing_range()
            raw = _raw_of(cmsg, sig.name, bytes(data[i])) if not sig.is_float else None
            if rng_ is not None and raw is not None and rng_[0] <= raw <= rng_[1]:
                assert math.isnan(got)
            elif isinstance(want, float) and math.isnan(want):
                assert math.isnan(got)
            else:
                assert got == float(want), (sig.name, i, got, want)
    # encode -> decode round trip on the same odd layout
    enc = encode_message(layout, {k: v for k, v in dec.items() if k != "f32"}, len(data))
    again = decode_message(layout, enc)
    for sig in layout.signals:
        if sig.name == "f32":
            continue
        a, b = dec[sig.name], again[sig.name]
        ok = np.isnan(a) == np.isnan(b)
        assert ok.all(), sig.name
        m = ~np.isnan(a)
        assert np.allclose(a[m], b[m], rtol=1e-15, atol=abs(sig.scale) / 2 + 1e-12), sig.name


def _physical_range(sig: SignalLayout):
    from gtrac_id.can.encode import _valid_raw_bounds

    lo, hi = _valid_raw_bounds(sig)
    a, b = lo * sig.scale + sig.offset, hi * sig.scale + sig.offset
    return min(a, b), max(a, b)


def test_encode_decode_round_trip_every_message(db):
    rng = np.random.default_rng(3)
    n = 500
    for layout in db.messages_by_pgn.values():
        values = {}
        for sig in layout.signals:
            lo, hi = _physical_range(sig)
            v = rng.uniform(lo, hi, n)
            v[:5] = [lo, hi, NAN, lo, hi]
            values[sig.name] = v
        payload = encode_message(layout, values, n)
        assert payload.shape == (n, layout.length_bytes) and payload.dtype == np.uint8
        back = decode_message(layout, payload)
        for sig in layout.signals:
            v, b = values[sig.name], back[sig.name]
            if sig.missing_rule == "none":
                nan_in = np.isnan(v)
                # NaN encodes as all ones, a number for 'none' signals
                assert (b[nan_in] == (2**sig.length - 1) * sig.scale + sig.offset).all()
                m = ~nan_in
            else:
                assert (np.isnan(b) == np.isnan(v)).all(), (layout.name, sig.name)
                m = ~np.isnan(v)
            tol = abs(sig.scale) / 2 * (1 + 1e-9) + 8 * np.spacing(np.abs(v[m]).max())
            assert np.abs(b[m] - v[m]).max() <= tol, (layout.name, sig.name)


def test_encode_fills_unused_bits_and_missing_signals(db):
    steer = db.by_name("GTRAC_AxleSteerStatus")
    out = encode_message(steer, {"FrontAxleAngle": 20.0, "RearAxleAngle": -6.0, "SteerMode": 1, "SteerState": 1, "Counter": 5})
    assert out.tobytes() == h("D0 84 A8 7A 11 FF FF F5")
    cmd = db.by_name("GuidanceSystemCommand")
    assert encode_message(cmd, {}, 2).tobytes() == b"\xff" * 16
    assert encode_message(cmd, {"CurvatureCmd": np.array([0.0, NAN, 1e9])}).tobytes() == (
        h("80 7D FF FF FF FF FF FF") + b"\xff" * 8 + h("FF FD FF FF FF FF FF FF"))
    pos = db.by_name("PositionRapidUpdate")
    assert encode_message(pos, {"Latitude": NAN}).tobytes() == h("FF FF FF 7F FF FF FF 7F")
    gnss = db.by_name("GNSSPositionData")
    enc = encode_message(gnss, {"NumberOfSVs": 9, "HDOP": 0.99})
    assert enc.shape == (1, 43) and enc[0, 33] == 9 and enc[0, 34:36].tobytes() == h("63 00")
    with pytest.raises(KeyError):
        encode_message(cmd, {"NoSuchSignal": 1.0})


def test_reference_stations():
    # pysobus case.txt: 7 fast-packet frames of 129029 (sequence 3), 47 bytes
    frames = ["602FD6004154534F", "612740B7D83CDCCF", "620B06009479BE0C", "633C6CF4D13E1B0A",
              "6400000000230009", "656300AF0065F2FF", "66FF015F08BC0201"]
    body = bytes.fromhex(frames[0])[2:] + b"".join(bytes.fromhex(f)[1:] for f in frames[1:])
    payload = body[:0x2F]
    two = payload[:42] + b"\x02" + payload[43:] + h("F0 FF FE FF")  # a second, not-available station
    out = decode_reference_stations([payload, h("00") * 43, two, payload[:45]])
    assert out["message"].tolist() == [0, 2, 2]
    assert out["station"].tolist() == [0, 0, 1]
    assert out["type"].tolist()[:2] == [15, 15] and out["station_id"].tolist()[:2] == [133, 133]
    assert out["age_s"].tolist()[:2] == [7.0, 7.0]
    assert out["type"][2] == 0 and math.isnan(out["station_id"][2]) and math.isnan(out["age_s"][2])
    assert decode_reference_stations([])["message"].size == 0


def test_signals_at_the_end_of_the_payload_equal_cantools(tmp_path):
    import cantools

    from gtrac_id.can.dbc import parse_dbc

    fid = 0x80000000 | 0x18FF21FE
    p = tmp_path / "tail.dbc"
    p.write_text(
        f'VERSION ""\nNS_ :\nBS_:\nBU_: A\nBO_ {fid} Tail: 8 A\n'
        ' SG_ le24 : 40|24@1+ (0.5,1) [0|1] "" Vector__XXX\n'
        ' SG_ be24 : 15|24@0- (1,0) [0|1] "" Vector__XXX\n'
        ' SG_ le3 : 37|3@1+ (1,0) [0|1] "" Vector__XXX\n'
    )
    cmsg = cantools.database.load_file(str(p), strict=True).messages[0]
    layout = next(iter(parse_dbc(p).values()))
    data = np.random.default_rng(11).integers(0, 256, (200, 8), dtype=np.uint8)
    dec = decode_message(layout, data)
    for i in range(len(data)):
        ref = cmsg.decode(bytes(data[i]), decode_choices=False, scaling=True)
        for sig in layout.signals:
            raw = _raw_of(cmsg, sig.name, bytes(data[i]))
            lo, hi = sig.missing_range()
            if lo <= raw <= hi:
                assert math.isnan(dec[sig.name][i])
            else:
                assert dec[sig.name][i] == float(ref[sig.name])


# -- a vendor's J1939 DBC: channels by SPN ----------------------------------------------

# EEC1 1500 rpm / 25 % from the engine (0x00), 2000 rpm / 25 % from a second engine
# controller (0x21); WBSD 2.5 m/s in reverse, then forward, from the TECU.
VENDOR_LOG = (b"(1700000000.000000) can0 0CF00400#31AF96E02E00F07D\n"
              b"(1700000000.010000) can0 0CF00421#31AF96803E00F07D\n"
              b"(1700000000.020000) can0 18FE48F0#C409000000FFFFFC\n"
              b"(1700000000.030000) can0 18FE48F0#C409000000FFFFFD\n")


def test_a_vendor_j1939_dbc_fills_the_channels_by_spn(tmp_path):
    """``--dbc`` with a vendor's J1939 DBC (EngineSpeed, ActualEnginePercentTorque,
    WheelBasedSpeed, MachineDirection): its messages replace the project's by PGN and
    the channels still fill, by SPN, with the source address kept."""
    from vendor_dbc import write_vendor_dbc

    from gtrac_id.decoding.pipeline import DecodeOptions, decode

    log = tmp_path / "v.log"
    log.write_bytes(VENDOR_LOG)
    vendor = write_vendor_dbc(tmp_path)
    table, summary = decode(log, options=DecodeOptions(dbc=(vendor,)))
    assert (summary["frames"], summary["decoded_frames"]) == (4, 4)
    eng = table[table["pgn"] == 61444]
    assert eng["source_address"].tolist() == [0x00, 0x21]
    assert eng["engine_speed_rpm"].tolist() == [1500.0, 2000.0]
    assert eng["engine_torque_pct"].tolist() == [25.0, 25.0]
    assert table[table["pgn"] == 65096]["wheel_speed_mps"].tolist() == [-2.5, 2.5]  # MachineDirection, SPN 1864
    # the same numbers as the project DBC's own names give
    own, _ = decode(log)
    cols = ["time_s", "pgn", "source_address", "engine_speed_rpm", "engine_torque_pct", "wheel_speed_mps"]
    assert table[cols].equals(own[cols])


def test_the_decode_command_takes_a_vendor_dbc(tmp_path):
    import pyarrow.parquet as pq
    from vendor_dbc import write_vendor_dbc

    from gtrac_id.cli import main

    log = tmp_path / "v.log"
    log.write_bytes(VENDOR_LOG)
    out = tmp_path / "v.parquet"
    assert main(["decode", str(log), "--dbc", str(write_vendor_dbc(tmp_path)), "-o", str(out), "-q"]) == 0
    t = pq.read_table(out).to_pandas()
    assert t["engine_speed_rpm"].dropna().tolist() == [1500.0, 2000.0]


def _eec1(*signals: SignalLayout):
    from gtrac_id.can.dbc import MessageLayout

    return MessageLayout("EEC1", 61444, 8, signals=signals)


def _sig(name: str, spn: int | None, start: int = 24) -> SignalLayout:
    return SignalLayout(name, start, 16, scale=0.125, unit="rpm", spn=spn)


def test_a_channel_takes_its_signal_by_spn_first_and_by_name_second():
    from gtrac_id.bus.channels import channels_of_message

    a, b = np.array([1000.0]), np.array([2000.0])
    # SPN 190 under another name wins over the project's name
    lay = _eec1(_sig("EngSpeed", 4444, 8), _sig("RPM", 190))
    assert channels_of_message(61444, {"EngSpeed": a, "RPM": b}, lay)["engine_speed_rpm"].tolist() == [2000.0]
    # no SPN 190 anywhere: by the project's name, when that signal says no other SPN
    lay = _eec1(_sig("EngSpeed", None), _sig("RPM", None, 8))
    assert channels_of_message(61444, {"EngSpeed": a, "RPM": b}, lay)["engine_speed_rpm"].tolist() == [1000.0]
    lay = _eec1(_sig("EngSpeed", 4444))
    assert "engine_speed_rpm" not in channels_of_message(61444, {"EngSpeed": a}, lay)
    # without a layout: by name, as before
    assert channels_of_message(61444, {"EngSpeed": a})["engine_speed_rpm"].tolist() == [1000.0]
    # the signals passed in are not changed
    sigs = {"EngSpeed": a, "RPM": b}
    channels_of_message(61444, sigs, _eec1(_sig("EngSpeed", 4444, 8), _sig("RPM", 190)))
    assert sigs == {"EngSpeed": a, "RPM": b}
