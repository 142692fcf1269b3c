"""Our SYNC_WRITE builder against the SDK's own GroupSyncWrite, byte for byte."""

from __future__ import annotations

import dynamixel_sdk as sdk
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from driver.protocols.dynamixel2.packet import MAX_GOAL, SyncWriteBuilder, crc16
from tests.bench_headlines import assert_headlines


class CapturingPort:
    """A port object that keeps what the SDK writes (the SDK itself runs unmodified)."""

    is_using = False

    def clearPort(self):
        pass

    def writePort(self, packet):
        self.written = bytes(packet)
        return len(packet)


def sdk_sync_write(address: int, size: int, goals: dict[int, int]) -> bytes:
    port = CapturingPort()
    writer = sdk.GroupSyncWrite(port, sdk.PacketHandler(2.0), address, size)
    for servo_id, value in goals.items():
        writer.addParam(servo_id, list(value.to_bytes(4, "little")[:size]))
    assert writer.txPacket() == sdk.COMM_SUCCESS
    return port.written


@settings(deadline=None)
@given(st.dictionaries(st.integers(0, 252), st.integers(0, MAX_GOAL), min_size=1, max_size=30),
       st.sampled_from([2, 4]))
def test_bytes_equal_group_sync_write(goals, size):
    goals = {i: v & ((1 << 8 * size) - 1) for i, v in goals.items()}
    builder = SyncWriteBuilder(116, size, list(goals))
    assert builder.build(goals) == sdk_sync_write(116, size, goals)
    # Built again with other values, the packet is patched, not stale.
    other = {i: (v * 7 + 1) % (1 << 12) for i, v in goals.items()}
    assert builder.build(list(other.values())) == sdk_sync_write(116, size, other)


def test_crc_matches_the_e_manual_ping():
    # Protocol 2.0 e-manual: PING to id 1 is FF FF FD 00 01 03 00 01 19 4E.
    assert crc16(bytes.fromhex("FFFFFD0001030001")) == 0x4E19


def test_goals_outside_the_stuffing_free_range_are_refused():
    builder = SyncWriteBuilder(116, 4, [1, 2])
    with pytest.raises(ValueError, match=r"must lie in 0\.\.1048575; got \[5, -1\]"):
        builder.build({1: 5, 2: -1})
    with pytest.raises(ValueError, match="a sync write needs at least one servo id"):
        SyncWriteBuilder(116, 4, [])


def test_packet_bench_section_reports_both_paths_against_the_wire():
    from driver.bench import packet

    figures = packet.run(quick=True)  # also checks the two paths send the same bytes
    assert_headlines(packet, figures)  # what `spatialkey bench` prints first
    assert figures["servos"] == 20
    assert (figures["wire_1mbps_us"], figures["wire_4mbps_us"]) == (1140.0, 285.0)
    assert figures["packet_only_ratio"] == pytest.approx(
        figures["sdk_packet_only_us"] / figures["prebuilt_packet_only_us"])
    assert figures["pose_to_ticks_us"] > 0  # the rig's share, timed on its own
    for path in ("sdk", "prebuilt"):
        tick_us = figures[f"{path}_groupsyncwrite_tick_us" if path == "sdk"
                          else "prebuilt_packet_tick_us"]
        assert figures[f"{path}_share_of_wire_4mbps"] == pytest.approx(tick_us / 285.0)
