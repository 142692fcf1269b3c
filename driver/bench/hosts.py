"""Figures on several hosts over Zenoh: a remote cursor sample → the first byte of the
SYNC_WRITE computed from it, beside a HID report's (`driver.bench.loop`) in the same run;
an e-stop put by another process → the packet that turns the last servo's torque off on
the wire (the stop's one SYNC_WRITE of Torque Enable 0), and → the last servo's own
torque-off write that confirms it; the
loop's rate with 1000 cursor samples a second arriving; and the start skew of a cue
across four ``show`` processes (a master and three followers, `driver.hosts.cues`; two
followers in a quick run), from each figure's published cursor path fitted onto the
master's.

The rig is `driver.bench.loop`'s: six XL430 on a simulated 1 Mbps bus (the wiretapped
simulator logs each request's wire start), a feedback read every 4th tick. The other
host is another process on this machine (plain ``zenoh``, none of spatialkey's code),
on loopback only: the bench's session listens on a free tcp/127.0.0.1 port, the client
connects to it, multicast scouting off. The client stamps each put with
``time.monotonic`` just before it, the clock the simulator's wire log and the loop keep.

Cursor latency runs at ``--rate max`` with the source's speed limit lifted, each sample
a cursor far from the last, so the tick whose poll took it writes goals computed from it
(as `driver.bench.osc`). The e-stop runs at 100 Hz, perform's default, where the loop
sleeps most of each period: the e-stop cuts that sleep short (`driver.zenoh.estop`); the
same trials with a plain sleep, waiting out the tick, are the baseline. The profile's
``on_fault`` is torque_off here, so the stop sends one sync write of torque off to
every servo, then a confirmed torque-off write to each (`ServoBus.set_torque`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from driver.profile import Profile

NAME = "hosts"
TITLE = ("Zenoh: remote cursor → SYNC_WRITE on the wire, beside HID; e-stop → torque off; "
         "cue skew across processes; 1000 samples a second")

LATENCY_EVERY_S = 0.0137  # as the HID reports of driver.bench.loop: unrelated to any tick
SUSTAINED_EVERY_S = 0.001
ESTOP_RATE_HZ = 100.0
ESTOP_AFTER_S = 0.1  # an e-stop's put after its run's first tick (and up to 50 ms more)
INST_WRITE = 0x03
FIGURE = "bench"

#: The cursor client (`driver.bench._remote`'s): ready, then a line on stdin and a start
#: delay, puts a far cursor every PERIOD for SPAN seconds, then prints the monotonic time
#: of each put as JSON. As the OSC bench's client: the payloads are built before and it
#: sleeps to each put, so it times the put, and takes no core from the loop by spinning.
_CURSOR_CLIENT = """
import json, sys, time, zenoh
config, key, delay_s, period_s, span_s = sys.argv[1], sys.argv[2], *map(float, sys.argv[3:6])
session = zenoh.open(zenoh.Config.from_file(config))
pub = session.declare_publisher(key, express=True)
print("ready", flush=True)
sys.stdin.readline()  # the loop's first poll
time.sleep(delay_s)
far = [json.dumps({"cursor": [v, -v, v / 2]}) for v in (-0.8, 0.8)]
sent, start = [], time.monotonic()
for k in range(int(span_s / period_s)):
    if (left := start + k * period_s - time.monotonic()) > 0:
        time.sleep(left)
    sent.append(time.monotonic())
    pub.put(far[k % 2])
print(json.dumps(sent), flush=True)
session.close()
"""
#: The e-stop client: for each line "DELAY" on stdin (put there at a run's first tick),
#: waits DELAY seconds, puts an e-stop on spatialkey/estop and prints the monotonic time
#: just before the put.
_ESTOP_CLIENT = """
import sys, time, zenoh
session = zenoh.open(zenoh.Config.from_file(sys.argv[1]))
print("ready", flush=True)
for line in sys.stdin:
    time.sleep(float(line))
    at = time.monotonic()
    session.put("spatialkey/estop", '{"from": "bench"}')
    print(repr(at), flush=True)
