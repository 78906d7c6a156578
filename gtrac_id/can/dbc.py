"""The format-free message database: signal and message layouts keyed by PGN.

The model (:class:`SignalLayout`, :class:`MessageLayout`, :class:`Database`) is kept
apart from the DBC parser, as cantools keeps its database model apart from its
parsers: :mod:`gtrac_id.can.decode` works on the model only, and only
:func:`parse_dbc` imports cantools.

Parsing a DBC with cantools costs about a quarter of a second just to import it, so
:func:`load_database` caches the parsed model as a small JSON file, keyed by a hash of
the DBC files' bytes and the package version, and loads it from there without
importing cantools.  The cache lives in ``$GTRAC_ID_CACHE_DIR``, else
``%LOCALAPPDATA%/gtrac-id`` on Windows and ``~/.cache/gtrac-id`` elsewhere.  An
unwritable or corrupt cache is never an error: the DBC is parsed again.

Where the project DBC's layouts come from: SAE J1939-71 as published in the J1939
Digital Annex (EEC1, EC1, VDC2, Vehicle Position), ISO 11783-7 as published in the
isobus.net PGN/SPN database (65096, 65097, 44032, 44288), the NMEA 2000 field tables
of canboat's ``docs/canboat.json`` (129025, 129026, 127250, 129029), J1939-81 /
ISO 11783-5 for the NAME (60928), J1939-21 for the Request (59904), and
the G-trac interface (docs/twin.md) for the proprietary 65296-65299.  The DBC's comments say the same
per message.

Missing values
--------------
Each signal carries a ``missing_rule`` that says which raw values are "not available"
or "error" and so decode to NaN, never to a number:

``'j1939'``
    SAE J1939-71 ranges on the unsigned raw bits: a 1-bit field has none; 2..7-bit
    fields lose their top two values (2-bit: 2 error, 3 not available; 4-bit: 14, 15);
    fields of 8 bits or more lose ``0xFE << (length - 8)`` and up (one byte 0xFE, 0xFF;
    two bytes 0xFE00..0xFFFF; four bytes 0xFE000000..0xFFFFFFFF).  A *signed* field
    under this rule (J1939 itself has none; users' DBCs may) loses its two largest
    positive values, as NMEA 2000 does, so that small negative numbers survive.
``'nmea2000'``
    NMEA 2000 (canboat): unsigned fields of 4 bits or more lose their top two values
    (max = not available, max-1 = out of range); 2- and 3-bit fields lose only the
    maximum (their max-1 is often a real value, e.g. integrity 2 = caution); 1-bit
    fields none.  Signed fields lose 0x7F..FF and 0x7F..FE.
``'none'``
    Every raw value is a number: counters, checksums, NAME fields, the requested
    PGN, bit fields.

In a DBC the rule is the signal attribute ``GtracMissingRule`` (ENUM "j1939",
"nmea2000", "none"); where a signal does not set it, the message attribute
``GtracMsgMissingRule`` applies, whose default is ``j1939``.  A user's DBC without
these attributes therefore gets the J1939 rule everywhere.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Iterable

try:  # CPython's builtin BLAKE2: ``import hashlib`` loads OpenSSL, 2.5 ms of every decode's start
    from _blake2 import blake2b
except ImportError:  # another Python
    from hashlib import blake2b

from gtrac_id import __version__
from gtrac_id.errors import DbcError
from gtrac_id.outputs import replace_atomically

__all__ = [
    "MISSING_RULES",
    "SignalLayout",
    "MessageLayout",
    "Database",
    "pgn_from_can_id",
    "project_dbc_path",
    "cache_dir",
    "parse_dbc",
    "load_database",
]

MISSING_RULES = ("j1939", "nmea2000", "none")

#: Bump when the cached JSON's layout changes (2: SignalLayout.spn, MessageLayout.source_address
#: and sender_function).  The key of a cache file includes it, and :meth:`Database.from_json`
#: refuses a file of another schema or one that lacks a field.
_CACHE_SCHEMA = 2


@dataclass(frozen=True)
class SignalLayout:
    """Where a signal sits in a payload and how its raw value becomes physical.

    ``start_bit`` is cantools' ``start``: for ``'little_endian'`` the bit number of the
    least significant bit (byte * 8 + bit in byte); for ``'big_endian'`` the DBC's
    (sawtooth) number of the most significant bit.  ``spn`` is the J1939 Suspect
    Parameter Number (1..524287) where the DBC gives one (the signal attribute ``SPN``,
    as Vector's J1939 template and vendors' J1939 DBCs write it), else None: a canonical
    channel finds its signal by SPN first (:func:`gtrac_id.bus.channels.channels_of_message`).
    """

    name: str
    start_bit: int
    length: int
    byte_order: str = "little_endian"
    is_signed: bool = False
    scale: float = 1
    offset: float = 0
    minimum: float | None = None
    maximum: float | None = None
    unit: str = ""
    missing_rule: str = "j1939"
    choices: dict[int, str] = field(default_factory=dict)
    comment: str = ""
    is_float: bool = False
    spn: int | None = None

    def missing_range(self) -> tuple[int, int] | None:
        """The raw bit patterns (as unsigned integers) that decode to NaN, or None.

        The range is inclusive.  For signed fields it is given as the unsigned bit
        pattern of the two's complement value.
        """
        return missing_range(self.missing_rule, self.length, self.is_signed, self.is_float)

    def not_available_raw(self) -> int:
        """The raw bit pattern an encoder sends for 'not available'."""
        if self.is_signed and self.missing_rule in ("nmea2000", "j1939") and not self.is_float:
            return (1 << (self.length - 1)) - 1
        return (1 << self.length) - 1

    def bit_span(self) -> tuple[int, int]:
        """(first byte, last byte) the signal occupies, 0-based, inclusive."""
        if self.byte_order == "little_endian":
            return self.start_bit // 8, (self.start_bit + self.length - 1) // 8
        first = self.start_bit // 8
        pos = first * 8 + (7 - self.start_bit % 8)  # MSB index in the big-endian bit stream
        return first, (pos + self.length - 1) // 8


def missing_range(rule: str, length: int, is_signed: bool, is_float: bool = False) -> tuple[int, int] | None:
    """Inclusive range of raw bit patterns that a rule maps to NaN (see module doc)."""
    if rule == "none" or is_float or length < 2:
        return None
    if rule not in MISSING_RULES:
        raise ValueError(f"unknown missing rule {rule!r}")
    if is_signed:
        top = (1 << (length - 1)) - 1
        return top - 1, top
    full = (1 << length) - 1
    if rule == "j1939":
        if length >= 8:
            return 0xFE << (length - 8), full
        return full - 1, full
    # nmea2000
    if length >= 4:
        return full - 1, full
    return full, full


@dataclass(frozen=True)
class MessageLayout:
    """A message (parameter group) of the database.

    ``source_address`` and ``sender_function`` say who may send it, for messages whose
    meaning depends on the sender (the proprietary ones: other vehicles use the same
    numbers).  None and None: any address.  ``source_address`` alone (the DBC message
    attribute ``GtracSourceAddress``): only that address.  ``sender_function`` too
    (``GtracSenderFunction``, a J1939 NAME function of industry group 2): the address
    that the NAME of that function holds by the Address Claimed frames seen so far, and
    ``source_address`` while no such NAME has claimed and no other NAME holds it
    (:meth:`gtrac_id.can.nodes.NodeTable.function_address`).  The
    :class:`~gtrac_id.can.stream.LogDecoder` counts a frame from another sender as
    unknown.
    """

    name: str
    pgn: int
    length_bytes: int
    is_multipacket: bool = False
    senders: tuple[str, ...] = ()
    signals: tuple[SignalLayout, ...] = ()
    frame_id: int | None = None  # the DBC's 29-bit identifier, for encoders
    comment: str = ""
    source_address: int | None = None
    sender_function: int | None = None

    def signal(self, name: str) -> SignalLayout:
        for s in self.signals:
            if s.name == name:
                return s
        raise KeyError(f"{self.name} has no signal {name!r}")

    def signal_by_spn(self, spn: int) -> SignalLayout | None:
        """The (first) signal that carries SPN ``spn``, or None."""
        for s in self.signals:
            if s.spn == spn:
                return s
        return None


@dataclass
class Database:
    """Messages by PGN, plus the files they came from."""

    messages_by_pgn: dict[int, MessageLayout] = field(default_factory=dict)
    sources: tuple[str, ...] = ()

    def __contains__(self, pgn: int) -> bool:
        return pgn in self.messages_by_pgn

    def __getitem__(self, pgn: int) -> MessageLayout:
        return self.messages_by_pgn[pgn]

    def get(self, pgn: int) -> MessageLayout | None:
        return self.messages_by_pgn.get(pgn)

    def by_name(self, name: str) -> MessageLayout:
        for m in self.messages_by_pgn.values():
            if m.name == name:
                return m
        raise KeyError(name)

    @property
    def pgns(self) -> list[int]:
        return sorted(self.messages_by_pgn)

    # -- serialisation (the cache) -------------------------------------------------
    def to_json(self) -> str:
        msgs = []
        for m in self.messages_by_pgn.values():
            d = asdict(m)
            for s in d["signals"]:
                s["choices"] = [[int(k), v] for k, v in s["choices"].items()]
            msgs.append(d)
        return json.dumps({"schema": _CACHE_SCHEMA, "sources": list(self.sources), "messages": msgs},
                          separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> "Database":
        doc = json.loads(text)
        if doc.get("schema") != _CACHE_SCHEMA:
            raise ValueError("cache schema mismatch")
        out: dict[int, MessageLayout] = {}
        msg_fields = {f.name for f in fields(MessageLayout)}
        sig_fields = {f.name for f in fields(SignalLayout)}
        for d in doc["messages"]:
            if set(d) != msg_fields:  # every field, none defaulted: no stale entry loads
                raise ValueError("cache entry of another message layout")
            sigs = []
            for s in d["signals"]:
                if set(s) != sig_fields:
                    raise ValueError("cache entry of another signal layout")
                s = dict(s)
                s["choices"] = {int(k): v for k, v in s["choices"]}
                sigs.append(SignalLayout(**s))
            d = dict(d)
            d["signals"] = tuple(sigs)
            d["senders"] = tuple(d["senders"])
            m = MessageLayout(**d)
            out[m.pgn] = m
        return cls(out, tuple(doc.get("sources", ())))


def pgn_from_can_id(can_id: int) -> int:
    """The PGN of a 29-bit identifier: (id >> 8) & 0x3FFFF, PS cleared when PF < 240."""
    pgn = (int(can_id) >> 8) & 0x3FFFF
    if ((pgn >> 8) & 0xFF) < 240:
        pgn &= 0x3FF00
    return pgn


def project_dbc_path():
    """The project DBC: a Path where the package lies on disk, else an importlib.resources
    Traversable (a zipped install), or a Path in a source tree that is not installed."""
    import importlib.util  # deferred: only the DBC lookup needs it (decode start-up time)

    try:
        spec = importlib.util.find_spec("gtrac_id.dbc")
    except (ModuleNotFoundError, ValueError):
        spec = None
    # a package folder on disk (every pip install): no importlib.resources, whose imports
    # (tempfile, shutil, ...) cost a decode 4 ms
    for folder in (spec.submodule_search_locations or []) if spec is not None else []:
        candidate = Path(folder) / "gtrac_isobus.dbc"
        if candidate.is_file():
            return candidate
    if spec is not None:
        from importlib import resources  # deferred: only the DBC lookup needs it (decode start-up time)

        try:
            res = resources.files("gtrac_id.dbc") / "gtrac_isobus.dbc"
            if res.is_file():
                return res
        except (ModuleNotFoundError, TypeError):
            pass
    # a source checkout that is not installed: <repo>/dbc/gtrac_isobus.dbc
    return Path(__file__).resolve().parents[2] / "dbc" / "gtrac_isobus.dbc"


def cache_dir() -> Path:
    """Where the parsed-database cache lives (it may not exist yet)."""
    env = os.environ.get("GTRAC_ID_CACHE_DIR")
    if env:
        return Path(env)
    if sys.platform.startswith("win"):
        base = os.environ.get("LOCALAPPDATA")
        if base:
            return Path(base) / "gtrac-id"
        return Path.home() / "AppData" / "Local" / "gtrac-id"
    return Path.home() / ".cache" / "gtrac-id"


# -- parsing (the only place that imports cantools) ---------------------------------

def _attr_value(attr, definition=None):
    """An attribute's value as a string, resolving ENUM indices."""
    if attr is None:
        return None
    value = attr.value
    definition = definition or attr.definition
    choices = getattr(definition, "choices", None)
    if choices and isinstance(value, int) and not isinstance(value, bool):
        if 0 <= value < len(choices):
            return choices[value]
    return str(value).strip('"')


