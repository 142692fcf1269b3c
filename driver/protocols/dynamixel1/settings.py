"""What a Protocol 1.0 servo (AX, MX) must hold for the profile's goals to mean what it
thinks (`driver.protocols.review`)."""

from __future__ import annotations

from driver.protocols.review import REFUSE, Finding, Review

# Moving Speed unit, rev/min (AX 0.111, MX 0.114: the e-manual pages); Max Torque's scale.
RPM_PER_SPEED_UNIT = {"AX": 0.111, "MX": 0.114}
FULL_TORQUE = 1023

def review(r: Review) -> list[Finding]:
    level = r["status_return_level"]
    r.level("status_return_level", 2, f"{level} (replies to PING{' and READ' if level else ''} "
                                      "only)" if level in (0, 1) else str(level))
    cw, ccw = r["cw_angle_limit"], r["ccw_angle_limit"]
    top = r.servo.model_info.max_position_ticks
    if cw == ccw == 0:
        special, why = ("both angle limits 0: wheel mode", "goals are ignored and the servo "
                        "spins at its Moving Speed as soon as torque is on")
    elif cw == ccw == top:
        special, why = (f"both angle limits {top}: multi-turn mode", "positions count whole "
                        "turns and the servo's own limits do not apply")
    else:
        special = why = ""
    r.position_limits("cw_angle_limit", "ccw_angle_limit", special=special, special_why=why)
    r.protection("alarm_shutdown")
    if r["max_torque"] == 0:
        r.add("max_torque", "0", f"more than 0 ({FULL_TORQUE} is full torque)", REFUSE,
              FULL_TORQUE, "the servo has no torque at power-on, so the joint would hang "
              "limp")
    if r["torque_limit"] == 0:
        top_torque = r["max_torque"] or FULL_TORQUE
        r.add("torque_limit", "0", f"more than 0 (Max Torque, {top_torque})", REFUSE,
              top_torque, "the servo has no torque, so the joint would hang limp")
    speed = r["moving_speed"] & 0x3FF
    if speed:
        unit = RPM_PER_SPEED_UNIT.get(r.servo.model[:2], 0.111)
        dps = speed * unit * 6.0
        r.speed_cap("moving_speed", dps, f"{r['moving_speed']} ({dps:.0f} deg/s)")
    r.return_delay()
    return r.findings