session.close()
"""


def _configs(folder: Path) -> tuple[str, str]:
    """(the bench's config: listening on a free loopback port, the clients': connecting
    to it, each listening on a loopback port of its own); loopback only, multicast
    scouting off, gossip over those links so the clients (the show's processes) mesh."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    paths = []
    for name, listen, connect in (("figure", port, []), ("client", 0, [port])):
        config = {"mode": "peer", "listen": {"endpoints": [f"tcp/127.0.0.1:{listen}"]},
                  "connect": {"endpoints": [f"tcp/127.0.0.1:{p}" for p in connect]},
                  "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}}}
        path = folder / f"{name}.json5"
        path.write_text(json.dumps(config))
        paths.append(str(path))
    return paths[0], paths[1]


def _zenoh_run(profile: Profile, keys, configs: tuple[str, str], span_s: float,
               period_s: float | None, sim=None) -> dict:
    """One --rate max run with the zenoh source (on the wiretapped simulator `sim`, if
    given); a client puts every `period_s` (None: no client). The loop rate, and with a
    client its samples' latencies and loss."""
    from driver.bench._remote import DELAY_S, remote_run
    from driver.input import open_source
    from driver.session import input_config
    from driver.zenoh import hosts, wire

    config = dataclasses.replace(input_config(profile), figure=FIGURE, stale_after_s=0.0,
                                 tables={"zenoh": {"speed_box_per_s": 100.0}})
    hosts.configure(configs[0])
    try:
        with open_source("zenoh", config) as zsource:
            client = None if period_s is None else [
                sys.executable, "-c", _CURSOR_CLIENT, configs[1],
                wire.key(FIGURE, wire.CURSOR), str(DELAY_S), str(period_s), str(span_s)]
            return remote_run(profile, keys, zsource, "samples", client, span_s, sim=sim)
    finally:
        hosts.configure(None)


def _estop_trials(profile: Profile, keys, configs: tuple[str, str], trials: int,
                  cut_short: bool) -> list[tuple[float, float]]:
    """Runs at ESTOP_RATE_HZ, each stopped by an e-stop the client puts at a random moment;
    the time from its put to the wire start of the packet that turned the last servo's
    torque off (the sync write of torque off; without one, the last servo's own write),
    and to the last servo's own torque-off write (its confirmation), in ms."""
    from driver.bench._remote import Polled
    from driver.bench.loop import INST_SYNC_WRITE, tapped_rig
    from driver.hosts.run import with_estops
    from driver.input import open_source
    from driver.live import Layer, LiveLoop
    from driver.protocols import get_protocol
    from driver.session import input_config
    from driver.zenoh import hosts
    from driver.zenoh.estop import EstopWatch

    torque_at = get_protocol("dynamixel2").table["torque_enable"].address
    rng = np.random.default_rng(23)
    out = []
    client = subprocess.Popen([sys.executable, "-c", _ESTOP_CLIENT, configs[1]],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert client.stdout is not None and client.stdin is not None
        stdin = client.stdin
        if client.stdout.readline().strip() != "ready":
            raise RuntimeError("the e-stop client did not start")
        with hosts.open_host(configs[0]) as host, tapped_rig(profile) as (sim, bus):
            _linked(host.session)
            for _ in range(trials):
                watch = EstopWatch(host.session, FIGURE)
                delay = f"{ESTOP_AFTER_S + rng.uniform(0.0, 0.05):.4f}\n"

                def put(delay=delay) -> None:  # at the loop's first poll: it runs
                    stdin.write(delay)
                    stdin.flush()

                try:
                    with open_source("figure8", input_config(profile)) as fig8:
                        polled = Polled(fig8, None, put)
                        loop = LiveLoop(profile, bus, [Layer("bench", keys, "bench",
                                                             with_estops(watch, [polled])[0],
                                                             "figure8")],
                                        rate_hz=ESTOP_RATE_HZ, duration_s=5.0, feedback_every=4,
                                        sleep=watch.sleep if cut_short else time.sleep)
                        sim.packets()
                        result = loop.run()
                    put_s = float(client.stdout.readline())
                finally:
                    watch.close()
                packets = [p for p in sim.packets() if p[1] > put_s]
                writes = [t for inst, t, *_ in packets if inst == INST_WRITE]
                at_once = [t for inst, t, _, _, params in packets if inst == INST_SYNC_WRITE
                           and params[0] | params[1] << 8 == torque_at]
                if result.event == "estop" and writes:
                    off_s = min(at_once) if at_once else max(writes)
                    out.append(((off_s - put_s) * 1e3, (max(writes) - put_s) * 1e3))
    finally:
        if client.stdin is not None:
            client.stdin.close()
        client.wait(timeout=30)
    return out


def _linked(session, timeout_s: float = 30.0) -> None:
    """Returns once `session` has a link to another peer (the client's), within `timeout_s`."""
    end_s = time.monotonic() + timeout_s
    while not list(session.info.peers_zid()):
        if time.monotonic() > end_s:
            raise RuntimeError(f"the e-stop client did not link up within {timeout_s:g} s")
        time.sleep(0.01)


def _estop_profile(folder: Path):
    """`driver.bench.loop`'s six-servo rig with on_fault = torque_off."""
    from driver.bench.loop import _profile
    from driver.profile import load_profile

    six = _profile(folder, 6)
    text = six.path.read_text().replace("[safety]\n", '[safety]\non_fault = "torque_off"\n', 1)
    path = folder / "estop.toml"
    path.write_text(text)
    return load_profile(path)


def _record_take(profile: Profile, keys_path: Path, take: Path, duration_s: float = 1.0) -> None:
    """What ``perform PROFILE KEYS --sim --input figure8 --duration 1 --record TAKE`` records
    (a 100 Hz run, its recording header), run in this process on a simulated bus."""
    from driver.bus import RigBus
    from driver.input import open_source
    from driver.live import Layer, LiveLoop
    from driver.recorders import Recorder
    from driver.session import input_config, layer_name, recording_header
    from sim import SimulatedBus
    from spatialkey import KeyframeSet
    from spatialkey.performance import PerformanceWriter

    servos = {s.id: s.model for s in profile.servos}
    keys = KeyframeSet.load(keys_path)
    with SimulatedBus("dynamixel2", servos, baudrate=1_000_000, name="body") as sim, \
            RigBus(profile.with_ports({"body": sim.port})) as bus, \
            open_source("figure8", input_config(profile)) as fig8:
        layers = [Layer(layer_name(str(keys_path), []), keys, str(keys_path), fig8, "figure8")]
        header = recording_header(profile, layers, 100.0)
        result = LiveLoop(profile, bus, layers, rate_hz=100.0, duration_s=duration_s,
                          observers=[Recorder(PerformanceWriter(take, header))]).run()
    if result.event != "exit":
        raise RuntimeError(f"the show's take could not be recorded: {result.message}")


SKEW_FIGURES = 4
SKEW_FIGURES_QUICK = 3  # a master and two followers: still a GO to several


def _cue_skew(folder: Path, configs: tuple[str, str], n_figures: int = SKEW_FIGURES) -> dict:
    """A show of `n_figures` figures on as many processes (a master and followers, each
    ``show --sim`` of its own figure, 100 Hz): a GO on the master, and each follower's
    cursor path fitted onto the master's (0.1 ms steps): their skews, in ms."""
    import threading

    from driver.bench.loop import _keys, _profile
    from driver.zenoh import hosts

    six = _profile(folder, 6)
    _keys(six).save(folder / "keys.json")
    _record_take(six, folder / "keys.json", folder / "take.jsonl")
    names = [f"f{k + 1}" for k in range(n_figures)]
    figures = "".join(f'[[figure]]\nname = "{n}"\nprofile = "{six.path.name}"\n'
                      f'keys = ["keys.json"]\n\n' for n in names)
    takes = ", ".join(f'{n} = ["take.jsonl"]' for n in names)
    show = folder / "skew.toml"
    show.write_text(f'name = "skew"\nramp_s = 5.0\n\n{figures}[[cue]]\nname = "go"\n'
                    f"takes_by_figure = {{ {takes} }}\n")
    cursors: dict[str, list[tuple[float, list[float]]]] = {n: [] for n in names}
    lock = threading.Lock()

    def on_joints(sample) -> None:
        got = json.loads(sample.payload.to_bytes())
        with lock:
            cursors[str(sample.key_expr).split("/")[1]].append((got["time"], got["cursors"][0]))

    procs = []
    with hosts.open_host(configs[0]) as host:
        sub = host.session.declare_subscriber("spatialkey/*/joints", on_joints)
        try:
            for k, name in enumerate(names):
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "driver.cli", "show", str(show), "--sim", "--figure",
                     name, *(["--input", "zenoh"] if k == 0 else ["--follow"]), "--status",
                     "off", "--priority", "normal", "--zenoh", configs[1]],
                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
            end_s = time.monotonic() + 120
            while not all(cursors.values()):
                if time.monotonic() > end_s or any(p.poll() is not None for p in procs):
                    raise RuntimeError("the show's processes did not all start")
                time.sleep(0.05)
            time.sleep(1.0)  # the master's GO subscription known here
            with lock:
                for c in cursors.values():
                    c.clear()
            host.session.put(f"spatialkey/{six.name}/action/go", "{}")
            for p in procs:
                p.communicate(timeout=120)
        finally:
            sub.undeclare()
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.communicate()
    paths = {n: (np.array([t for t, _ in c]), np.array([v for _, v in c]))
             for n, c in cursors.items()}
    skews = [_shift_s(paths[names[0]], paths[n]) * 1e3 for n in names[1:]]
    return {"skew_figures": n_figures, "skew_ms": skews,
            "skew_max_ms": float(max(abs(s) for s in skews))}


def _shift_s(a, b) -> float:
    """How much later path `b` (times, cursors) follows `a`: the shift, 0.1 ms steps
    within ±50 ms, that best fits b's samples onto a's interpolated, while a moves."""
    ta, ca = a
    tb, cb = b
    moving = np.abs(np.gradient(ca[:, 0])) > 1e-4
    lo, hi = ta[moving].min() + 0.05, ta[moving].max() - 0.05
    use = (tb > lo) & (tb < hi)
    shifts = np.arange(-0.05, 0.05, 0.0001)
    errors = [sum(np.mean((cb[use, k] - np.interp(tb[use] - d, ta, ca[:, k])) ** 2)
                  for k in range(3)) for d in shifts]
    return float(shifts[int(np.argmin(errors))])


def run(quick: bool = False) -> dict:
    from driver.bench._remote import beside_hid, sustained
    from driver.bench._wiretap import TappedBus
    from driver.bench.loop import _keys, _percentiles, _profile, _run_max

    span_s, repeats, trials = (1.0, 1, 12) if quick else (2.0, 3, 40)
    load_before = os.getloadavg()[0]
    runs: dict[str, list[dict]] = {"hid": [], "zenoh": [], "idle": [], "busy": []}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        configs = _configs(folder)
        six = _profile(folder, 6)
        keys = _keys(six)
        with TappedBus("dynamixel2", {s.id: s.model for s in six.servos},
                       baudrate=1_000_000, name="body") as sim:  # one simulator for every run
            for _ in range(repeats):  # interleaved: a busy spell hits every configuration
                runs["hid"].append(_run_max(six, keys, span_s, with_input=True, sim=sim))
                runs["zenoh"].append(_zenoh_run(six, keys, configs, span_s, LATENCY_EVERY_S,
                                                sim))
                runs["idle"].append(_zenoh_run(six, keys, configs, span_s, None, sim))
                runs["busy"].append(_zenoh_run(six, keys, configs, span_s, SUSTAINED_EVERY_S,
                                               sim))
        stop_profile = _estop_profile(folder)
        estop = _estop_trials(stop_profile, keys, configs, trials, cut_short=True)
        waited = _estop_trials(stop_profile, keys, configs, max(4, trials // 4),
                               cut_short=False)
        (folder / "skew").mkdir()
        skew = _cue_skew(folder / "skew", configs,
                         SKEW_FIGURES_QUICK if quick else SKEW_FIGURES)
    out: dict = {"repeats": repeats, "load_avg_before": load_before,
                 "load_avg_after": os.getloadavg()[0]}
    beside_hid(out, runs, "zenoh", "zenoh_samples")
    # Not lost: a newer sample came before the poll took it (the newest only is kept).
    sustained(out, runs, "sustained_superseded")
    out["estop_trials"], out["estop_stopped"] = trials, len(estop)
    for q, value in zip(("p50", "p90", "p99"), _percentiles([t for t, _ in estop]),
                        strict=True):
        out[f"estop_{q}_ms"] = value
    out["estop_confirmed_p50_ms"], _, out["estop_confirmed_p99_ms"] = _percentiles(
        [t for _, t in estop])
    out["estop_waited_p50_ms"], _, out["estop_waited_p99_ms"] = _percentiles(
        [t for t, _ in waited])
    out.update(skew)
    return out


def headline(f: dict):
    from driver.bench import Headline, at_least, at_most, detail
    from driver.bench._remote import latency_details

    return [
        Headline("Zenoh cursor sample → its SYNC_WRITE on the wire, p99, --rate max",
                 f["zenoh_p99_ms"], "ms", baseline=f["hid_p99_ms"],
                 baseline_name="a HID report's", ratio=f["p99_over_hid_ms"],
                 ratio_name="ms over HID's",
                 goal=at_most(1.0, on="ratio", source="a performer on another host as quick "
                                                      "as a device on this one"),
                 details=latency_details(f, "zenoh", "Zenoh", "zenoh_samples", "samples")),
        Headline(f"e-stop put on another process → last servo's torque off on the wire, "
                 f"p99, {ESTOP_RATE_HZ:g} Hz", f["estop_p99_ms"], "ms",
                 baseline=f["estop_waited_p99_ms"], baseline_name="waiting out the tick",
                 goal=at_most(5.0, source="every figure stopped within 5 ms"),
                 details=[detail("p50 / p90 / p99",
                                 f"{f['estop_p50_ms']:.2f} / {f['estop_p90_ms']:.2f} / "
                                 f"{f['estop_p99_ms']:.2f} ms ({f['estop_stopped']} of "
                                 f"{f['estop_trials']} runs stopped)"),
                          detail("to the last servo's own write confirming it, p50 / p99",
                                 f"{f['estop_confirmed_p50_ms']:.2f} / "
                                 f"{f['estop_confirmed_p99_ms']:.2f} ms"),
                          detail("waiting out the tick, p50 / p99",
                                 f"{f['estop_waited_p50_ms']:.2f} / "
                                 f"{f['estop_waited_p99_ms']:.2f} ms")]),
        Headline("e-stops that stopped their run", f["estop_stopped"], "",
                 baseline=f["estop_trials"], baseline_name="put",
                 goal=at_least(f["estop_trials"], source="every e-stop honoured")),
        Headline(f"cue start skew of {f['skew_figures']} figures on as many processes, the "
                 "largest", f["skew_max_ms"], "ms",
                 goal=at_most(2.0, source="figures on different hosts start together"),
                 details=[detail("each follower after the master",
                                 " / ".join(f"{s:+.1f}" for s in f["skew_ms"]) + " ms")]),
        Headline("loop rate with 1000 Zenoh samples a second", f["sustained_rate_hz"], "Hz",
                 baseline=f["idle_rate_hz"], baseline_name="with none",
                 ratio=f["ratio"], ratio_name="of it",
                 goal=at_least(0.95, on="ratio", source="a busy sender does not slow the loop"),
                 details=[detail("interval jitter p99, with / without",
                                 f"{f['sustained_jitter_p99_ms']:.2f} / "
                                 f"{f['idle_jitter_p99_ms']:.2f} ms"),
                          detail("samples sent / superseded by a newer one / dropped as bad",
                                 f"{f['sustained_sent']} / {f['sustained_superseded']} / "
                                 f"{f['sustained_dropped']}"),
                          detail("load average, before / after",
                                 f"{f['load_avg_before']:.1f} / {f['load_avg_after']:.1f}")]),
    ]