def _int_attr(attr, lo: int, hi: int, what: str, path) -> int | None:
    """An integer attribute's value in [lo, hi], None when the DBC does not set it."""
    if attr is None:
        return None
    value = attr.value
    if isinstance(value, str):
        try:
            value = int(value.strip().strip('"'), 0)
        except ValueError:
            raise DbcError(f"{what} {attr.value!r} is not an integer", path) from None
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise DbcError(f"{what} {value!r} is not an integer in {lo}..{hi}", path)
    return value


def _number(x):
    """Keep ints as ints (cantools' integer conversion depends on it)."""
    if x is None:
        return None
    if isinstance(x, bool):
        return int(x)
    if isinstance(x, int):
        return x
    return float(x)


def _cantools_database(path, text: str | None):
    """cantools' strict parse of the DBC at ``path`` (or of ``text``); DbcError if refused."""
    try:
        import cantools  # noqa: PLC0415 - deliberately lazy: costs ~0.25 s
    except ImportError as exc:  # pragma: no cover
        raise DbcError(f"cannot parse a DBC: cantools is not installed ({exc})", path) from exc
    try:
        if text is None:
            return cantools.database.load_file(str(path), database_format="dbc", strict=True)
        return cantools.database.load_string(text, database_format="dbc", strict=True)
    except FileNotFoundError as exc:
        raise DbcError("no such file", path) from exc
    except IsADirectoryError as exc:
        raise DbcError("is a directory, not a DBC file", path) from exc
    except Exception as exc:  # cantools raises many kinds; all mean "not a usable DBC"
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise DbcError(f"not a valid DBC: {reason}", path) from exc


