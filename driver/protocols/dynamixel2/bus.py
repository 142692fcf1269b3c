"""Dynamixel Protocol 2.0 backend over ROBOTIS' `dynamixel_sdk`: the only module
that speaks that SDK's API.

Goal positions go out through our own `SyncWriteBuilder` (see packet.py for
why) written to the SDK's PortHandler. Feedback uses Fast Sync Read
(instruction 0x8A, one combined status packet) when every model on the bus
supports it and a probe at connect succeeds, else the plain SYNC_READ.

What a feedback read needs (Torque Enable 64, Hardware Error Status 70, Present
Load 126, Present Position 132, Present Temperature 146) spans 83 bytes; at
connect each servo's Indirect Address 1..9 (168) is pointed at those 9 bytes, so
a read takes 9 bytes a servo from Indirect Data 1. That is in RAM: a reboot or a
brown-out points it back at itself, and the block then reads all zero (which
`_reset_data` reports; 0 °C is no running servo's temperature). Indirect Data 1 is
at 224 on the X430 models and on an XL330 after firmware v52, but at 208 on an
XL330 up to v52 (`ServoModel.indirect_data`), so the address is found per
servo by reading it back, the current layout first, and a bus whose servos differ
is read by one (Fast) Bulk Read, each servo at its own address: its request costs
10 + 5N bytes against the sync read's 14 + N. A servo that takes no mapping leaves the
bus on the direct 83-byte block, with a warning.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import dynamixel_sdk as sdk

from driver.bus.base import ServoBus
from driver.bus.sdkport import PacketHandlerIO, open_port, read_packet
from driver.bus.transport import RecordedRequests
from driver.errors import BusError, PortError
from driver.protocols.dynamixel2.packet import SyncWriteBuilder, crc16, warm
from driver.protocols.dynamixel2.table import DYNAMIXEL_X

log = logging.getLogger(__name__)

ALERT = 0x80
FAST_STATUS_HEAD = b"\xff\xff\xfd\x00\xfe"  # header, reserved, broadcast id
INST_STATUS = 0x55
CRC_ERROR = 3  # the status packet's error number: the request arrived with a bad CRC
_PACKET_ERRORS = {
    1: "the servo failed to process the instruction",
    2: "undefined or malformed instruction",
    3: "CRC mismatch",
    4: "value out of range",
    5: "wrong data length",
    6: "value beyond a limit",
    7: "access denied (read-only, or EEPROM while torque is on)",
}


class DynamixelBus(PacketHandlerIO, ServoBus):
    protocol = "dynamixel2"
    table = DYNAMIXEL_X
    COMM_SUCCESS = sdk.COMM_SUCCESS
    COMM_RX_TIMEOUT = sdk.COMM_RX_TIMEOUT
    COMM_RX_CORRUPT = sdk.COMM_RX_CORRUPT
    # X series refuse EEPROM writes while torque is on: `configure` turns it off first,
    # and connect leaves the EEPROM of a servo found with torque on as it is.
    EEPROM_GUARD = "torque_enable"
    EEPROM_TORQUE_OFF = True
    STATUS_HEAD = b"\xff\xff\xfd\x00"
    STATUS_BYTES = 11  # header 4, id, length 2, instruction, error, CRC 2

    fast_sync_read = False  # decided at connect

    def _open_port(self, latency_ms: float, slack_ms: float) -> None:
        self._link.port = open_port(sdk.PortHandler, self.port, self.spec.baudrate, latency_ms,
                               slack_ms, self.name)
        self._ph = sdk.PacketHandler(2.0)
        self._requests = RecordedRequests((sdk.COMM_SUCCESS, sdk.COMM_PORT_BUSY,
                                           sdk.COMM_TX_FAIL))
        goal = self.table["goal_position"]
        self._goal_register = (goal.address, goal.size)
        self._builders: dict[tuple[int, ...], SyncWriteBuilder] = {}
        warm()  # the goal packet's compiled code, before any servo is touched
        # {ids: (a read's addresses by id, `_one_start` of them)}
        self._starts: dict[tuple[int, ...], tuple[dict[int, int], int | tuple[int, ...]]] = {}

    _indirect = False  # feedback through Indirect Data; decided at connect
    _bulk = False  # the servos' Indirect Data differ in address: one bulk read

    def _after_connect(self) -> None:
        self._map_feedback()
        if not all(self._models[i].fast_sync_read for i in self.ids):
            return
        at, size = self._fb_at, self._fb_layout.size
        sent = self._link.guard(self._sync_read_tx, at, size, self.ids, True)
        got, _, _ = self._link.guard(self._fast_sync_read_rx, at, size, self.ids, sent)
        self.fast_sync_read = len(got) == len(self.ids)
        if not self.fast_sync_read:
            log.info("bus %r: no Fast Sync Read (firmware before v45?); using Sync Read", self.name)

    def _map_feedback(self) -> None:
        """Point every servo's Indirect Address 1.. at the feedback registers (see the
        module docstring); any servo that will not take it leaves the direct block."""
        at = {}
        for servo_id in self.ids:
            address = self._map_indirect(servo_id)
            if address is None:
                advice = (f"servo {servo_id} ({self.servo_name(servo_id)}) does not read back "
                          "its Indirect Data mapping; feedback reads the direct 83-byte block, "
                          "9x the wire time")
                log.warning("bus %r: %s", self.name, advice)
                self.warnings.append(advice)
                return
            at[servo_id] = address
        self._fb_at, self._fb_layout = at, self.table.indirect_layout()
        self._indirect, self._bulk = True, len(set(at.values())) > 1

    def _map_indirect(self, servo_id: int) -> int | None:
        """Write the mapping, then find the Indirect Data address that reads back what the
        registers hold (the direct block, read just after); None if none does."""
        table = self.table
        sources = table.indirect_sources()

        def write():
            self._link.transact("write of the feedback Indirect Address mapping", servo_id,
                                lambda: self._link.write(servo_id, table.indirect_address, sources))

        try:
            try:
                write()
            except BusError as exc:
                # Refused with torque on (firmware that locks it, as it locks EEPROM)?
                # Drop torque for the write, as for an EEPROM write.
                if isinstance(exc, PortError) or not self._read_register(servo_id,
                                                                         "torque_enable"):
                    raise
                self._write_register(servo_id, "torque_enable", 0)
                try:
                    write()
                finally:
                    self._write_register(servo_id, "torque_enable", 1)
        except BusError as exc:
            if isinstance(exc, PortError):
                raise
            return None
        direct, indirect = table.direct_layout(), table.indirect_layout()
        start, size = table.feedback_block()
        for address in self._models[servo_id].indirect_data:
            try:
                mapped, _ = self._link.transact(
                    "read of Indirect Data", servo_id,
                    lambda a=address: self._link.read(servo_id, a, indirect.size))
                actual, _ = self._link.transact("read of the feedback registers", servo_id,
                                                lambda: self._link.read(servo_id, start, size))
            except BusError as exc:
                if isinstance(exc, PortError):
                    raise
                continue
            same = all(table.decode(n, mapped, indirect.offsets[n])
                       == table.decode(n, actual, direct.offsets[n])
                       for n in ("torque_enable", "hardware_error_status"))
            temperature = [table.decode("present_temperature", d, lay.offsets["present_temperature"])
                           for d, lay in ((mapped, indirect), (actual, direct))]
            if same and temperature[1] > 0 and abs(temperature[0] - temperature[1]) <= 1:
                return address
        return None

    def _after_reset(self, servo_id: int) -> None:
        if self._indirect and self._map_indirect(servo_id) != self._fb_at[servo_id]:
            raise BusError("after its reboot the servo does not take the feedback Indirect "
                           "Address mapping it took at connect; reconnect", bus=self.name,
                           servo_id=servo_id)

    def _reset_data(self) -> bytes | None:
        return bytes(self._fb_layout.size) if self._indirect else None

    def _ping(self, servo_id: int):
        # The SDK's ping() takes any status packet from this id as the answer; send
        # the PING ourselves and wait for the 3-byte one (model number, firmware).
        comm = self._ph.txPacket(self._port, self._instruction(servo_id, sdk.INST_PING))
        if comm == sdk.COMM_SUCCESS:
            self._port.setPacketTimeout(14)
        data, comm, error = self._link.exchange(comm, servo_id, 3)
        return (data[0] | data[1] << 8 if data else 0), comm, error

    def _send_reboot(self, servo_id: int) -> int:
        comm = self._ph.txPacket(self._port, self._instruction(servo_id, sdk.INST_REBOOT))
        if comm == sdk.COMM_SUCCESS:
            self._port.setPacketTimeout(self.STATUS_BYTES)
        return comm

    @staticmethod
    def _instruction(servo_id: int, instruction: int) -> list[int]:
        """A parameterless instruction packet; the SDK's txPacket adds header and CRC."""
        return [0, 0, 0, 0, servo_id, 3, 0, instruction, 0, 0]

    def _send_goals(self, goals: Mapping[int, int]) -> None:
        ids = tuple(goals)
        builder = self._builders.get(ids)
        if builder is None:
            builder = self._builders[ids] = SyncWriteBuilder(*self._goal_register, ids)
        packet = builder.build(goals)
        if self._link.port.writePort(packet) != len(packet):
            raise BusError("sync write of goal positions was not sent whole", bus=self.name)

    def _sync_read_tx(self, start: int | Mapping[int, int], size: int, ids: Sequence[int],
                      fast: bool | None = None) -> int:
        """A SYNC_READ at `start`, or with `start` by id, a BULK_READ where they differ
        (built once per request and replayed: `transport.RecordedRequests`)."""
        fast = self.fast_sync_read if fast is None else fast
        ids = tuple(ids)
        if not isinstance(start, int):
            start = self._one_start(start, ids)
        if isinstance(start, tuple):  # each servo's own address: one BULK_READ

            def bulk(port) -> int:
                param = []
                for i, a in zip(ids, start, strict=True):
                    param += (i, a & 0xFF, a >> 8, size & 0xFF, size >> 8)
                return self._ph.bulkReadTx(port, param, len(param), fast)

            return self._requests.send(self._link.port, ("bulk", start, size, ids, fast), bulk)
        return self._requests.send(self._link.port, ("sync", start, size, ids, fast), lambda p:
                                   self._ph.syncReadTx(p, start, size, list(ids), len(ids), fast))

    def _one_start(self, start: Mapping[int, int], ids: tuple[int, ...]) -> int | tuple[int, ...]:
        """The addresses `start` {id: address} gives `ids`: one, where they are all the same,
        else each one's in `ids`' order. Worked out once for the feedback read's."""
        seen = self._starts.get(ids)
        if seen is not None and seen[0] == start:
            return seen[1]
        first = start[ids[0]]
        at = first if all(start[i] == first for i in ids) else tuple(start[i] for i in ids)
        if len(self._starts) < RecordedRequests.MAX_KEPT:
            self._starts[ids] = (dict(start), at)
        return at

    def _sync_read_bytes(self, size: int, n_servos: int) -> int:
        # Request 14 + N (a Bulk Read's 10 + 5N); replies N(11 + L), or one Fast Sync
        # (Bulk) Read packet 8 + N(L + 4).
        replies = 8 + n_servos * (size + 4) if self.fast_sync_read else n_servos * (11 + size)
        request = 10 + 5 * n_servos if self._bulk else 14 + n_servos
        return request + replies

    def _sync_reply_bytes(self, size: int, n_servos: int) -> int:
        if self.fast_sync_read:
            return 8 + n_servos * (size + 4)
        return super()._sync_reply_bytes(size, n_servos)

    def _sync_read_rx(self, start: int, size: int, ids: Sequence[int], sent: int):
        if not self.fast_sync_read:
            return super()._sync_read_rx(start, size, ids, sent)
        got, timeouts, corrupt = self._fast_sync_read_rx(start, size, ids, sent)
        if (not timeouts and not corrupt) or not self._link.time_for_a_try():
            return got, timeouts, corrupt
        # One combined packet cannot say who is silent; a plain sync read can.
        self._link.counts["retries"] += 1
        sent = self._sync_read_tx(start, size, ids, fast=False)
        got, more_timeouts, more_corrupt = super()._sync_read_rx(start, size, ids, sent)
        return got, timeouts + more_timeouts, corrupt + more_corrupt

    def _fast_sync_read_rx(self, start: int, size: int, ids: Sequence[int], sent: int):
        """The one status packet of a Fast Sync Read, read whole: we know its length
        (8 + N(L+4)), so once it is in, one read takes it and one compiled CRC checks it,
        where the SDK's fastSyncReadRx reads it in two and runs its CRC a byte at a time
        in Python (~130 us a read, on the path from the replies to the next write).
        Anything but the expected packet is corrupt (the caller falls back to a plain
        Sync Read, whose request clears the port first)."""
        if sent != sdk.COMM_SUCCESS:
            return {}, len(ids), 0
        n, stride = len(ids), size + 4
        packet = read_packet(self._link.port, 8 + n * stride)
        if not packet:
            return {}, 1, 0
        length = 1 + n * stride
        if (len(packet) != 8 + n * stride or packet[:8] != FAST_STATUS_HEAD + bytes(
                [length & 0xFF, length >> 8, INST_STATUS]) or crc16(memoryview(packet)[:-2]) != (
                packet[-2] | packet[-1] << 8)):
            return {}, 0, 1
        # Each servo's slot: error, id, data, CRC (the last slot's CRC is the packet's).
        got = {}
        for k in range(n):
            at = 8 + k * stride
            got[packet[at + 1]] = (packet[at + 2:at + 2 + size], packet[at])
        if set(got) != set(ids):
            return {}, 0, 1
        return got, 0, 0

    def _rx_status(self):
        packet, comm = self._ph.rxPacket(self._port, False)
        if comm != sdk.COMM_SUCCESS:
            return None, b"", 0, comm
        length = packet[5] | packet[6] << 8  # instruction, error, parameters, CRC
        return packet[4], bytes(packet[9:9 + length - 4]), packet[8], comm

    def _alert(self, error: int) -> bool:
        return bool(error & ALERT)

    def _packet_error(self, error: int) -> str:
        code = error & ~ALERT
        return _PACKET_ERRORS.get(code, f"error code {code}") if code else ""

    def _request_corrupted(self, error: int) -> bool:
        return error & ~ALERT == CRC_ERROR

    def _describe(self, comm: int) -> str:
        return self._ph.getTxRxResult(comm)
