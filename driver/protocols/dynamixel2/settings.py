"""What a Dynamixel X servo must hold for the profile's goals to mean what it thinks
(`driver.protocols.review`)."""

from __future__ import annotations

from driver.protocols.dynamixel2.table import OPERATING_MODES
from driver.protocols.review import REFUSE, WARN, Finding, Review

# PWM Limit's full scale (885 = 100 %); Profile Velocity's unit, rev/min.
FULL_PWM = 885
RPM_PER_VELOCITY_UNIT = 0.229
TIME_BASED_PROFILE = 0x04  # Drive Mode bit 2
REVERSE = 0x01  # Drive Mode bit 0
TORQUE_ON_BY_GOAL = 0x08  # Drive Mode bit 3: a goal written turns torque on

def review(r: Review) -> list[Finding]:
    level = r["status_return_level"]
    r.level("status_return_level", 2, f"{level} (replies to PING{' and READ' if level else ''} "
                                      "only)" if level in (0, 1) else str(level))
    ignored = "goals are ignored and the servo drives its Goal {} instead, so it may move as soon as "
    r.mode("operating_mode", OPERATING_MODES, 3, {
        0: ignored.format("Current") + "torque is on",
        1: ignored.format("Velocity") + "torque is on",
        16: ignored.format("PWM") + "torque is on",
        4: "positions count whole turns and the servo's own limits do not apply",
        5: "positions count whole turns and the servo's own limits do not apply"})
    r.position_limits("min_position_limit", "max_position_limit")
    drive = r["drive_mode"]
    wanted = REVERSE if r.servo.drive_reverse else 0
    target = drive & ~(REVERSE | TORQUE_ON_BY_GOAL) | wanted  # both fixed in one write
    if drive & REVERSE != wanted:
        state = "set" if drive & REVERSE else "clear"
        r.add("drive_mode", f"{drive:#04x} (reverse bit {state})",
              f"the reverse bit {'set' if wanted else 'clear'} (the profile's drive_reverse = "
              f"{'true' if wanted else 'false'})", REFUSE, target,
              "every angle would be mirrored, so the servo would turn the other way")
    if drive & TORQUE_ON_BY_GOAL:
        r.add("drive_mode", f"{drive:#04x} (bit 3 set: Torque On by Goal Update)",
              "bit 3 clear", REFUSE, target, "a goal written to the servo while it is limp "
              "would turn its torque on, so a servo the torque policy left off could move")
    r.homing_offset()
    r.protection("shutdown")
    if r["pwm_limit"] == 0:
        r.add("pwm_limit", "0", f"more than 0 ({FULL_PWM} is full power)", REFUSE,
              FULL_PWM, "the motor gets no power, so the joint would hang limp")
    watchdog = r["bus_watchdog"]
    if watchdog:
        tripped = watchdog > 127
        r.add("bus_watchdog", "255 (tripped)" if tripped else f"{watchdog} ({20 * watchdog} ms)",
              "0 (off)", REFUSE, 0,
              "the servo refuses every goal until it is written 0" if tripped else
              "a host pause longer than that would freeze the figure with nothing reporting it")
    velocity = r["profile_velocity"]
    if velocity and drive & TIME_BASED_PROFILE:
        r.add("profile_velocity", f"{velocity} ms (time-based profile, Drive Mode bit 2)",
              "0 (no profile)", WARN, 0,
              f"every goal becomes a move lasting {velocity} ms, so the servo would lag its goals")
    elif velocity:
        dps = velocity * RPM_PER_VELOCITY_UNIT * 6.0
        r.speed_cap("profile_velocity", dps, f"{velocity} ({dps:.0f} deg/s)")
    r.return_delay()
    return r.findings
