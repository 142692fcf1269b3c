"""HID devices: find them, open them, drain their reports, and say what they are.

Owns the backend seam (`HidBackend` → `HidHandle`), the hidapi backend, a
`FakeBackend` that serves a stored descriptor and queued reports on a fake
clock (tests and benches; this project's CI has no HID devices and no uhid),
the 3Dconnexion model table and its decoder (the descriptor, clamped), and
`recognise`, which tells a 3D mouse from a joystick or gamepad, and a device
that cannot be opened (a permission to fix) from one whose descriptor is
refused (no permission will help).

hidapi (cython-hidapi): on Linux its `hidraw` module, which reads
``/dev/hidraw*`` and leaves the kernel driver bound (the desktop keeps working
and nothing is detached); elsewhere its `hid` module. Reads are non-blocking.
"""

from __future__ import annotations

import sys
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from driver.errors import InputError
from driver.input.config import InputConfig
from driver.input.hid import (
    CONTROLLER_APPLICATIONS,
    MAX_REPORT_BYTES,
    Descriptor,
    parse_descriptor,
)
from driver.input.mapping import binding_of

VENDOR_LOGITECH_3DCONNEXION = 0x046D  # older 3Dconnexion devices ship under Logitech's id
VENDOR_3DCONNEXION = 0x256F
SPACEMOUSE_FULL_SCALE = 350  # logical range of every 3Dconnexion axis: ±350
SPACEMOUSE_AXES = ("x", "y", "z", "rx", "ry", "rz")
# (vendor, product) → model name. Pro-style models have the many-button layout.
SPACEMICE = {
    (0x046D, 0xC603): "SpaceMouse Plus XT",
    (0x046D, 0xC605): "CadMan",
    (0x046D, 0xC606): "SpaceMouse Classic",
    (0x046D, 0xC621): "SpaceBall 5000",
    (0x046D, 0xC623): "SpaceTraveler",
    (0x046D, 0xC625): "SpacePilot",
    (0x046D, 0xC626): "SpaceNavigator",
    (0x046D, 0xC627): "SpaceExplorer",
    (0x046D, 0xC628): "SpaceNavigator for Notebooks",
    (0x046D, 0xC629): "SpacePilot Pro",
    (0x046D, 0xC62B): "SpaceMouse Pro",
    (0x256F, 0xC62E): "SpaceMouse Wireless (cable)",
    (0x256F, 0xC62F): "SpaceMouse Wireless (receiver)",
    (0x256F, 0xC631): "SpaceMouse Pro Wireless (cable)",
    (0x256F, 0xC632): "SpaceMouse Pro Wireless (receiver)",
    (0x256F, 0xC633): "SpaceMouse Enterprise",
    (0x256F, 0xC635): "SpaceMouse Compact",
    (0x256F, 0xC636): "SpaceMouse Module",
    (0x256F, 0xC652): "3Dconnexion Universal Receiver",
}
PRO_LAYOUT = {(0x046D, 0xC62B), (0x256F, 0xC631), (0x256F, 0xC632), (0x256F, 0xC633),
              (0x046D, 0xC629)}
# What one read asks for until the descriptor is parsed (then: its longest input report):
# the longest report the parser accepts, plus its id. A report longer than a read is cut
# short by hidraw (a DualShock 4 over Bluetooth sends 78 bytes, more than a USB packet).
MAX_READ_BYTES = MAX_REPORT_BYTES + 1
MAX_REPORTS_PER_DRAIN = 1024  # a runaway device must not stall the tick


@dataclass(frozen=True)
class DeviceInfo:
    path: bytes
    vendor_id: int
    product_id: int
    product: str = ""
    manufacturer: str = ""
    usage_page: int = 0
    usage: int = 0
    interface: int = -1

    @property
    def ids(self) -> str:
        return f"{self.vendor_id:04x}:{self.product_id:04x}"


@dataclass(frozen=True)
class Recognised:
    kind: str  # "spacemouse" | "joystick" | "other"
    model: str
    axes: tuple[str, ...] = ()
    buttons: int = 0
    problem: str = ""  # why the device could not be used, if it could not
    denied: bool = False  # the problem is opening it (on Linux: the udev rule), not its descriptor
    estop: str = ""  # the default e-stop binding, e.g. "button10"
    notes: tuple[str, ...] = ()  # what its descriptor declares that is skipped (Descriptor.notes)


def spacemouse_model(info: DeviceInfo) -> str | None:
    key = (info.vendor_id, info.product_id)
    if key in SPACEMICE:
        return SPACEMICE[key]
    if info.vendor_id == VENDOR_3DCONNEXION:
        return f"3Dconnexion device {info.ids} (unknown model, assuming the combined layout)"
    return None


