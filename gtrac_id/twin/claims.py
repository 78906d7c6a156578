"""Address claiming for the nodes a process plays on the bus (J1939-81 / ISO 11783-5).

:class:`AddressClaimer` is clock-free: it is told the time and the frames it hears, and
returns the frames to send.  It claims every node's preferred address at start, answers
a Request for Address Claimed (PGN 59904 asking for 60928, to the global address or to
one of its nodes), and settles claim contests by NAME priority (the lower 64-bit NAME
value wins):

- a claim for one of our addresses by a higher NAME: we win and claim it again at once
  (the defence);
- a claim by a lower NAME: we lose the address.  Our NAMEs are arbitrary-address
  capable, so the node claims a free address in the self-configurable range 128..247
  (from 247 down, skipping 0x80, the automation computer's preferred address, and
  every address a claim on the bus has taken); with none free it sends Cannot Claim
  (source 254) and falls silent;
- a claim with our own NAME (a copy of this node elsewhere on the bus) is no contest
  and is not answered.

A node may send other messages (:meth:`AddressClaimer.may_send`) immediately after
claiming an address in 0..127 or 248..253, and 250 ms after claiming one in 128..247, as
J1939-81 requires, so that a contest can be heard first.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

from gtrac_id.can import j1939
from gtrac_id.can.nodes import NodeTable

__all__ = ["CLAIM_HOLD_S", "DYNAMIC_ADDRESSES", "Frame", "ClaimedNode", "AddressClaimer", "request_frame", "claim_frame"]

#: Wait between claiming a self-configurable address (128..247) and sending on it, s.
CLAIM_HOLD_S = 0.25
#: The self-configurable range, searched from the top (0x80 is the automation computer's).
DYNAMIC_ADDRESSES: tuple[int, ...] = tuple(a for a in range(247, 127, -1) if a != 0x80)

_ACK_PGN = 59392  # 0xE800 Acknowledgment
_NACK = 1


@dataclass(frozen=True)
class Frame:
    """One 29-bit CAN frame to send: ``time_s`` (the caller's clock), identifier, data."""

    time_s: float
    can_id: int
    data: bytes


def claim_frame(time_s: float, address: int, name: int) -> Frame:
    """Address Claimed (or, from 254, Cannot Claim) of ``name``, to global, priority 6."""
    can_id = j1939.make_id(j1939.PGN_ADDRESS_CLAIMED, address, 6, j1939.ADDRESS_GLOBAL)
    return Frame(time_s, int(can_id), int(name).to_bytes(8, "little"))


def request_frame(time_s: float, source: int, pgn: int, destination: int = j1939.ADDRESS_GLOBAL) -> Frame:
    """A Request (PGN 59904) for ``pgn`` from ``source`` to ``destination``, priority 6."""
    can_id = j1939.make_id(j1939.PGN_REQUEST, source, 6, destination)
    return Frame(time_s, int(can_id), int(pgn).to_bytes(3, "little"))


@dataclass
class ClaimedNode:
    """One node: its NAME, preferred address, the address it holds (None: none)."""

    key: str
    name: int
    preferred: int
    address: int | None = None
    claimed_at_s: float = float("-inf")
    cannot_claim: bool = False
    history: list = field(default_factory=list)  # (time_s, event, address)

    @property
    def arbitrary_address_capable(self) -> bool:
        return bool(self.name >> 63 & 1)


class AddressClaimer:
    """The address claims of a set of nodes; see the module docstring.

    Parameters
    ----------
    nodes : mapping of str to (int, int)
        Node key (e.g. ``'engine'``) -> (preferred address, 64-bit NAME).
    spacing_s : float
        Time between the claims of several nodes sent together, s.
    """

    def __init__(self, nodes: Mapping[str, tuple[int, int]], spacing_s: float = 0.001) -> None:
        self.nodes: dict[str, ClaimedNode] = {
            key: ClaimedNode(key, int(name), int(addr)) for key, (addr, name) in nodes.items()
        }
        names = [n.name for n in self.nodes.values()]
        if len(set(names)) != len(names):
            raise ValueError("every node needs its own NAME")
        self.spacing_s = float(spacing_s)
        #: Every claim heard from other nodes (a passive J1939-81 monitor).
        self.others = NodeTable()
        self.contests: list[dict] = []

    # ------------------------------------------------------------------ queries

    def address(self, key: str) -> int | None:
        """The address node ``key`` holds now, or None."""
        return self.nodes[key].address

    def may_send(self, key: str, time_s: float) -> bool:
        """Whether node ``key`` holds an address and may send on it at ``time_s``."""
        node = self.nodes[key]
        if node.address is None:
            return False
        if 128 <= node.address <= 247:
            return time_s >= node.claimed_at_s + CLAIM_HOLD_S - 1e-9
        return True

    def ours(self, address: int) -> ClaimedNode | None:
        """The node of ours holding ``address``, or None."""
        for node in self.nodes.values():
            if node.address == address:
                return node
        return None

    # ------------------------------------------------------------------ events

    def _claim(self, node: ClaimedNode, time_s: float, address: int) -> Frame:
        node.address = address
        node.claimed_at_s = time_s
        node.cannot_claim = False
        node.history.append((time_s, "claim", address))
        return claim_frame(time_s, address, node.name)

    def start(self, time_s: float) -> list[Frame]:
        """Claim every node's preferred address (nodes in address order, ``spacing_s`` apart)."""
        order = sorted(self.nodes.values(), key=lambda n: n.preferred)
        return [self._claim(n, time_s + i * self.spacing_s, n.preferred) for i, n in enumerate(order)]

    def _free_address(self) -> int | None:
        for a in DYNAMIC_ADDRESSES:
            if self.others.owner(a) is None and self.ours(a) is None:
                return a
        return None

    def on_claim(self, time_s: float, source: int, name: int) -> list[Frame]:
        """A claim heard from another node (Address Claimed from ``source`` with ``name``)."""
        self.others.update([time_s], [source], [list(int(name).to_bytes(8, "little"))])
        node = self.ours(source)
        if node is None or source in (j1939.ADDRESS_NULL, j1939.ADDRESS_GLOBAL):
            return []
        if name == node.name:
            return []  # our own NAME: a copy of this node, not a contest
        contest = {"time_s": time_s, "address": source, "node": node.key, "ours": f"{node.name:016X}",
                   "theirs": f"{int(name):016X}"}
        self.contests.append(contest)
        if node.name < name:
            contest["winner"] = "ours"
            node.history.append((time_s, "defend", source))
            return [claim_frame(time_s, source, node.name)]
        contest["winner"] = "theirs"
        node.history.append((time_s, "lost", source))
        node.address = None
        new = self._free_address() if node.arbitrary_address_capable else None
        if new is None:
            node.cannot_claim = True
            node.history.append((time_s, "cannot claim", j1939.ADDRESS_NULL))
            return [claim_frame(time_s, j1939.ADDRESS_NULL, node.name)]
        contest["moved_to"] = new
        return [self._claim(node, time_s, new)]

    def on_request(self, time_s: float, source: int, destination: int, pgn: int) -> list[Frame]:
        """A Request for ``pgn`` from ``source`` to ``destination``.

        Address Claimed is answered by the node asked (every node for a global
        request; a node without an address answers Cannot Claim).  A request to one
        of our addresses for any other PGN gets a NACK (J1939-21: not sent on
        request); a global request for another PGN gets no answer.
        """
        if destination == j1939.ADDRESS_GLOBAL:
            asked = sorted(self.nodes.values(), key=lambda n: n.preferred)
        else:
            node = self.ours(destination)
            asked = [] if node is None else [node]
        if not asked:
            return []
        if pgn == j1939.PGN_ADDRESS_CLAIMED:
            out = []
            for i, node in enumerate(asked):
                addr = j1939.ADDRESS_NULL if node.address is None else node.address
                out.append(claim_frame(time_s + i * self.spacing_s, addr, node.name))
            return out
        if destination == j1939.ADDRESS_GLOBAL:
            return []
        node = asked[0]
        data = bytes([_NACK, 0xFF, 0xFF, 0xFF, source & 0xFF]) + int(pgn).to_bytes(3, "little")
        can_id = j1939.make_id(_ACK_PGN, node.address, 6, j1939.ADDRESS_GLOBAL)
        return [Frame(time_s, int(can_id), data)]

    def handle(self, time_s: float, can_id: int, data: bytes) -> list[Frame]:
        """Feed one received 29-bit frame; claims and requests are acted on, others ignored."""
        _prio, pgn, dest, source = j1939.split_id(int(can_id))
        if pgn == j1939.PGN_ADDRESS_CLAIMED and len(data) >= 8:
            return self.on_claim(time_s, source, int.from_bytes(bytes(data[:8]), "little"))
        if pgn == j1939.PGN_REQUEST and len(data) >= 3:
            return self.on_request(time_s, source, dest, int.from_bytes(bytes(data[:3]), "little"))
        return []
