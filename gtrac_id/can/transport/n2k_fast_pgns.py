"""NMEA 2000 PGNs sent as fast packets (data, no logic).

Source: canboat/canboat, ``docs/canboat.json`` (Apache-2.0, (C) 2009-2026 Kees Verruijt),
commit 01d0dc3dd24328c05cbeee384c477d36ea8066f6, database version 8.0.0-beta3, schema
2.5.0: every PGN whose ``"Type"`` is ``"Fast"`` (181 distinct PGNs).  The facts were
extracted as a list of numbers; no code was copied.

The manufacturer-proprietary fast-packet ranges are included whole, as NMEA 2000 defines
them: 126720 (0x1EF00, addressed, PDU1) and 130816..131071 (0x1FF00..0x1FFFF,
non-addressed).  The standardized range 126976..130815 is "mixed" single/fast, so only
the PGNs listed here are fast packets there.  PGN 65240 (ISO Commanded Address) is sent
with ISO 11783 TP BAM, not as a fast packet, and is not listed.

Note: on a J1939 bus PGN 126720 is Proprietary A2 (single frame); see
``gtrac_id.can.transport.sessions.Reassembler(fast_packet_pgns=...)``.
"""

from __future__ import annotations

__all__ = ["FAST_PACKET_PGN_LIST", "FAST_PACKET_PROPRIETARY_RANGE"]

#: The standardized fast-packet PGNs listed by canboat, plus 126720 (sorted).
FAST_PACKET_PGN_LIST: tuple[int, ...] = (
    126208, 126464, 126720, 126983, 126984, 126985, 126986, 126987, 126988, 126996,
    126998, 127233, 127237, 127489, 127490, 127491, 127494, 127495, 127496, 127497,
    127498, 127503, 127504, 127506, 127507, 127509, 127510, 127511, 127512, 127513,
    127514, 128275, 128520, 128538, 129029, 129038, 129039, 129040, 129041, 129044,
    129045, 129284, 129285, 129301, 129302, 129538, 129540, 129541, 129542, 129545,
    129547, 129549, 129551, 129556, 129792, 129793, 129794, 129795, 129796, 129797,
    129798, 129799, 129800, 129801, 129802, 129803, 129804, 129805, 129806, 129807,
    129808, 129809, 129810, 129811, 129812, 129813, 129814, 129815, 129816, 130052,
    130053, 130054, 130060, 130061, 130064, 130065, 130066, 130067, 130068, 130069,
    130070, 130071, 130072, 130073, 130074, 130320, 130321, 130322, 130323, 130324,
    130329, 130330, 130561, 130562, 130563, 130564, 130565, 130566, 130567, 130568,
    130569, 130570, 130571, 130572, 130573, 130574, 130575, 130577, 130578, 130580,
    130581, 130583, 130584, 130586
)

#: Manufacturer-proprietary fast-packet range (inclusive), all fast packets.
FAST_PACKET_PROPRIETARY_RANGE: tuple[int, int] = (130816, 131071)
