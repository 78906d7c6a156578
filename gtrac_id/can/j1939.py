"""J1939 / ISO 11783 / NMEA 2000 identifier fields, PGNs and the 64-bit NAME, columnar.

A 29-bit identifier is ``priority (3) | EDP (1) | DP (1) | PF (8) | PS (8) | SA (8)``.
The PGN is the 18 bits EDP, DP, PF, PS; for PDU1 (PF < 240) PS is the destination
address and the PGN carries PS = 0, for PDU2 (PF >= 240) PS is the group extension and
the message goes to every node (destination 0xFF).

Every function takes numpy arrays (or scalars) and works on all elements at once.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from gtrac_id.can.transport.n2k_fast_pgns import FAST_PACKET_PGN_LIST, FAST_PACKET_PROPRIETARY_RANGE

__all__ = [
    "PGN_REQUEST",
    "PGN_ADDRESS_CLAIMED",
    "PGN_TP_CM",
    "PGN_TP_DT",
    "PGN_ETP_CM",
    "PGN_ETP_DT",
    "PGN_COMMANDED_ADDRESS",
    "PGN_PROPRIETARY_A2",
    "ADDRESS_GLOBAL",
    "ADDRESS_NULL",
    "FAST_PACKET_PGNS",
    "NAME_FIELDS",
    "Name",
    "split_id",
    "make_id",
    "pgn_of",
    "is_pdu1",
    "is_fast_packet",
    "fast_packet_lut",
    "decode_names",
    "encode_names",
    "name_values",
]

PGN_REQUEST = 59904  # 0xEA00
PGN_ADDRESS_CLAIMED = 60928  # 0xEE00 (also Cannot Claim, from source 254)
PGN_TP_CM = 60416  # 0xEC00 transport protocol, connection management
PGN_TP_DT = 60160  # 0xEB00 transport protocol, data transfer
PGN_ETP_CM = 51200  # 0xC800 extended transport protocol, connection management
PGN_ETP_DT = 50944  # 0xC700 extended transport protocol, data transfer
PGN_COMMANDED_ADDRESS = 65240  # 0xFED8
#: 0x1EF00: on a J1939 / ISO 11783 bus Proprietary A2 (single frame, PDU1); in NMEA 2000
#: the manufacturer-proprietary addressed fast packet.  The John Deere logs send it as
#: single frames (0DEF0603#0101FFFF...): leave it out of ``Reassembler(fast_packet_pgns=)``
#: on such a bus.
PGN_PROPRIETARY_A2 = 126720

ADDRESS_GLOBAL = 0xFF
ADDRESS_NULL = 0xFE  # 'cannot claim' / no address yet

#: NMEA 2000 PGNs sent as fast packets: canboat's list (see ``n2k_fast_pgns``) plus the
#: proprietary ranges 126720 and 130816..131071.
FAST_PACKET_PGNS: frozenset[int] = frozenset(FAST_PACKET_PGN_LIST) | frozenset(
    range(FAST_PACKET_PROPRIETARY_RANGE[0], FAST_PACKET_PROPRIETARY_RANGE[1] + 1)
)

# 2**18 booleans: one lookup per frame instead of a set search.
_FAST_LUT = np.zeros(1 << 18, dtype=bool)
_FAST_LUT[np.fromiter(FAST_PACKET_PGNS, dtype=np.int64)] = True


def fast_packet_lut(pgns=None) -> np.ndarray:
    """Boolean lookup table over all 2**18 PGNs, true for the given fast-packet PGNs."""
    if pgns is None:
        return _FAST_LUT
    lut = np.zeros(1 << 18, dtype=bool)
    p = np.fromiter((int(x) for x in pgns), dtype=np.int64)
    if p.size:
        if p.min() < 0 or p.max() >= (1 << 18):
            raise ValueError("a PGN is an 18-bit number")
        lut[p] = True
    return lut


def _scalar_out(was_scalar: bool, *arrays):
    if was_scalar:
        return tuple(int(a) for a in arrays) if len(arrays) > 1 else int(arrays[0])
    return arrays if len(arrays) > 1 else arrays[0]


def split_id(can_id):
    """Split 29-bit identifiers into (priority, pgn, destination, source).

    Parameters
    ----------
    can_id : array_like of int, shape (n,), or a scalar

    Returns
    -------
    priority : ndarray of uint8
    pgn : ndarray of uint32
        18 bits (EDP, DP, PF, PS), PS = 0 for PDU1.
    destination : ndarray of uint8
        PS for PDU1, 0xFF (global) for PDU2.
    source : ndarray of uint8
        Scalars in give Python ints out.
    """
    scalar = np.ndim(can_id) == 0
    cid = np.asarray(can_id).astype(np.uint32, copy=False) & np.uint32(0x1FFFFFFF)
    priority = ((cid >> np.uint32(26)) & np.uint32(0x7)).astype(np.uint8)
    pf = (cid >> np.uint32(16)) & np.uint32(0xFF)
    ps = (cid >> np.uint32(8)) & np.uint32(0xFF)
    pdu1 = pf < 240
    raw = (cid >> np.uint32(8)) & np.uint32(0x3FFFF)
    pgn = np.where(pdu1, raw & np.uint32(0x3FF00), raw).astype(np.uint32)
    destination = np.where(pdu1, ps, np.uint32(ADDRESS_GLOBAL)).astype(np.uint8)
    source = (cid & np.uint32(0xFF)).astype(np.uint8)
    return _scalar_out(scalar, priority, pgn, destination, source)


def pgn_of(can_id):
    """The PGN of 29-bit identifiers (see :func:`split_id`)."""
    return split_id(can_id)[1]


def is_pdu1(pgn):
    """True where the PGN is PDU1 (PF < 240: destination-specific)."""
    p = np.asarray(pgn).astype(np.uint32, copy=False)
    out = ((p >> np.uint32(8)) & np.uint32(0xFF)) < 240
    return bool(out) if np.ndim(pgn) == 0 else out


def make_id(pgn, source, priority=6, destination=ADDRESS_GLOBAL):
    """Build 29-bit identifiers; the inverse of :func:`split_id`.

    For a PDU1 PGN the destination goes into PS (the PGN's own PS bits are ignored);
    for a PDU2 PGN the destination is ignored.  Arguments broadcast like numpy arrays;
    scalars in give a Python int out.
    """
    scalar = all(np.ndim(a) == 0 for a in (pgn, source, priority, destination))
    p = np.asarray(pgn).astype(np.uint32) & np.uint32(0x3FFFF)
    sa = np.asarray(source).astype(np.uint32) & np.uint32(0xFF)
    pr = np.asarray(priority).astype(np.uint32) & np.uint32(0x7)
    da = np.asarray(destination).astype(np.uint32) & np.uint32(0xFF)
    pdu1 = ((p >> np.uint32(8)) & np.uint32(0xFF)) < 240
    body = np.where(pdu1, (p & np.uint32(0x3FF00)) | da, p)
    cid = ((pr << np.uint32(26)) | (body << np.uint32(8)) | sa).astype(np.uint32)
    return int(cid) if scalar else cid


def is_fast_packet(pgn):
    """True where the PGN is sent as an NMEA 2000 fast packet (``FAST_PACKET_PGNS``)."""
    p = np.asarray(pgn).astype(np.int64, copy=False)
    out = np.zeros(p.shape, dtype=bool)
    ok = (p >= 0) & (p < (1 << 18))
    out[ok] = _FAST_LUT[p[ok]]
    return bool(out) if np.ndim(pgn) == 0 else out


# --------------------------------------------------------------------------- NAME

#: (field, first bit, width) of the 64-bit NAME (ISO 11783-5 / J1939-81), LSB first.
NAME_FIELDS: tuple[tuple[str, int, int], ...] = (
    ("identity_number", 0, 21),
    ("manufacturer_code", 21, 11),
    ("ecu_instance", 32, 3),
    ("function_instance", 35, 5),
    ("function", 40, 8),
    ("reserved", 48, 1),
    ("vehicle_system", 49, 7),
    ("vehicle_system_instance", 56, 4),
    ("industry_group", 60, 3),
    ("arbitrary_address_capable", 63, 1),
)


def name_values(data) -> np.ndarray:
    """NAME values (uint64) of 8-byte little-endian rows, shape (n, >=8) -> (n,)."""
    d = np.ascontiguousarray(np.asarray(data, dtype=np.uint8)[..., :8])
    return d.view("<u8")[..., 0].astype(np.uint64)


def decode_names(data) -> dict[str, np.ndarray]:
    """Decode NAMEs into their fields.

    Parameters
    ----------
    data : array_like of uint8, shape (n, >=8) (the frame bytes as sent, LSB first),
        or of uint64, shape (n,) (NAME values)

    Returns
    -------
    dict of field name -> ndarray (uint32, shape (n,)), plus ``"name"`` (uint64 values).
    """
    a = np.asarray(data)
    v = name_values(a) if a.dtype == np.uint8 else a.astype(np.uint64)
    out = {"name": v}
    for fname, shift, width in NAME_FIELDS:
        out[fname] = ((v >> np.uint64(shift)) & np.uint64((1 << width) - 1)).astype(np.uint32)
    return out


def encode_names(**fields) -> np.ndarray:
    """NAME values (uint64) from field arrays (missing fields are 0); inverse of
    :func:`decode_names`.  A field value too wide for its bits raises ValueError."""
    unknown = set(fields) - {f for f, _, _ in NAME_FIELDS}
    if unknown:
        raise ValueError(f"unknown NAME fields: {sorted(unknown)}")
    shape = np.broadcast_shapes(*(np.shape(v) for v in fields.values())) if fields else ()
    v = np.zeros(shape, dtype=np.uint64)
    for fname, shift, width in NAME_FIELDS:
        if fname not in fields:
            continue
        x = np.asarray(fields[fname]).astype(np.int64)
        if np.any(x < 0) or np.any(x >= (1 << width)):
            raise ValueError(f"NAME field {fname} takes {width} bits")
        v |= x.astype(np.uint64) << np.uint64(shift)
    return v


@dataclass(frozen=True)
class Name:
    """One 64-bit NAME, field by field."""

    identity_number: int = 0
    manufacturer_code: int = 0
    ecu_instance: int = 0
    function_instance: int = 0
    function: int = 0
    reserved: int = 0
    vehicle_system: int = 0
    vehicle_system_instance: int = 0
    industry_group: int = 0
    arbitrary_address_capable: int = 0

    def __post_init__(self) -> None:
        for fname, _shift, width in NAME_FIELDS:
            x = getattr(self, fname)
            if not 0 <= int(x) < (1 << width):
                raise ValueError(f"NAME field {fname}={x} does not fit in {width} bits")

    @property
    def value(self) -> int:
        """The NAME as a 64-bit integer (lower value = higher claim priority)."""
        v = 0
        for fname, shift, _width in NAME_FIELDS:
            v |= int(getattr(self, fname)) << shift
        return v

    def to_bytes(self) -> bytes:
        """The 8 data bytes of an Address Claimed frame (little-endian)."""
        return self.value.to_bytes(8, "little")

    @property
    def hex(self) -> str:
        """16 upper-case hex digits of :attr:`value` (most significant first)."""
        return f"{self.value:016X}"

    @classmethod
    def from_value(cls, value: int) -> "Name":
        value = int(value)
        if not 0 <= value < (1 << 64):
            raise ValueError("a NAME is a 64-bit unsigned number")
        return cls(**{f: (value >> s) & ((1 << w) - 1) for f, s, w in NAME_FIELDS})

    @classmethod
    def from_bytes(cls, data) -> "Name":
        b = bytes(data)
        if len(b) < 8:
            raise ValueError("a NAME takes 8 bytes")
        return cls.from_value(int.from_bytes(b[:8], "little"))

    def to_dict(self) -> dict[str, int]:
        return asdict(self)
