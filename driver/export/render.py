"""Takes and shows rendered to a `ShowImage`: the goal ticks `play` would send.

Each take is `driver.play.servo_ticks` on the loop's own ticks (the rate of the show or
of the recording): limited and speed-clamped as the live loop does it, from the take's
first pose. The protocol's registers, the servos' limits and speed clamps and the
profile's torque policies come from the profile and its protocol unit
(`driver.protocols`), so the binary carries everything the player applies.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from driver.errors import ExportRefused
from driver.export.binary import (
    CueEntry,
    Policies,
    Registers,
    ServoEntry,
    ShowImage,
    TakeEntry,
)

if TYPE_CHECKING:
    from driver.profile import Profile
    from driver.show import Show

#: Registers that must lie this close to Torque Enable to be read with it each tick;
#: further off, the status packet's error byte carries the hardware error bits.
_FEEDBACK_SPAN = 8


def registers(profile: Profile) -> Registers:
    """What the player reads and writes on the profile's one bus, from its protocol's table."""
    from driver.protocols import get_protocol

    (bus,) = one_bus(profile)
    protocol = get_protocol(bus.protocol)
    table = protocol.table
    torque, goal, present = table["torque_enable"], table["goal_position"], \
        table["present_position"]
    error = table.registers.get(table.hardware_error)
    if error is not None and 0 <= error.address - torque.address < _FEEDBACK_SPAN:
        fb_bytes, fb_error = error.address + error.size - torque.address, \
            error.address - torque.address
    else:  # Protocol 1.0 and Feetech: every status packet's error byte has the bits
        fb_bytes, fb_error = torque.size, 0xFF
    return Registers(
        framing=2 if protocol.framing == "dynamixel2" else 1, big_endian=table.big_endian,
        goal_address=goal.address, goal_bytes=protocol.goal_bytes,
        present_address=present.address, present_bytes=present.size,
        torque_address=torque.address, feedback_address=torque.address,
        feedback_bytes=fb_bytes, feedback_torque=0, feedback_error=fb_error,
        error_mask=sum(1 << bit for bit in table.fault_bits))


def one_bus(profile: Profile):
    """The profile's buses, refused unless there is one: a player drives one UART."""
    if len(profile.buses) != 1:
        raise ExportRefused(
            f"{profile.path}: the profile has {len(profile.buses)} buses "
            f"({', '.join(b.name for b in profile.buses)}); the player drives one bus (one "
            "UART): export a profile per bus, one board each")
    return profile.buses


def servo_entries(profile: Profile, rate_hz: float) -> tuple[ServoEntry, ...]:
    from driver.safety import START_TOLERANCE_DEG, Limits

    limits = Limits.from_profile(profile)
    out = []
    for i, s in enumerate(profile.servos):
        per_tick = float(limits.max_speed_ticks_per_s[i]) / rate_hz
        out.append(ServoEntry(
            id=s.id, low_ticks=int(limits.low_ticks[i]), high_ticks=int(limits.high_ticks[i]),
            # Rounded down: the player's ramp never outruns the profile's speed.
            step_q4=max(1, math.floor(per_tick * 16)),
            tolerance_ticks=math.floor(START_TOLERANCE_DEG * float(limits.ticks_per_deg[i]))))
    return tuple(out)


def policies(profile: Profile) -> Policies:
    """The torque policies: `on_exit` at the end and on STOP (a person ending the show),
    the profile's actions for a fault, a servo found limp and a late tick."""
    safety = profile.safety
    return Policies(on_exit=safety.on_exit, on_stop=safety.on_exit,
                    on_fault=safety.action_for("fault"),
                    on_torque_lost=safety.action_for("torque_lost"),
                    on_stall=safety.action_for("stall"))


def render_take(profile: Profile, keys_paths: Sequence[str | Path],
                recordings: Sequence[str | Path], rate_hz: float | None = None,
                name: str = "", notes: list[str] | None = None) -> tuple[TakeEntry, float]:
    """(the take, its rate): the command ticks `play PROFILE KEYS... RECORDINGS...` sends,
    at `rate_hz` (default: the recording's own rate). What `play` would say of the
    recordings (`recording_notes`) is added to `notes`."""
    from driver.live import make_tick_math
    from driver.play import check_reach, recorded_cursors, recording_notes, servo_ticks
    from spatialkey import KeyframeSet

    keys = [str(k) for k in keys_paths]
    sets = [KeyframeSet.load(k) for k in keys]
    rig = make_tick_math(profile, sets, keys)
    recorded = recorded_cursors([str(r) for r in recordings], len(sets))
    rate = rate_hz or recorded[0][0].header.rate_hz
    if not rate:
        raise ExportRefused(f"{recordings[0]}: the recording ran as fast as the bus allowed "
                            "(no rate_hz); give --rate HZ for the player's fixed tick")
    if notes is not None:
        notes += recording_notes(profile, keys, sets, recorded)
    check_reach(rig, keys, recorded)
    _, ticks, _ = servo_ticks(profile, sets, recorded, 1.0, keys, rate_hz=rate)
    return TakeEntry(name or Path(recordings[0]).stem, ticks), float(rate)


