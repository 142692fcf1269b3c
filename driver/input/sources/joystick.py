"""``joystick[:SELECTOR]``: any HID joystick or gamepad, read through its report
descriptor (`driver.input.hid`), position mode by default.

SELECTOR is ``vvvv:pppp`` (hex ids) or a device path; default: the profile's [input]
device, else the first joystick or gamepad found (3D mice are the ``spacemouse``'s).
"""

from __future__ import annotations

from collections.abc import Callable

from driver.errors import InputError
from driver.input.config import InputConfig
from driver.input.devices import (
    REPORT_QUIRKS,
    DeviceInfo,
    HidBackend,
    HidHandle,
    recognise,
    spacemouse_model,
)
from driver.input.sources._hid import HidSource, descriptor, devices

SPEC = "joystick[:SELECTOR]"


def make(arg: str, config: InputConfig, clock: Callable[[], float],
         backend: HidBackend | None) -> HidSource:
    infos, selector, backend = devices(arg, config, backend)
    candidates = [i for i in infos if spacemouse_model(i) is None or selector]
    denied = refused = 0
    for info in candidates:
        if not selector:
            found = recognise(info, backend)
            denied += found.denied
            refused += bool(found.problem) and not found.denied
            if found.kind != "joystick":
                continue
        handle = backend.open(info)
        try:
            return _joystick_source(handle, info, config, clock)
        except Exception:
            handle.close()  # a bad descriptor or [input] table must not leak the device
            raise
    hints = []
    if denied:
        hints.append(f"{denied} HID device(s) could not be opened: install the udev rule "
                     "`spatialkey devices` prints")
    if refused:
        hints.append(f"{refused} HID device(s) declare a report descriptor spatialkey "
                     "refuses, which no permission changes: `spatialkey devices` says why")
    hint = f" ({'; '.join(hints)})" if hints else ""
    raise InputError(f"no HID joystick or gamepad found{hint}; plug one in and check "
                     "`spatialkey devices`, or use --input keyboard or figure8")


def _joystick_source(handle: HidHandle, info: DeviceInfo, config: InputConfig,
                     clock: Callable[[], float]) -> HidSource:
    parsed = descriptor(handle, info)
    if not parsed.axes:
        raise InputError(f"HID device {info.ids} has no axes in its report descriptor; "
                         "it cannot move the cursor")
    handle.read_size = parsed.max_report_bytes
    settings = config.settings_for("joystick", parsed.axes,
                                   [int(b[6:]) for b in parsed.buttons])
    ranges = {a: parsed.logical_range(a) for a in parsed.axes}
    quirk = REPORT_QUIRKS.get((info.vendor_id, info.product_id))
    decode = parsed.decode if quirk is None else (
        lambda report: parsed.decode(quirk(report)))
    return HidSource(handle, decode, ranges, settings, clock, "joystick",
                     f"{info.product or 'joystick'} {info.ids}",
                     config.stale_after_for("joystick"))