def spacemouse_decoder(descriptor: Descriptor, ids: str) -> Callable[[bytes], dict | None]:
    """A 3D mouse's reports → its six axes, clamped to ±350, and its buttons; None otherwise.

    Read through the device's own report descriptor, as every HID device is: the split
    layout (id 1 = x y z, id 2 = rx ry rz), the combined one (id 1 = all six) and the
    button report are what the device declares, and the padding after its buttons is
    not read as more buttons. Only axes and buttons are decoded (a filtered plan, so a
    report costs what the fixed layout cost); reports with neither (battery, LEDs,
    vendor) give None. Axes are clamped to ±350, the range every model is scaled to.
    """
    missing = [a for a in SPACEMOUSE_AXES if a not in descriptor.axes]
    if missing:
        raise InputError(f"3D mouse {ids}: its report descriptor declares no "
                         f"{', '.join(missing)} axis (it has "
                         f"{', '.join(descriptor.names) or 'no input fields'}); it cannot be "
                         f"read as a 3D mouse, try --input joystick:{ids}")
    decode = descriptor.decoder(lambda n: n in SPACEMOUSE_AXES or n.startswith("button"))
    lo, hi = -SPACEMOUSE_FULL_SCALE, SPACEMOUSE_FULL_SCALE

    def read(report: bytes) -> dict | None:
        values = decode(report)
        if not values:
            return None
        for key, value in values.items():
            if value is not None and key[0] != "b" and not lo <= value <= hi:
                values[key] = lo if value < lo else hi
        return values

    return read


class HidHandle:
    """An open device. `read` never blocks: it returns b"" when nothing is pending.

    `read_size` is what one read asks for; set it to the descriptor's longest
    input report once that is known.
    """

    read_size = MAX_READ_BYTES

    def read(self) -> bytes:
        raise NotImplementedError

    def report_descriptor(self) -> bytes:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def drain(self) -> list[bytes]:
        """Every report pending now: a reader that takes one per tick builds lag."""
        out: list[bytes] = []
        while len(out) < MAX_REPORTS_PER_DRAIN:
            report = self.read()
            if not report:
                break
            out.append(report)
        return out


class HidBackend:
    def enumerate(self) -> list[DeviceInfo]:
        raise NotImplementedError

    def open(self, info: DeviceInfo) -> HidHandle:
        raise NotImplementedError


class HidapiHandle(HidHandle):
    def __init__(self, device, info: DeviceInfo):
        self._dev, self.info = device, info

    def read(self) -> bytes:
        try:
            return bytes(self._dev.read(self.read_size))
        except (OSError, ValueError) as exc:
            raise InputError(f"HID device {self.info.ids} at {self.info.path.decode(errors='replace')} "
                             f"stopped answering ({exc}); was it unplugged?") from exc

    def report_descriptor(self) -> bytes:
        try:
            return bytes(self._dev.get_report_descriptor())
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read the report descriptor of HID device {self.info.ids} "
                             f"({exc})") from exc

    def close(self) -> None:
        if self._dev is not None:
            self._dev.close()
            self._dev = None


class HidapiBackend(HidBackend):
    def __init__(self):
        # hidraw on Linux: no kernel driver detach, sees every hidraw node.
        name = "hidraw" if sys.platform.startswith("linux") else "hid"
        try:
            self._hid = __import__(name)
        except ImportError as exc:
            raise InputError(f"the hidapi package is missing its {name!r} module ({exc}); "
                             "install it with: pip install hidapi") from exc

    def enumerate(self) -> list[DeviceInfo]:
        return [DeviceInfo(path=d["path"], vendor_id=d["vendor_id"], product_id=d["product_id"],
                           product=d.get("product_string") or "",
                           manufacturer=d.get("manufacturer_string") or "",
                           usage_page=d.get("usage_page", 0), usage=d.get("usage", 0),
                           interface=d.get("interface_number", -1))
                for d in self._hid.enumerate()]

    def open(self, info: DeviceInfo) -> HidHandle:
        dev = self._hid.device()
        try:
            dev.open_path(info.path)
        except OSError as exc:
            raise InputError(
                f"cannot open HID device {info.ids} at {info.path.decode(errors='replace')} "
                f"({exc}); on Linux, install the udev rule `spatialkey devices` prints, "
                "then unplug and replug the device") from exc
        dev.set_nonblocking(1)
        return HidapiHandle(dev, info)


class FakeClock:
    """Simulated monotonic time for the fake backend, advanced by hand."""

    def __init__(self, now_s: float = 0.0):
        self.now_s = now_s

    def __call__(self) -> float:
        return self.now_s

    def tick(self, dt_s: float = 0.01) -> float:
        self.now_s += dt_s
        return self.now_s


