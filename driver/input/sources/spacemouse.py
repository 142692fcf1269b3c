"""``spacemouse[:SELECTOR]``: a 3Dconnexion 3D mouse, rate mode by default.

SELECTOR is ``vvvv:pppp`` (hex ids) or a device path; default: the profile's [input]
device, else the first found. A mouse that shows several interfaces is read through
its multi-axis controller one, which carries the motion.
"""

from __future__ import annotations

from collections.abc import Callable

from driver.errors import InputError
from driver.input.config import InputConfig
from driver.input.devices import (
    PRO_LAYOUT,
    SPACEMOUSE_AXES,
    SPACEMOUSE_FULL_SCALE,
    HidBackend,
    spacemouse_decoder,
    spacemouse_model,
)
from driver.input.sources._hid import HidSource, descriptor, devices

SPEC = "spacemouse[:SELECTOR]"


def make(arg: str, config: InputConfig, clock: Callable[[], float],
         backend: HidBackend | None) -> HidSource:
    infos, _, backend = devices(arg, config, backend)
    found = [i for i in infos if spacemouse_model(i) is not None]
    if not found:
        raise InputError("no 3Dconnexion 3D mouse found; plug one in and check "
                         "`spatialkey devices`, or use --input joystick, keyboard or figure8")
    info = sorted(found, key=lambda i: (i.usage_page, i.usage) != (1, 8))[0]
    model = spacemouse_model(info)
    defaults = "spacemouse-pro" if (info.vendor_id, info.product_id) in PRO_LAYOUT \
        else "spacemouse"
    handle = backend.open(info)
    try:
        parsed = descriptor(handle, info)
        decode = spacemouse_decoder(parsed, info.ids)
        handle.read_size = parsed.max_report_bytes
        settings = config.settings_for(defaults, SPACEMOUSE_AXES)
    except Exception:
        handle.close()  # a bad descriptor or [input] table must not leak the device
        raise
    full = (-SPACEMOUSE_FULL_SCALE, SPACEMOUSE_FULL_SCALE)
    return HidSource(handle, decode, dict.fromkeys(SPACEMOUSE_AXES, full), settings,
                     clock, "spacemouse", f"{model} {info.ids}",
                     config.stale_after_for(defaults))
