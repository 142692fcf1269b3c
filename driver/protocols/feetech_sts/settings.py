"""What a Feetech STS servo must hold for the profile's goals to mean what it thinks
(`driver.protocols.review`)."""

from __future__ import annotations

from driver.protocols.feetech_sts.table import OPERATING_MODES
from driver.protocols.review import REFUSE, Finding, Review

FULL_TORQUE = 1000  # Max Torque's full scale (1000 = 100 %)

def review(r: Review) -> list[Finding]:
    r.level("response_status_level", 1, "0 (replies to PING and READ only)"
            if r["response_status_level"] == 0 else str(r["response_status_level"]))
    r.mode("operating_mode", OPERATING_MODES, 0, {
        1: "goals are ignored and the servo spins at its Goal Speed as soon as torque is on",
        2: "goals are ignored and the servo drives open loop",
        3: "every goal is a move relative to wherever the horn is"})
    r.position_limits("min_angle_limit", "max_angle_limit",
                      multi_turn=r["min_angle_limit"] == r["max_angle_limit"] == 0)
    r.homing_offset()
    top = r["max_torque_limit"]
    if top == 0:
        r.add("max_torque_limit", "0", f"more than 0 ({FULL_TORQUE} is full torque)",
              REFUSE, FULL_TORQUE, "the servo has no torque at power-on, so the joint "
              "would hang limp")
    if r["torque_limit"] == 0:
        r.add("torque_limit", "0", f"more than 0 (Max Torque, {top or FULL_TORQUE})",
              REFUSE, top or FULL_TORQUE, "the servo has no torque, so the joint would hang limp")
    r.protection("unloading_condition")
    speed = abs(r["goal_speed"])
    if speed:
        dps = speed / r.servo.ticks_per_deg
        r.speed_cap("goal_speed", dps, f"{r['goal_speed']} ticks/s ({dps:.0f} deg/s)")
    r.return_delay()
    return r.findings