def _signal_layout(m, s, mrule: str, path) -> SignalLayout:
    """The layout of cantools signal ``s`` of message ``m`` (``mrule``: the message's missing rule)."""
    sattrs = s.dbc.attributes if s.dbc is not None else {}
    rule = _attr_value(sattrs.get("GtracMissingRule")) or mrule
    if rule not in MISSING_RULES:
        raise DbcError(f"signal {m.name}.{s.name}: unknown GtracMissingRule {rule!r}", path)
    if s.length > 64:
        raise DbcError(f"signal {m.name}.{s.name}: longer than 64 bits", path)
    choices = {}
    if s.choices:
        choices = {int(k): str(v) for k, v in s.choices.items()}
    comment = s.comment if isinstance(s.comment, str) else ""
    spn = _int_attr(sattrs.get("SPN"), 0, 524287, f"signal {m.name}.{s.name}: SPN", path)
    return SignalLayout(
        name=s.name,
        start_bit=int(s.start),
        length=int(s.length),
        byte_order=s.byte_order,
        is_signed=bool(s.is_signed),
        scale=_number(s.scale),
        offset=_number(s.offset),
        minimum=_number(s.minimum),
        maximum=_number(s.maximum),
        unit=s.unit or "",
        missing_rule=rule,
        choices=choices,
        comment=comment or "",
        is_float=bool(s.is_float),
        spn=spn or None,  # 0: the usual BA_DEF_DEF_, "no SPN"
    )


