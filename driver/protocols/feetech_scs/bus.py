"""Feetech SCS backend (SCS0009, SCS15) over `scservo_sdk`.

The SCS speaks the STS's packets (`driver.protocols.feetech_sts.bus`) with every word high
byte first. The SDK would have that said by ``PacketHandler(1)``, which sets the
module-global ``SCS_END`` for every handler in the process, STS ones included (that
module's docstring). Nothing here lets the SDK pack or parse a word: `FEETECH_SCS` (its
unit's table) packs big-endian itself. So the handler is built with 0 like the STS's and
never flips the global under another bus. (The PyPI feetech-servo-sdk has no ``scscl``
class; its PacketHandler is all.)

Whether the firmware answers SYNC_READ differs between SCS firmwares (Feetech's SCSCL
library offers none): after connect one SYNC_READ is tried, and used if every servo
answers it; else feedback is one READ per servo in turn (`driver.bus.inturn`). Torque
Enable 128 (midpoint calibration on the STS) is never written; there is no REBOOT.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

from driver.bus.inturn import InTurnReads
from driver.bus.sdkport import drain
from driver.errors import BusError
from driver.protocols.feetech_scs.table import FEETECH_SCS
from driver.protocols.feetech_sts.bus import FeetechBus

log = logging.getLogger(__name__)


class FeetechScsBus(InTurnReads, FeetechBus):
    protocol = "feetech-scs"
    table = FEETECH_SCS

    def _after_connect(self) -> None:
        start, size = self._fb_at, self._fb_layout.size
        self.group_read = True  # for one probe
        try:
            sent = self._link.guard(self._sync_read_tx, start, size, self.ids)
            got, timeouts, _ = self._link.guard(self._sync_read_rx, start, size, self.ids, sent)
        finally:
            self.group_read = False
        if len(got) == len(self.ids):
            self.group_read = True
        else:
            if timeouts:  # a late reply to the probe must not answer what follows
                self._link.guard(drain, self._port, self._link.quiet_s)
            log.info("bus %r: the SCS servos do not answer SYNC_READ; reading them in turn",
                     self.name)

    def _group_read_tx(self, start, size: int, ids: Sequence[int]) -> int:
        return FeetechBus._sync_read_tx(self, start, size, ids)

    def _group_read_bytes(self, size: int, n_servos: int) -> int:
        return FeetechBus._sync_read_bytes(self, size, n_servos)

    def _send_reboot(self, servo_id: int) -> int:
        raise BusError(
            "Feetech SCS servos have no REBOOT instruction; remove the cause and cycle the "
            "servo's power to clear the error", bus=self.name, servo_id=servo_id)

