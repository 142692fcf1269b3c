"""Feetech STS/SMS backend over `scservo_sdk` (the PyPI feetech-servo-sdk): the
only module that speaks that SDK's API.

The SDK keeps the byte order of every two-byte value in a module global,
``scservo_def.SCS_END``, set by ``PacketHandler(protocol_end)``: whoever builds
a handler last decides how *every* handler in the process packs and parses
words (0: STS/SMS, little-endian; 1: SCS, big-endian), so one SCS bus in the
process silently turns STS positions into nonsense (strands-labs/robots PR
#3074 tabulates it; huggingface/lerobot keys it per model as MODEL_PROTOCOL).
So no value here goes through ``SCS_LOBYTE``/``SCS_MAKEWORD`` or the SDK's
word readers and writers (nor its ``ping``, which decodes the model number
with them): registers move as raw bytes, packed and parsed by
`ControlTable`, whatever ``SCS_END`` holds.

The STS table's hardware error byte (Status, 65) is inside the feedback block
and in every status packet's error byte. The STS has no indirect addressing, so
the block that also holds Torque Enable (40) is 40..65, 26 bytes a servo. EEPROM writes need Lock (55) at 0.
The protocol has no REBOOT (its instructions: PING, READ, WRITE, REG_WRITE,
ACTION, RESET, which restores factory EEPROM, SYNC_READ, SYNC_WRITE), so
`reboot` says so rather than send anything.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import scservo_sdk as sdk

from driver.bus.base import ServoBus
from driver.bus.sdkport import PacketHandlerIO, Protocol1Status, open_port
from driver.bus.transport import RecordedRequests
from driver.errors import BusError
from driver.protocols.feetech_sts.table import FEETECH_STS


class FeetechBus(PacketHandlerIO, Protocol1Status, ServoBus):
    protocol = "feetech-sts"
    table = FEETECH_STS
    COMM_SUCCESS = sdk.COMM_SUCCESS
    COMM_RX_TIMEOUT = sdk.COMM_RX_TIMEOUT
    COMM_RX_CORRUPT = sdk.COMM_RX_CORRUPT
    EEPROM_GUARD = "lock"  # EEPROM writes are not kept while Lock is 1
    EEPROM_RELOCK = True  # the vendor's procedure: Lock 0, write, Lock 1
    STATUS_HEAD = b"\xff\xff"
    STATUS_BYTES = 6  # header 2, id, length, error, checksum

    def _open_port(self, latency_ms: float, slack_ms: float) -> None:
        self._link.port = open_port(sdk.PortHandler, self.port, self.spec.baudrate, latency_ms,
                               slack_ms, self.name)
        # The argument sets SCS_END for the whole process (see above); 0 is the
        # STS/SMS order, and nothing below depends on it anyway.
        self._ph = sdk.PacketHandler(0)
        # Sync read requests built once (`transport.RecordedRequests`).
        self._requests = RecordedRequests((sdk.COMM_SUCCESS, sdk.COMM_PORT_BUSY,
                                           sdk.COMM_TX_FAIL))
        goal = self.table["goal_position"]
        self._goal_writer = sdk.GroupSyncWrite(self._port, self._ph, goal.address, goal.size)

    def _ping(self, servo_id: int):
        reg = self.table["model_number"]
        data, comm, error = self._link.read(servo_id, reg.address, reg.size)
        return (self.table.decode("model_number", data) if data else 0), comm, error

    def _sync_read_tx(self, start: int | Mapping[int, int], size: int, ids: Sequence[int]) -> int:
        if not isinstance(start, int):  # by id: one direct block, the same on every STS
            start = start[ids[0]]
        ids = tuple(ids)
        return self._requests.send(self._port, (start, size, ids), lambda p:
                                   self._ph.syncReadTx(p, start, size, list(ids), len(ids)))

    def _sync_read_bytes(self, size: int, n_servos: int) -> int:
        return 8 + n_servos + n_servos * (6 + size)  # request 8 + N, replies N(6 + L)

    def _send_reboot(self, servo_id: int) -> int:
        raise BusError(
            "Feetech STS servos have no REBOOT instruction (RESET would wipe its calibration); "
            "remove the cause and cycle the servo's power to clear the error", bus=self.name,
            servo_id=servo_id)

    def _alert(self, error: int) -> bool:
        return bool(error)

    def _packet_error(self, error: int) -> str:
        return ""  # the error byte carries only hardware status bits, read as feedback

    def _request_corrupted(self, error: int) -> bool:
        return False  # a Feetech servo ignores a damaged request: the read times out

    def _describe(self, comm: int) -> str:
        return self._ph.getTxRxResult(comm)
