"""What the HID sources share (`spacemouse`, `joystick`): `HidSource`, which drains a
device's reports each poll, and finding the devices a SELECTOR names.

Sources never raise on a bad report: it is skipped and counted in `stats`.
A device that vanishes raises `InputError`, because a cursor that silently
freezes (or keeps integrating) while the figure moves is worse than a stop.
A 3D mouse that stops reporting while deflected, without vanishing (a stalled
device or wireless link), has its axes taken as at rest after `stale_after_s`
(0.25 s by default), counted in ``stats["stale"]``: a real one reports every
8 ms while deflected, held still or not. Over evdev the kernel drops repeated
values, which is why spacenavd needs a repeat; hidraw passes every report on.
"""

from __future__ import annotations

from collections.abc import Callable

from driver.errors import InputError
from driver.input import mapping
from driver.input.base import InputSource, InputState
from driver.input.config import InputConfig
from driver.input.devices import DeviceInfo, HidapiBackend, HidBackend, HidHandle
from driver.input.hid import parse_descriptor


class HidSource(InputSource):
    """A HID device: drain every pending report, merge the values, map them."""

    def __init__(self, handle: HidHandle, decode: Callable[[bytes], dict | None],
                 ranges: dict[str, tuple[float, float]], settings: mapping.MapSettings,
                 clock: Callable[[], float], kind: str, description: str,
                 stale_after_s: float = 0.0):
        super().__init__(settings, clock)
        self._handle: HidHandle | None = handle
        self._decode, self._ranges = decode, ranges
        self.kind, self.description = kind, description
        self.values: dict[str, int | None] = {}
        self._buttons = 0
        self._used = tuple(a.source for a in settings.axes)
        self._stale_after_s, self._axes_at_s = stale_after_s, self._last_s

    def poll(self, now_s: float) -> InputState:
        if self._handle is None:
            raise InputError(f"{self.description}: polled after close()")
        for report in self._handle.drain():
            try:
                decoded = self._decode(report)
            except InputError as exc:
                self.stats["skipped"] += 1
                self.stats["last_error"] = str(exc)
                continue
            if decoded is None:
                self.stats["ignored"] += 1
                continue
            self.stats["reports"] += 1
            self.values.update(decoded)
            if any(name in decoded for name in self._used):
                self._axes_at_s = now_s
            if any(k.startswith("button") for k in decoded):
                self._buttons = sum(v << (int(k[6:]) - 1) for k, v in self.values.items()
                                    if k.startswith("button") and v)
        if (self._stale_after_s and now_s - self._axes_at_s > self._stale_after_s
                and any(self.values.get(name) for name in self._used)):
            for name in self._used:
                self.values.pop(name, None)
            self.stats["stale"] += 1
        normalized = {}
        for name in self._used:
            value = self.values.get(name)
            if value is not None:
                normalized[name] = mapping.normalize(value, *self._ranges[name])
        return self._advance(now_s, mapping.deflection(self.settings, normalized), self._buttons)

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None


def devices(selector: str, config: InputConfig,
            backend: HidBackend | None) -> tuple[list[DeviceInfo], str, HidBackend]:
    """(the attached devices SELECTOR names (all of them if none), the selector, the
    backend): SELECTOR is the spec's, else the profile's [input] device."""
    backend = backend if backend is not None else HidapiBackend()
    selector = selector or config.device or ""
    infos = backend.enumerate()
    if selector:
        infos = [i for i in infos if _matches(i, selector)]
        if not infos:
            raise InputError(f"no HID device matches {selector!r}; `spatialkey devices` lists "
                             "what is attached (vvvv:pppp in hex, or a path)")
    return infos, selector, backend


def _matches(info: DeviceInfo, selector: str) -> bool:
    return selector.lower() == info.ids or selector.encode() == info.path


def descriptor(handle: HidHandle, info: DeviceInfo):
    """The device's parsed report descriptor; a refusal names the device."""
    data = handle.report_descriptor()  # its errors name the device already
    try:
        return parse_descriptor(data)
    except InputError as exc:
        raise InputError(f"HID device {info.ids} ({info.product or 'no name'}): {exc}") from exc