def take_image(profile: Profile, keys_paths, recordings, rate_hz: float | None = None,
               loops: int = 1, notes: list[str] | None = None) -> ShowImage:
    """A take alone: one cue, started at once (after the bumpless ramp), played `loops`
    times (0: until GO), then the show is over."""
    take, rate = render_take(profile, keys_paths, recordings, rate_hz, notes=notes)
    cue = CueEntry(take.name, 0, loops, wait_go=False, wait_ms=0)
    return _image(profile, rate, (take,), (cue,), None)


def show_image(profile: Profile, show: Show, notes: list[str] | None = None) -> ShowImage:
    """The show's cues and idle take for the figure whose profile is `profile`."""
    figure = figure_of(profile, show)
    refuse = _refuser(show)
    takes: list[TakeEntry] = []
    cues: list[CueEntry] = []
    keys = figure.keys_paths
    for cue in show.cues:
        if cue.sound is not None:
            refuse(cue.label, "sound", "the player has no sound output; drop the cue's sound "
                                       "(or run this show with `spatialkey show`)")
        if cue.live is not None:
            refuse(cue.label, "live", "the player has no live input; drop the cue's live layer")
        if cue.start_tc is not None:
            refuse(cue.label, "start", "the player does not chase timecode; drop the cue's "
                                       "start")
        paths = cue.takes.of(figure.name)
        if not paths:
            refuse(cue.label, "takes", f"gives figure {figure.name!r} no take; the player "
                                       "plays a take in every cue")
        take, _ = render_take(profile, keys, paths, show.rate_hz, name=cue.name, notes=notes)
        cues.append(CueEntry(cue.name, len(takes), cue.loops, wait_go=cue.wait_s is None,
                             wait_ms=round((cue.wait_s or 0.0) * 1000)))
        takes.append(take)
    idle = None
    if show.idle is not None and show.idle.of(figure.name):
        take, _ = render_take(profile, keys, show.idle.of(figure.name), show.rate_hz,
                              name="idle", notes=notes)
        idle = len(takes)
        takes.append(take)
    return _image(profile, show.rate_hz, tuple(takes), tuple(cues), idle)


def figure_of(profile: Profile, show: Show):
    """The show's figure whose profile file is `profile`'s."""
    mine = Path(profile.path).resolve()
    for figure in show.figures:
        if Path(figure.profile_path).resolve() == mine:
            return figure
    names = ", ".join(f"{f.name} ({f.profile_path})" for f in show.figures)
    raise ExportRefused(f"{show.path}: no figure of the show has the profile {profile.path}; "
                        f"its figures: {names}. Give the profile of the figure to export (one "
                        "board plays one figure)")


def _refuser(show: Show):
    def refuse(cue: str, key: str, why: str):
        raise ExportRefused(f"{show.path}, {cue}, key {key!r}: {why}")
    return refuse


def _image(profile: Profile, rate_hz: float, takes, cues, idle) -> ShowImage:
    from driver.live import check_timing

    check_timing(profile, rate_hz, rate_from="the export's rate")
    (bus,) = one_bus(profile)
    servos = servo_entries(profile, rate_hz)
    image = ShowImage(
        period_us=round(1e6 / rate_hz), baudrate=bus.baudrate,
        stall_us=round(profile.safety.stall_timeout_s * 1e6), registers=registers(profile),
        policies=policies(profile), servos=servos, takes=takes, cues=cues, idle=idle)
    check_guard(image)
    check_wire_time(profile, image)
    return image


def check_wire_time(profile: Profile, image: ShowImage) -> None:
    """Refuse a tick whose packets (the goals' SYNC WRITE, one servo's feedback READ and its
    reply) take longer on the wire than 80 % of the period: the player would run late."""
    from driver.bus.base import BITS_PER_BYTE
    from driver.protocols import get_protocol

    (bus,) = one_bus(profile)
    r = image.registers
    read = (14 + 11 + r.feedback_bytes) if r.framing == 2 else (8 + 6 + r.feedback_bytes)
    wire_bytes = get_protocol(bus.protocol).sync_write_bytes(len(image.servos)) + read
    wire_s = wire_bytes * BITS_PER_BYTE / image.baudrate
    period_s = image.period_us / 1e6
    if wire_s > 0.8 * period_s:
        raise ExportRefused(
            f"{profile.path}, bus {bus.name!r}: a tick's packets ({wire_bytes} bytes) take "
            f"{wire_s * 1000:.2f} ms on the wire at {bus.baudrate:,} bps, more than 80 % of "
            f"the {period_s * 1000:g} ms tick at {1 / period_s:g} Hz; raise the bus's baud "
            "rate (configure the servos and the profile) or lower the rate")


def check_guard(image: ShowImage) -> None:
    """Every tick of every take inside the limits and the per-tick step the player allows
    (it would clamp any other): the render and the player agree, or nothing is written."""
    low = np.array([s.low_ticks for s in image.servos])
    high = np.array([s.high_ticks for s in image.servos])
    most = np.array([-(-s.step_q4 // 16) + 1 for s in image.servos])
    for take in image.takes:
        ticks = np.asarray(take.goal_ticks)
        bad = (ticks < low) | (ticks > high)
        bad[1:] |= np.abs(np.diff(ticks, axis=0)) > most
        if bad.any():
            k, i = (int(v[0]) for v in np.nonzero(bad))
            raise ExportRefused(f"take {take.name!r}, tick {k}, servo id {image.servos[i].id}: "
                                f"goal {int(ticks[k, i])} breaks the limits or the speed clamp "
                                "the player applies; this is a bug in the export, please "
                                "report it")
