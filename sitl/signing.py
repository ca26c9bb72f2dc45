"""MAVLink 2 signing of the simulated vehicles (a part of :class:`sitl.server.SitlServer`):
one :class:`~logs.mavframe.Signer` per vehicle (None: signing off), shared by the
vehicle's links and its radio broadcasts, so one stream of timestamps per vehicle."""
from __future__ import annotations

from dataclasses import dataclass

from logs.identity import sysid_of
from logs.mavframe import FrameTx, Signer

RADIO_LINK_ID = 2               # signing link id of the server's own radio broadcasts


@dataclass(slots=True)
class Signing:
    """Per vehicle: the signer that checks its input and signs its output."""

    signers: list[Signer | None]

    @classmethod
    def for_fleet(cls, n: int, key: bytes | None) -> Signing:
        return cls([Signer(key) if key else None for _ in range(n)])

    def frame_tx(self, i: int, link_id: int) -> FrameTx:
        """The packer of vehicle ``i``'s frames on link ``link_id`` (its sysid, compid 1)."""
        return FrameTx(sysid_of(i), 1, self.signers[i], link_id)
