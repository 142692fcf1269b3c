"""Per-tick cost of pose → servo ticks → SYNC_WRITE packet, for 20 Dynamixels.

A synthetic figure of 20 servos (8 one-axis, 3 "zy" and 2 "zyx" joints) and 32
keys. Each tick evaluates the pose at a cursor through `driver.tickmath.TickMath`
(kinematics, angles → ticks) and `driver.safety.step` (limits, speed clamp,
whole ticks), then builds the goal packet two ways: (a) the SDK's way,
GroupSyncWrite, clearParam + addParam per servo (bytes split with
DXL_LOBYTE/HIBYTE, as the SDK's examples and LeRobot do) + txPacket, which
builds, stuffs and CRCs the packet; (b) the Dynamixel unit's
`driver.protocols.dynamixel2.packet.SyncWriteBuilder`, built once, patching only the
goal bytes and the CRC (what DynamixelBus uses; its docstring says why). The packet goes to a port object that discards it, so
only the host's cost is timed, not the wire. Reported: the pose → ticks part
alone, both whole ticks and their ratio, the packet step alone for both (on the
ticks the rig produced), and each whole tick as a share of the wire time of that
packet (14 + 20·5 bytes, 10 bits a byte) at 1 and 4 Mbps.
"""

from __future__ import annotations

import numpy as np

NAME = "packet"
TITLE = "Goal packet: pose → 20 servo ticks → SYNC_WRITE bytes, per tick"
CHAINS = ["z"] * 8 + ["zy"] * 3 + ["zyx"] * 2  # 20 servos
KEYS = 32
DT_S = 0.01


class _DiscardPort:
    """Stands where the SDK's PortHandler would; keeps only the last packet."""

    is_using = False
    last = None

    def clearPort(self):
        pass

    def writePort(self, packet):
        self.last = packet
        return len(packet)


def wire_time_us(baudrate: int, servos: int) -> float:
    return (14 + servos * 5) * 10 / baudrate * 1e6  # 4-byte Goal Position each


def run(quick: bool = False) -> dict:
    import dynamixel_sdk as sdk

    from driver.bench._synthetic import rig_and_keys
    from driver.bench._timing import per_call_us
    from driver.protocols.dynamixel2.packet import SyncWriteBuilder
    from driver.protocols.dynamixel2.table import DYNAMIXEL_X
    from driver.safety import Limits, start, step
    from driver.tickmath import TickMath

    profile, keys = rig_and_keys(CHAINS, KEYS, seed=7)
    rig = TickMath(profile, [keys])
    limits = Limits.from_profile(profile)
    ids = rig.servo_ids.tolist()
    goal = DYNAMIXEL_X["goal_position"]
    port, handler = _DiscardPort(), sdk.PacketHandler(2.0)
    writer = sdk.GroupSyncWrite(port, handler, goal.address, goal.size)
    builder = SyncWriteBuilder(goal.address, goal.size, ids)
    lo, hi = sdk.DXL_LOBYTE, sdk.DXL_HIBYTE
    low, high = sdk.DXL_LOWORD, sdk.DXL_HIWORD

    def sdk_packet(ticks):
        writer.clearParam()
        for servo_id, t in zip(ids, ticks.tolist(), strict=True):
            writer.addParam(servo_id, [lo(low(t)), hi(low(t)), lo(high(t)), hi(high(t))])
        writer.txPacket()

    def prebuilt_packet(ticks):
        port.writePort(builder.build(ticks))

    def tick_with(send):
        """One live-loop tick, cursor → pose → limited ticks → `send`, with its own state."""
        state = {"angles": rig.ticks_to_angles(rig.zero_ticks),
                 "safety": start(limits, rig.zero_ticks)}

        def tick(cursor):
            ticks, state["angles"] = rig.goal_ticks(cursor, state["angles"])
            state["safety"] = step(state["safety"], ticks, DT_S)
            send(state["safety"].command_ticks)

        return tick

    cursors = np.random.default_rng(8).uniform(-1, 1, (200 if quick else 2000, 3))
    rounds = 3 if quick else 9
    # Ticks as the rig makes them, for the packet step alone (and the check below).
    made = []
    record = tick_with(made.append)
    for cursor in cursors:
        record(cursor)
    # The fast path must send the SDK's bytes, or its speed means nothing.
    sdk_packet(made[-1])
    if bytes(port.last) != builder.build(made[-1]):
        raise RuntimeError("SyncWriteBuilder's packet differs from GroupSyncWrite's")

    ticks_us, sdk_us, builder_us = per_call_us(
        [tick_with(lambda ticks: None), tick_with(sdk_packet), tick_with(prebuilt_packet)],
        cursors, rounds)
    sdk_packet_us, builder_packet_us = per_call_us([sdk_packet, prebuilt_packet], made, rounds)
    n = len(ids)
    wire_1m, wire_4m = wire_time_us(1_000_000, n), wire_time_us(4_000_000, n)
    return {
        "servos": n,
        "pose_to_ticks_us": ticks_us,
        "sdk_groupsyncwrite_tick_us": sdk_us,
        "prebuilt_packet_tick_us": builder_us,
        "ratio": sdk_us / builder_us,
        "sdk_packet_only_us": sdk_packet_us,
        "prebuilt_packet_only_us": builder_packet_us,
        "packet_only_ratio": sdk_packet_us / builder_packet_us,
        "wire_1mbps_us": wire_1m,
        "wire_4mbps_us": wire_4m,
        "sdk_share_of_wire_1mbps": sdk_us / wire_1m,
        "sdk_share_of_wire_4mbps": sdk_us / wire_4m,
        "prebuilt_share_of_wire_1mbps": builder_us / wire_1m,
        "prebuilt_share_of_wire_4mbps": builder_us / wire_4m,
    }


def headline(f: dict):
    from driver.bench import Headline, detail

    return Headline(
        f"tick, pose → {f['servos']} servo ticks → SYNC_WRITE bytes",
        f["prebuilt_packet_tick_us"], "µs",
        baseline=f["sdk_groupsyncwrite_tick_us"], baseline_name="the same with GroupSyncWrite",
        ratio=f["ratio"], ratio_name="× faster than the baseline",
        details=[
            detail("pose → ticks alone (rig + safety)", f["pose_to_ticks_us"], "µs"),
            detail("packet step alone: SyncWriteBuilder / GroupSyncWrite",
                   f"{f['prebuilt_packet_only_us']:.3g} / {f['sdk_packet_only_us']:.3g} µs"),
            detail("tick as a share of the packet's wire time, 1 / 4 Mbps",
                   f"{f['prebuilt_share_of_wire_1mbps']:.1%} / "
                   f"{f['prebuilt_share_of_wire_4mbps']:.1%} (wire {f['wire_4mbps_us']:.0f} µs "
                   "at 4 Mbps)"),
        ])