class FakeHandle(HidHandle):
    def __init__(self, device: FakeDevice):
        self._device = device

    def read(self) -> bytes:
        d = self._device
        if d.unplugged:
            raise InputError(f"HID device {d.info.ids} stopped answering (unplugged)")
        if d.queue and d.queue[0][0] <= d.clock():
            return d.queue.popleft()[1][:self.read_size]  # as hidraw: the rest is lost
        return b""

    def report_descriptor(self) -> bytes:
        return self._device.descriptor

    def close(self) -> None:
        self._device.open_handles -= 1


class FakeDevice:
    """A stored descriptor and reports queued to arrive at given (fake) times."""

    def __init__(self, info: DeviceInfo, descriptor: bytes, clock: Callable[[], float]):
        self.info, self.descriptor, self.clock = info, bytes(descriptor), clock
        self.queue: deque[tuple[float, bytes]] = deque()
        self.unplugged = False
        self.denied = False  # open fails as it does without permission on /dev/hidraw*
        self.open_handles = 0

    def send(self, report: bytes, at_s: float | None = None) -> None:
        """Queue a report arriving at `at_s` (default: now)."""
        self.queue.append((self.clock() if at_s is None else at_s, bytes(report)))


class FakeBackend(HidBackend):
    def __init__(self, devices: list[FakeDevice] | None = None):
        self.devices = list(devices or [])

    def enumerate(self) -> list[DeviceInfo]:
        return [d.info for d in self.devices]

    def open(self, info: DeviceInfo) -> HidHandle:
        device = next((d for d in self.devices if d.info == info), None)
        if device is None or device.denied:
            reason = "no such device" if device is None else "permission denied"
            raise InputError(f"cannot open HID device {info.ids} ({reason}); on Linux, install "
                             "the udev rule `spatialkey devices` prints, then replug the device")
        device.open_handles += 1
        return FakeHandle(device)


def _sony_bluetooth_full_report(report: bytes) -> bytes:
    # A DualShock 4 over Bluetooth, once switched to full reports (the kernel's
    # hid-playstation does this on connect), sends only vendor report 0x11, whose bytes
    # 3..11 are report 1's payload (sticks, hat, buttons, triggers). hid-tools builds its
    # emulated report the same way (hidtools/device/sony_gamepad.py).
    return bytes([1]) + report[3:12] if report[:1] == b"\x11" and len(report) >= 12 else report


# (vendor, product) → report rewrite applied before the descriptor decodes a report.
REPORT_QUIRKS: dict[tuple[int, int], Callable[[bytes], bytes]] = {
    (0x054C, 0x05C4): _sony_bluetooth_full_report,  # DualShock 4
    (0x054C, 0x09CC): _sony_bluetooth_full_report,  # DualShock 4, second revision
}


def recognise(info: DeviceInfo, backend: HidBackend) -> Recognised:
    """What a device is: a known 3D mouse by id, else whatever its descriptor declares.

    The device is opened even when its ids suffice, so a missing permission
    shows up here rather than at the start of a performance.
    """
    model = spacemouse_model(info)
    kind, name = ("spacemouse" if model else "other"), model or info.product or "HID device"
    try:
        handle = backend.open(info)
    except InputError as exc:
        return Recognised(kind, name, problem=str(exc), denied=True)
    try:
        # Opened, so permission is not the problem, whatever the descriptor holds.
        descriptor = parse_descriptor(handle.report_descriptor())
        if model is not None:
            spacemouse_decoder(descriptor, info.ids)  # refuses a 3D mouse without its axes
    except InputError as exc:
        return Recognised(kind, name, problem=str(exc))
    finally:
        handle.close()
    if model is not None:
        defaults = "spacemouse-pro" if (info.vendor_id, info.product_id) in PRO_LAYOUT \
            else "spacemouse"
        return Recognised("spacemouse", model, SPACEMOUSE_AXES, len(descriptor.buttons),
                          estop=_default_estop(defaults, None), notes=descriptor.notes)
    return describe(descriptor, info.product)


def describe(descriptor: Descriptor, product: str = "") -> Recognised:
    kinds = [CONTROLLER_APPLICATIONS[a] for a in descriptor.applications
             if a in CONTROLLER_APPLICATIONS]
    if not kinds or not descriptor.axes:
        return Recognised("other", product or "HID device", notes=descriptor.notes)
    return Recognised("joystick", product or kinds[0], descriptor.axes, len(descriptor.buttons),
                      estop=_default_estop("joystick", [int(b[6:]) for b in descriptor.buttons]),
                      notes=descriptor.notes)


def _default_estop(kind: str, buttons: list[int] | None) -> str:
    return binding_of(InputConfig().settings_for(kind, None, buttons), "estop")
