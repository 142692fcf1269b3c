"""What a Feetech SCS servo must hold for the profile's goals to mean what it thinks
(`driver.protocols.review`)."""

from __future__ import annotations

from driver.protocols.feetech_sts.settings import FULL_TORQUE
from driver.protocols.review import REFUSE, Finding, Review


def review(r: Review) -> list[Finding]:
    r.level("response_status_level", 1, "0 (replies to PING and READ only)"
            if r["response_status_level"] == 0 else str(r["response_status_level"]))
    pwm = r["min_angle_limit"] == r["max_angle_limit"] == 0
    r.position_limits("min_angle_limit", "max_angle_limit",
                      special="both angle limits 0: PWM mode" if pwm else "",
                      special_why="goals are ignored and the servo drives open loop at its "
                                  "Goal Time duty as soon as torque is on")
    if r["max_torque_limit"] == 0:
        r.add("max_torque_limit", "0", f"more than 0 ({FULL_TORQUE} is full torque)",
              REFUSE, FULL_TORQUE, "the servo has no torque, so the joint would hang limp")
    r.protection("unloading_condition")
    speed = r["goal_speed"]
    if speed:
        dps = speed / r.servo.ticks_per_deg
        r.speed_cap("goal_speed", dps, f"{speed} ticks/s ({dps:.0f} deg/s)")
    r.return_delay()
    return r.findings