def _message_layout(m, msg_rule_default: str, path) -> MessageLayout:
    """The layout of cantools message ``m`` (an extended frame) and its signals."""
    mattrs = m.dbc.attributes if m.dbc is not None else {}
    mrule = _attr_value(mattrs.get("GtracMsgMissingRule")) or msg_rule_default
    if mrule not in MISSING_RULES:
        raise DbcError(f"message {m.name}: unknown GtracMsgMissingRule {mrule!r}", path)
    sigs = [_signal_layout(m, s, mrule, path) for s in m.signals]
    source = _int_attr(mattrs.get("GtracSourceAddress"), 0, 255, f"message {m.name}: GtracSourceAddress", path)
    function = _int_attr(mattrs.get("GtracSenderFunction"), 0, 255, f"message {m.name}: GtracSenderFunction",
                         path)
    source = None if source in (None, 254, 255) else source  # 255 (global), 254 (null): any sender
    function = None if function == 255 else function  # 255: not available
    if function is not None and source is None:
        raise DbcError(f"message {m.name}: GtracSenderFunction needs GtracSourceAddress (the address "
                       "before a claim)", path)
    return MessageLayout(
        name=m.name,
        pgn=pgn_from_can_id(m.frame_id),
        length_bytes=int(m.length),
        is_multipacket=int(m.length) > 8,
        senders=tuple(m.senders or ()),
        signals=tuple(sigs),
        frame_id=int(m.frame_id),
        comment=m.comment if isinstance(m.comment, str) else "",
        source_address=source,
        sender_function=function,
    )


