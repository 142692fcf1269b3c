"""Feedback reads for buses whose servos may not answer a group read (Dynamixel
Protocol 1.0, which has no SYNC_READ and BULK_READ only on the MX; the Feetech SCS,
whose firmware may lack SYNC_READ): `ServoBus`'s sync-read primitives, done as one
READ per servo in turn where the group read is not available.

In turn, each READ goes out only after the previous servo's reply (or its timeout):
on a half-duplex bus a request sent while a servo still answers collides with it.
`begin_feedback` sends the first READ and returns; `finish_feedback` does the rest.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence


class InTurnReads:
    """Mixin before `ServoBus`. A backend sets `group_read` (True once it knows every
    servo answers its group read) and implements `_group_read_tx` and
    `_group_read_bytes`."""

    group_read = False
    READ_BYTES = 8  # FF FF ID LEN INST ADDR LEN CHK, in both protocols
    STATUS_BYTES = 6  # FF FF ID LEN ERR ... CHK

    def _sync_read_tx(self, start: int | Mapping[int, int], size: int, ids: Sequence[int]) -> int:
        if self.group_read:
            return self._group_read_tx(start, size, ids)
        return self._send_read(ids[0], _at(start, ids[0]), size)

    def _sync_read_rx(self, start, size: int, ids: Sequence[int], sent: int):
        if self.group_read:
            return super()._sync_read_rx(start, size, ids, sent)
        got, timeouts, corrupt = {}, 0, 0
        for k, servo_id in enumerate(ids):
            if k and not self._link.time_for_a_try():  # the rest: missing, for the caller
                timeouts += len(ids) - k
                break
            comm = sent if k == 0 else self._send_read(servo_id, _at(start, servo_id), size)
            data, comm, error = self._link.exchange(comm, servo_id, size)
            if comm == self.COMM_SUCCESS:
                got[servo_id] = (data, error)
            elif comm == self.COMM_RX_TIMEOUT:
                timeouts += 1
            else:
                corrupt += 1
        return got, timeouts, corrupt

    def _sync_read_bytes(self, size: int, n_servos: int) -> int:
        if self.group_read:
            return self._group_read_bytes(size, n_servos)
        return n_servos * (self.READ_BYTES + self.STATUS_BYTES + size)

    def _sync_reply_bytes(self, size: int, n_servos: int) -> int | None:
        if self.group_read:  # one status packet each, as a sync read's
            return super()._sync_reply_bytes(size, n_servos)
        return None  # each READ waits for the reply before it

    def _group_read_tx(self, start, size: int, ids: Sequence[int]) -> int:
        raise NotImplementedError

    def _group_read_bytes(self, size: int, n_servos: int) -> int:
        raise NotImplementedError


def _at(start: int | Mapping[int, int], servo_id: int) -> int:
    return start if isinstance(start, int) else start[servo_id]
