"""The node table: who claimed which source address (Address Claimed, PGN 60928).

Every Address Claimed frame carries the 64-bit NAME of its sender in 8 bytes (LSB
first).  The table keeps, per (address, NAME), the NAME fields, when it was first and
last claimed, how many claims were seen, and the claim contests (J1939-81 / ISO 11783-5
address claim procedure), as a passive monitor sees them:

- a claim for an address nobody holds gives the address to its NAME;
- a NAME that claims a new address gives up the one it held;
- two NAMEs claiming one address: the lower NAME value wins.  A lower challenger takes
  the address at once; a higher challenger loses, unless the holder does not defend
  (no claim from the holder within ``contest_window_s``, 250 ms as in J1939-81, after the
  challenge) and the challenger claims again after that window: then the holder has
  left and the challenger takes over (``"undefended"``);
- a claim from source 254 (the null address) is 'cannot claim': the NAME holds no address.

Logs may start after the claims; nothing else in gtrac-id depends on this table.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gtrac_id.can import j1939
from gtrac_id.can.frames import FLAG_ERROR, FLAG_EXTENDED, FLAG_FD, FLAG_REMOTE, FrameChunk

__all__ = ["NodeTable", "CONTEST_WINDOW_S"]

CONTEST_WINDOW_S = 0.25


@dataclass
class _Entry:
    address: int
    name: int
    first_seen_s: float
    last_seen_s: float
    claims: int = 0
    contests: list = field(default_factory=list)


class NodeTable:
    """Address claims of a log, fed chunk by chunk.

    Parameters
    ----------
    contest_window_s : float
        Time a holder has to defend its address against a higher NAME.
    """

    def __init__(self, contest_window_s: float = CONTEST_WINDOW_S) -> None:
        self.contest_window_s = float(contest_window_s)
        self._entries: dict[tuple[int, int], _Entry] = {}
        self._owner: dict[int, int] = {}  # address -> NAME value
        self._held_by: dict[int, int] = {}  # NAME value -> address
        self._pending: dict[int, tuple[int, float, dict]] = {}  # address -> (challenger, t, contest)

    # ------------------------------------------------------------ feeding

    def update(self, timestamp_s, source, data_rows, length=None) -> None:
        """Take Address Claimed frames.

        Parameters
        ----------
        timestamp_s : array_like of float, shape (n,)
        source : array_like of int, shape (n,)
            Source address of each frame (254 = cannot claim).
        data_rows : array_like of uint8, shape (n, >=8)
            The frames' data bytes.
        length : array_like of int, shape (n,), optional
            Data length of each frame; rows shorter than 8 bytes are skipped.
        """
        t = np.atleast_1d(np.asarray(timestamp_s, dtype=np.float64))
        sa = np.atleast_1d(np.asarray(source)).astype(np.int64)
        data = np.asarray(data_rows, dtype=np.uint8)
        if data.ndim == 1:
            data = data[None, :]
        if t.size == 0:
            return
        if data.shape[1] < 8:
            return
        if length is not None:
            ok = np.atleast_1d(np.asarray(length)) >= 8
            t, sa, data = t[ok], sa[ok], data[ok]
        names = j1939.name_values(data).tolist()
        for ti, a, nm in zip(t.tolist(), sa.tolist(), names):
            self._claim(ti, int(a), int(nm))

    def update_chunk(self, chunk: FrameChunk, pgn=None, source=None) -> int:
        """Take the Address Claimed frames (8 bytes, 29-bit) of a chunk; return how many."""
        if pgn is None or source is None:
            _p, pgn, _d, source = j1939.split_id(chunk.can_id)
        ok = (chunk.flags & np.uint8(FLAG_EXTENDED | FLAG_REMOTE | FLAG_ERROR | FLAG_FD)) == FLAG_EXTENDED
        sel = ok & (pgn == j1939.PGN_ADDRESS_CLAIMED) & (chunk.dlc >= 8)
        idx = np.flatnonzero(sel)
        if idx.size:
            self.update(chunk.timestamp_s[idx], np.asarray(source)[idx], chunk.data[idx, :8])
        return int(idx.size)

    def _entry(self, t: float, address: int, name: int) -> _Entry:
        e = self._entries.get((address, name))
        if e is None:
            e = _Entry(address, name, t, t)
            self._entries[(address, name)] = e
        e.first_seen_s = min(e.first_seen_s, t)
        e.last_seen_s = max(e.last_seen_s, t)
        e.claims += 1
        return e

    def _release(self, name: int) -> None:
        a = self._held_by.pop(name, None)
        if a is not None and self._owner.get(a) == name:
            del self._owner[a]

    def _contest(self, t: float, address: int, holder: int, challenger: int, winner: int, how: str) -> dict:
        c = {
            "time_s": t,
            "address": address,
            "holder": f"{holder:016X}",
            "challenger": f"{challenger:016X}",
            "winner": f"{winner:016X}",
            "how": how,
        }
        for nm in (holder, challenger):
            e = self._entries.get((address, nm))
            if e is not None:
                e.contests.append(c)
        return c

    def _take(self, address: int, name: int) -> None:
        old = self._owner.get(address)
        if old is not None:
            self._held_by.pop(old, None)
        self._release(name)
        self._owner[address] = name
        self._held_by[name] = address

    def _claim(self, t: float, address: int, name: int) -> None:
        self._entry(t, address, name)
        if address == j1939.ADDRESS_NULL:  # cannot claim
            self._release(name)
            for a, (ch, _tc, _c) in list(self._pending.items()):
                if ch == name:
                    del self._pending[a]
            return
        if address == j1939.ADDRESS_GLOBAL:
            return  # not a valid source address; recorded, never held
        holder = self._owner.get(address)
        pending = self._pending.get(address)
        if holder is None:
            self._pending.pop(address, None)
            self._take(address, name)
            return
        if holder == name:
            if pending is not None and t - pending[1] <= self.contest_window_s:
                del self._pending[address]  # defended
            elif pending is not None:
                # The holder claimed again, but late: the contest stays decided for it.
                del self._pending[address]
            if self._held_by.get(name) != address:
                self._take(address, name)
            return
        # Two NAMEs, one address.
        if name < holder:
            self._pending.pop(address, None)
            self._contest(t, address, holder, name, name, "lower NAME")
            self._take(address, name)
        elif pending is not None and pending[0] == name and t - pending[1] > self.contest_window_s:
            del self._pending[address]
            pending[2]["winner"] = f"{name:016X}"
            pending[2]["how"] = "undefended"
            self._take(address, name)
        elif pending is None or pending[0] != name:
            c = self._contest(t, address, holder, name, holder, "lower NAME")
            self._pending[address] = (name, t, c)

    # ------------------------------------------------------------ queries

    def owner(self, address: int) -> int | None:
        """NAME value holding ``address`` now, or None."""
        return self._owner.get(int(address))

    def address_of(self, name: int) -> int | None:
        """Address held by the NAME value ``name`` now, or None."""
        return self._held_by.get(int(name))

    def function_address(self, function: int, default: int, industry_group: int = 2) -> int | None:
        """The address that the NAME of a J1939 function holds now, by the claims seen.

        The rule by which the tractor takes the automation computer's commands
        (docs/twin.md; :class:`gtrac_id.twin.commands.CommandGate` applies the same):
        the address held by the lowest NAME value of that function and industry group
        (J1939 priority, when there are several); while no such NAME has claimed,
        ``default`` unless another NAME holds it; None when such a NAME has claimed but
        holds no address now (it lost it, or claimed 'cannot claim').

        Parameters
        ----------
        function : int
            NAME function, 0..255 (130: the automation computer).
        default : int
            Its preferred address, taken while it has not claimed (a log may start after
            the claims), 0..253.
        industry_group : int
            NAME industry group (2: agriculture).

        Returns
        -------
        int or None
        """
        best: tuple[int, int] | None = None
        seen = False
        for (address, name) in self._entries:
            if (name >> 40) & 0xFF != function or (name >> 60) & 0x7 != industry_group:
                continue
            seen = True
            if address != j1939.ADDRESS_NULL and self._owner.get(address) == name:
                if best is None or name < best[0]:
                    best = (name, address)
        if best is not None:
            return best[1]
        if seen or self._owner.get(int(default)) is not None:
            return None
        return int(default)

    def find(self, **fields) -> list[int]:
        """Addresses whose current NAME has all the given field values (e.g. function=130)."""
        out = []
        for a, nm in sorted(self._owner.items()):
            d = j1939.Name.from_value(nm).to_dict()
            if all(d[k] == v for k, v in fields.items()):
                out.append(a)
        return out

    def __len__(self) -> int:
        return len(self._entries)

    def to_records(self) -> list[dict]:
        """One JSON-ready dict per (address, NAME) seen, sorted by address and first claim.

        Keys: address, name (16 hex digits of the NAME value, most significant first),
        the ten NAME fields, first_seen_s, last_seen_s, claims (frames), holds (whether
        this NAME holds the address at the end), cannot_claim (claimed from 254),
        contests (list of {time_s, address, holder, challenger, winner, how}).
        """
        out = []
        for e in sorted(self._entries.values(), key=lambda e: (e.address, e.first_seen_s, e.name)):
            rec = {"address": e.address, "name": f"{e.name:016X}"}
            rec.update(j1939.Name.from_value(e.name).to_dict())
            rec.update(
                first_seen_s=float(e.first_seen_s),
                last_seen_s=float(e.last_seen_s),
                claims=e.claims,
                holds=self._owner.get(e.address) == e.name,
                cannot_claim=e.address == j1939.ADDRESS_NULL,
                contests=[dict(c) for c in e.contests],
            )
            out.append(rec)
        return out
