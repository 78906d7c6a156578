"""The G-trac proprietary messages (65296-65299, Proprietary B) are G-trac messages only
from the senders the project DBC names: other vehicles use the same numbers.

65296 from 0x13, 65299 from 0x03, 65297/65298 from the address the automation
computer's NAME (function 130, industry group 2) has claimed, 0x80 while none has (the
tractor's rule, as the twin's CommandGate applies it); ``--source PGN=SA`` names another
sender.  Frames from other senders are unknown frames, and the accounting stays exact.
"""

from __future__ import annotations

import numpy as np
import pytest

from gtrac_id.can import j1939
from gtrac_id.can.dbc import load_database
from gtrac_id.can.io import read_log
from gtrac_id.can.nodes import NodeTable
from gtrac_id.can.stream import LogDecoder

AC = j1939.Name(identity_number=7, manufacturer_code=1, function=130, industry_group=2,
                arbitrary_address_capable=1).value
OTHER = j1939.Name(identity_number=9, manufacturer_code=1, function=60, industry_group=2,
                   arbitrary_address_capable=1).value

AXLES = "E880007D11FFFFF0"     # 65296: front 10 deg, rear 0
DRIVE = "E803008000807DF0"     # 65299
STEER = "F47E007DD1FFFF00"     # 65297: front 5 deg
SPEED = "E80301FFFFFFFF00"     # 65298: 1 m/s forward


def _claim(sa: int, name: int) -> str:
    return f"18EEFF{sa:02X}#{name.to_bytes(8, 'little').hex().upper()}"


#: (candump frame, decoded?) in bus order
SEQUENCE = [
    ("0CFF1013#" + AXLES, True),        # steering controller
    ("0CFF1027#" + AXLES, False),       # another vehicle's 0xFF10
    ("18FF1303#" + DRIVE, True),        # transmission
    ("18FF1305#" + DRIVE, False),
    ("0CFF1180#" + STEER, True),        # no claim seen yet: 0x80
    ("0CFF1181#" + STEER, False),
    (_claim(0x81, AC), True),           # the automation computer claims 0x81
    ("0CFF1180#" + STEER, False),
    ("0CFF1181#" + STEER, True),
    ("0CFF1281#" + SPEED, True),
    (_claim(0x80, OTHER), True),        # another node takes 0x80: no change
    ("0CFF1181#" + STEER, True),
    (_claim(0xFE, AC), True),           # the automation computer cannot claim: no address
    ("0CFF1181#" + STEER, False),
    ("0CFF1180#" + STEER, False),
]


def _log(tmp_path, sequence=SEQUENCE, name="senders.log"):
    p = tmp_path / name
    p.write_text("".join(f"({1700000000 + 0.01 * i:.6f}) can0 {f}\n" for i, (f, _) in enumerate(sequence)))
    return p


def _feed(path, chunk_frames=1000, sources=None):
    dec = LogDecoder(load_database(), sources)
    out: dict[int, list[int]] = {}
    for chunk in read_log(path, chunk_frames=chunk_frames):
        for ms in dec.feed(chunk):
            out.setdefault(ms.pgn, []).extend(ms.source_address.tolist())
    return dec, out


@pytest.mark.parametrize("chunk_frames", [1000, 1, 3, 4, 7])
def test_proprietary_messages_only_from_their_senders(tmp_path, chunk_frames):
    dec, by_pgn = _feed(_log(tmp_path), chunk_frames)
    c = dec.counts
    decoded = sum(ok for _, ok in SEQUENCE)
    assert (c.frames, c.decoded_frames, c.unknown_frames, c.transport_frames) == (
        len(SEQUENCE), decoded, len(SEQUENCE) - decoded, 0)
    assert c.decoded_frames + c.transport_frames + c.unknown_frames == c.frames
    assert by_pgn[65296] == [0x13] and by_pgn[65299] == [0x03]
    assert by_pgn[65297] == [0x80, 0x81, 0x81] and by_pgn[65298] == [0x81]
    health = {(m["pgn"], m["source_address"]) for m in dec.finish()["messages"]}
    assert {(p, sa) for p, sa in health if 65296 <= p <= 65299} == {
        (65296, 0x13), (65299, 0x03), (65297, 0x80), (65297, 0x81), (65298, 0x81)}


