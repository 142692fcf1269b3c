"""Dynamixel Protocol 1.0 backend (AX, and MX in 1.0 mode) over ROBOTIS' `dynamixel_sdk`
and its ``PacketHandler(1.0)``: the only module that speaks that SDK's 1.0 API.

What differs from the X series (`driver.protocols.dynamixel2.bus`):

- No SYNC_READ. Feedback is one BULK_READ when every servo on the bus is an MX (each
  reply its own status packet, in request order), else one READ per servo in turn
  (`driver.bus.inturn`). dynamixel_sdk 4.1's GroupBulkRead cannot send the 1.0 BULK_READ (it
  passes ``bulkReadTx`` an argument too many), so the handler's own call is used.
- No Hardware Error Status register: the latched hardware errors (input voltage,
  overheating, overload) are bits of every status packet's error byte, beside the
  instruction's own (angle limit, range, checksum, instruction). Feedback takes them
  from the error byte of each servo's reply.
- No operating mode: CW/CCW Angle Limit both 0 is wheel mode, both 4095 (MX) multi-turn.
- No REBOOT: a latched error clears only when the servo's power is cycled.
- EEPROM takes writes with torque on (so connect sets Return Delay Time 0 on a held
  servo too, torque untouched); Torque Enable is still the guard `configure` drops,
  because Lock (47) once set cannot be cleared but by a power cycle.
- The SDK's ping() reads the model number after the PING; here the model number is
  read directly, which answers the same at every Status Return Level above 0. At
  level 0 a 1.0 servo answers PING alone: connect then says so (a bare PING tells it
  from a silent servo) rather than "does not answer", once READs missed as many times
  in a row as the bus retries (one miss is a loaded host as often as level 0).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import dynamixel_sdk as sdk

from driver.bus.base import Feedback, ServoBus
from driver.bus.inturn import InTurnReads
from driver.bus.sdkport import PacketHandlerIO, Protocol1Status, open_port
from driver.errors import BusError
from driver.protocols.dynamixel1.table import DYNAMIXEL_1, STATUS_ERROR_BYTE

HARDWARE_BITS = 0x01 | 0x04 | 0x20  # input voltage, overheating, overload
CHECKSUM_ERROR = 0x10  # the request arrived with a bad checksum
_INSTRUCTION_ERRORS = {
    0x02: "goal outside the CW/CCW angle limits",
    0x08: "value out of range (or the EEPROM is locked)",
    CHECKSUM_ERROR: "checksum mismatch",
    0x40: "undefined instruction, or ACTION with nothing registered",
}


class Dynamixel1Bus(InTurnReads, PacketHandlerIO, Protocol1Status, ServoBus):
    protocol = "dynamixel1"
    table = DYNAMIXEL_1
    COMM_SUCCESS = sdk.COMM_SUCCESS
    COMM_RX_TIMEOUT = sdk.COMM_RX_TIMEOUT
    COMM_RX_CORRUPT = sdk.COMM_RX_CORRUPT
    EEPROM_GUARD = "torque_enable"
    STATUS_HEAD = b"\xff\xff"
    STATUS_BYTES = 6  # header 2, id, length, error, checksum

    def _open_port(self, latency_ms: float, slack_ms: float) -> None:
        self._link.port = open_port(sdk.PortHandler, self.port, self.spec.baudrate, latency_ms,
                               slack_ms, self.name)
        self._ph = sdk.PacketHandler(1.0)
        goal = self.table["goal_position"]
        self._goal_writer = sdk.GroupSyncWrite(self._port, self._ph, goal.address, goal.size)
        self.group_read = all(self._models[i].bulk_read for i in self.ids)

    def _group_read_tx(self, start, size: int, ids: Sequence[int]) -> int:
        param = []
        for i in ids:
            param += (size, i, start if isinstance(start, int) else start[i])
        return self._ph.bulkReadTx(self._port, param, len(param))

    def _group_read_bytes(self, size: int, n_servos: int) -> int:
        return 7 + 3 * n_servos + n_servos * (6 + size)

    def _ping(self, servo_id: int):
        reg = self.table["model_number"]
        data, comm, error = self._link.read(servo_id, reg.address, reg.size)
        if comm == sdk.COMM_RX_TIMEOUT and self._answers_bare_ping(servo_id):
            # It is there. A loaded host can miss one reply (a pty allows 25 ms), so READ
            # again, as often as the bus retries, before taking it for Status Return Level 0
            # (a late reply to the first READ is the same model number; the PING's has no
            # parameters and is skipped).
            for _ in range(self.retries):
                data, comm, error = self._link.read(servo_id, reg.address, reg.size)
                if comm != sdk.COMM_RX_TIMEOUT:
                    break
            else:
                # Level 0: in 1.0 the servo answers PING alone, so neither its model nor its
                # settings can be read, and nothing written to it would be confirmed.
                raise BusError(
                    "answers PING but no READ: its Status Return Level (register 16, EEPROM) "
                    "is 0. Set it to 2 with a tool that writes unconfirmed (e.g. ROBOTIS' "
                    "Dynamixel Wizard), then connect again", bus=self.name, servo_id=servo_id)
        return (self.table.decode("model_number", data) if data else 0), comm, error

    def _answers_bare_ping(self, servo_id: int) -> bool:
        comm = self._ph.txPacket(self._port, [0xFF, 0xFF, servo_id, 2, sdk.INST_PING, 0])
        if comm == sdk.COMM_SUCCESS:
            self._port.setPacketTimeout(6)
        _, comm, _ = self._link.exchange(comm, servo_id, 0)
        return comm == sdk.COMM_SUCCESS

    def _send_reboot(self, servo_id: int) -> int:
        raise BusError(
            "Dynamixel Protocol 1.0 has no REBOOT instruction (RESET would wipe the servo's "
            "settings); remove the cause and cycle the servo's power to clear the error",
            bus=self.name, servo_id=servo_id)

    def _read_register(self, servo_id: int, name: str) -> int:
        if name != STATUS_ERROR_BYTE:
            return super()._read_register(servo_id, name)
        reg = self.table["torque_enable"]
        _, error = self._link.transact("read of the status error byte", servo_id,
                                  lambda: self._link.read(servo_id, reg.address, reg.size))
        return error & HARDWARE_BITS

    def _decode_replies(self, ids, got) -> dict[int, Feedback]:
        return {i: replace(f, hardware_error=got[i][1] & HARDWARE_BITS)
                for i, f in super()._decode_replies(ids, got).items()}

    def _alert(self, error: int) -> bool:
        return False  # the bits are the error byte itself: see `_decode_replies`

    def _packet_error(self, error: int) -> str:
        return "; ".join(text for bit, text in _INSTRUCTION_ERRORS.items() if error & bit)

    def _request_corrupted(self, error: int) -> bool:
        return bool(error & CHECKSUM_ERROR)

    def _describe(self, comm: int) -> str:
        return self._ph.getTxRxResult(comm)