def parse_dbc(path: str | os.PathLike, text: str | None = None) -> dict[int, MessageLayout]:
    """Parse one DBC with cantools (strict) into layouts keyed by PGN.

    Raises :class:`DbcError` with a one-line reason if cantools refuses the file.
    """
    db = _cantools_database(path, text)
    defs = db.dbc.attribute_definitions if db.dbc is not None else {}
    d = defs.get("GtracMsgMissingRule")
    default = None if d is None or d.default_value is None else str(d.default_value).strip('"')
    msg_rule_default = default or "j1939"
    out: dict[int, MessageLayout] = {}
    for m in db.messages:
        if not m.is_extended_frame:
            continue  # 11-bit messages have no PGN
        layout = _message_layout(m, msg_rule_default, path)
        out[layout.pgn] = layout  # a later message of the same PGN wins, as across files
    return out


# -- loading with the cache ---------------------------------------------------------

def read_dbc_bytes(path) -> bytes:
    """A DBC file's bytes (DbcError naming the file when it cannot be read)."""
    try:
        return path.read_bytes()
    except FileNotFoundError as exc:
        raise DbcError("no such file", path) from exc
    except IsADirectoryError as exc:
        raise DbcError("is a directory, not a DBC file", path) from exc
    except OSError as exc:
        raise DbcError(f"cannot read: {exc.strerror or exc}", path) from exc


def load_database(extra_dbc_paths: Iterable[str | os.PathLike] = (), *, use_cache: bool = True) -> Database:
    """Load the project DBC plus users' DBCs (later files add or override by PGN).

    The parsed result is cached (see the module doc); a cache hit does not import
    cantools.
    """
    project = project_dbc_path()
    files: list[tuple[str, bytes]] = [(str(project), read_dbc_bytes(project))]
    for p in extra_dbc_paths:
        p = Path(p)
        files.append((str(p), read_dbc_bytes(p)))

    h = blake2b(digest_size=16)
    h.update(f"gtrac-id {__version__} schema {_CACHE_SCHEMA}\0".encode())
    for _, data in files:
        h.update(blake2b(data, digest_size=32).digest())
    key = h.hexdigest()
    cache_file = cache_dir() / f"dbc-{key}.json"

    if use_cache:
        try:
            return Database.from_json(cache_file.read_text(encoding="utf-8"))
        except (OSError, ValueError, KeyError, TypeError):
            pass

    merged: dict[int, MessageLayout] = {}
    for name, data in files:
        text = _decode_text(data)
        merged.update(parse_dbc(name, text=text))
    db = Database(merged, tuple(n for n, _ in files))

    if use_cache:
        try:
            replace_atomically(cache_file, db.to_json())
        except OSError:
            pass
    return db


def _decode_text(data: bytes) -> str:
    """DBC files are cp1252 by convention (cantools' default); accept UTF-8 too."""
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("cp1252", errors="replace")