def test_source_option_names_the_sender(tmp_path):
    path = _log(tmp_path)
    dec, by_pgn = _feed(path, sources={65297: 0x80, 65296: 0x27})
    assert by_pgn[65297] == [0x80, 0x80, 0x80]  # claims no longer matter
    assert by_pgn[65296] == [0x27] and by_pgn[65298] == [0x81]
    c = dec.counts
    assert c.decoded_frames + c.unknown_frames == c.frames == len(SEQUENCE)


def test_decode_channels_follow_the_senders(tmp_path):
    from gtrac_id.decoding.pipeline import DecodeOptions, decode

    path = _log(tmp_path)
    table, summary = decode(path)
    decoded = sum(ok for _, ok in SEQUENCE)
    assert (summary["decoded_frames"], summary["unknown_frames"]) == (decoded, len(SEQUENCE) - decoded)
    assert table.loc[table["pgn"] == 65296, "source_address"].tolist() == [0x13]
    assert table.loc[table["front_axle_angle_deg"].notna(), "front_axle_angle_deg"].tolist() == [10.0]
    assert table.loc[table["pgn"] == 65297, "source_address"].tolist() == [0x80, 0x81, 0x81]
    table, summary = decode(path, options=DecodeOptions(sources={65296: 0x27}))
    assert table.loc[table["pgn"] == 65296, "source_address"].tolist() == [0x27]
    assert summary["decoded_frames"] == decoded  # one 65296 for another


def test_another_node_at_0x80_and_no_claim_of_the_automation_computer(tmp_path):
    seq = [(_claim(0x80, OTHER), True), ("0CFF1180#" + STEER, False), ("0CFF1280#" + SPEED, False),
           ("0CFF1013#" + AXLES, True)]
    dec, by_pgn = _feed(_log(tmp_path, seq))
    assert 65297 not in by_pgn and 65298 not in by_pgn and by_pgn[65296] == [0x13]
    assert dec.counts.unknown_frames == 2


def test_every_path_that_decodes_a_log_applies_the_rule(tmp_path, monkeypatch):
    """metrics / analysis (read_log_data) and the replay (the fit's, simulate --replay's,
    the twin's: replay_commands, through read_log_data) decode through the LogDecoder: no
    other sender's 0xFF10..0xFF13 reaches them."""
    import gtrac_id.sim.logs as sim_logs
    from gtrac_id.analysis.logdata import read_log_data

    path = _log(tmp_path)
    data = read_log_data(path, signals=None)
    assert data.messages[65296]["source_address"].tolist() == [0x13]
    assert data.messages[65297]["source_address"].tolist() == [0x80, 0x81, 0x81]
    read = []
    monkeypatch.setattr(sim_logs, "read_log_data", lambda *a, **k: read.append(k) or read_log_data(*a, **k))
    cmd, start = sim_logs.replay_commands(path)
    assert read == [{"signals": sim_logs.REPLAY_SIGNALS}]
    steer_at = [1700000000 + 0.01 * i for i in (4, 8, 11)]  # the accepted senders' SteerCommands
    np.testing.assert_allclose(cmd["time_abs_s"], steer_at, rtol=0, atol=1e-6)
    assert cmd["front_axle_angle_cmd_deg"].tolist() == [5.0] * 3 and start["front_deg"] == 10.0


def test_the_decoder_and_the_twin_agree_on_the_command_source():
    """NodeTable.function_address is the rule of the twin's CommandGate, claim by claim."""
    from gtrac_id.twin.commands import CommandGate

    db = load_database()
    names = [AC, AC + 1, OTHER, OTHER + 5]  # two automation computers, two other nodes
    for seed in range(40):
        rng = np.random.default_rng(seed)
        gate = CommandGate(db, 2.5)
        table = NodeTable()
        t = 0.0
        for _ in range(12):
            t += float(rng.choice([0.01, 0.1, 0.3]))
            sa = int(rng.choice([0x80, 0x81, 0x82, 0xFE]))
            name = int(rng.choice(names))
            gate.observe_claim(t, sa, name)
            table.update([t], [sa], [list(name.to_bytes(8, "little"))])
            assert table.function_address(130, 0x80) == gate.command_source(), (seed, t)
