"""A full `spatialkey scan` of one port: all four protocols, every baud rate each is
searched at (Dynamixel 2.0: 7 rates by broadcast ping; Protocol 1.0, Feetech STS and
SCS: every id at each rate their SDK can drive), with three STS servos on the line at
different ids and rates (the 1.0 and SCS searches hear them too, framed alike, and
leave them to the STS search). And a Protocol 1.0 line as it comes out of the bag, an
AX-12A at 1 Mbps and an MX-28 at 57 600 (their factory rates), scanned for 1.0 alone:
the ids swept one by one, since in 1.0 every servo answers a broadcast PING at once.

The baseline is what the vendor SDKs' own calls would take for the same search, from
their own timeouts (computed, not run: it would take minutes): DynamixelSDK's
``broadcastPing`` waits 252 replies' wire time + 3 ms per id + 16 ms at each rate, and
a ``ping`` of an absent id (dynamixel_sdk 1.0 and scservo_sdk alike) waits out its packet
timeout, 2 × 16 ms (the latency timer it assumes) + 2 ms + the reply's wire time.
`ratio` = baseline / measured. A real adapter's latency timer adds only twice itself
per rate (the sweep windows are the wire's, a reply seen late still counts).
"""

from __future__ import annotations

NAME = "scan"
TITLE = "Full scan of one port (all four protocols, all rates) vs the SDKs' own timeouts"
SDK_LATENCY_MS = 16.0  # the SDKs' LATENCY_TIMER


def sdk_estimate_s(pairs) -> float:
    total_ms = 0.0
    for protocol, baud in pairs:
        byte_ms = 10_000.0 / baud
        if protocol == "dynamixel2":
            total_ms += 252 * 14 * byte_ms + 3.0 * 252 + 16.0
        else:
            total_ms += 254 * (6 * byte_ms + 2 * SDK_LATENCY_MS + 2.0)
    return total_ms / 1000.0


def run(quick: bool = False) -> dict:
    from driver.bringup.scan import plan, scan
    from sim import SimulatedBus

    protocols = ["feetech-sts"] if quick else None
    bauds = [1_000_000, 500_000] if quick else None
    with SimulatedBus("feetech-sts", {1: "STS3215", 6: "STS3215", 200: "STS3215"}) as sts:
        sts.poke(6, "baud_rate", 1)  # 500 kbps
        sts.poke(200, "baud_rate", 7)  # 38 400
        report = scan([sts.port], protocols, bauds)
    tried = [(p, b) for _, p, b in report.tried]
    skipped = [pb for pb in plan(protocols, bauds) if pb not in tried]
    baseline_s = sdk_estimate_s(tried)
    # Out of the bag: both at id 1, each at its own model's factory rate.
    dxl1_bauds = [1_000_000, 57_600] if quick else None
    with SimulatedBus("dynamixel1", [(1, "AX-12A"), (1, "MX-28")], factory=True) as line:
        dxl1 = scan([line.port], ["dynamixel1"], dxl1_bauds)
    dxl1_tried = [(p, b) for _, p, b in dxl1.tried]
    dxl1_baseline_s = sdk_estimate_s(dxl1_tried)
    return {
        "rates_searched": len(tried),
        "rates_skipped": len(skipped),
        "servos_found": len(report.found),
        "scan_s": report.elapsed_s,
        "sdk_calls_estimate_s": baseline_s,
        "ratio": baseline_s / report.elapsed_s,
        "dxl1_rates_searched": len(dxl1_tried),
        "dxl1_servos_found": len(dxl1.found),
        "dxl1_scan_s": dxl1.elapsed_s,
        "dxl1_sdk_calls_estimate_s": dxl1_baseline_s,
        "dxl1_ratio": dxl1_baseline_s / dxl1.elapsed_s,
    }


def headline(f: dict):
    from driver.bench import Headline, detail

    return [
        Headline(
            "full scan of one port, all four protocols, all rates", f["scan_s"], "s",
            baseline=f["sdk_calls_estimate_s"],
            baseline_name="the SDKs' own calls, from their timeouts",
            ratio=f["ratio"], ratio_name="× faster than the baseline",
            details=[
                detail("rates searched / skipped", f"{f['rates_searched']} / {f['rates_skipped']}"),
                detail("servos found (3 on the line)", f["servos_found"]),
            ]),
        Headline(
            "Protocol 1.0 scan, factory AX-12A and MX-28 (ids swept one by one)",
            f["dxl1_scan_s"], "s", baseline=f["dxl1_sdk_calls_estimate_s"],
            baseline_name="dynamixel_sdk's own pings, from their timeouts",
            ratio=f["dxl1_ratio"], ratio_name="× faster than the baseline",
            details=[
                detail("rates searched", f["dxl1_rates_searched"]),
                detail("servos found (2 on the line)", f["dxl1_servos_found"]),
            ]),
    ]
