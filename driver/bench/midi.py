"""MIDI: a message arriving → the cursor updated (framing, the [input.midi] mapping, the
slew and the clamp), per message.

Two ways in: one control change per poll (a fader moved slowly: the whole poll's cost
per message) and a burst of 64 per poll (a fast fader or a flood, framed in one go).
Baselines measured in the same run: one live-loop tick at 100 Hz (10 000 µs, the budget)
and mido parsing the same bytes into messages (`mido.Parser`), which the source does
without.
"""

from __future__ import annotations

import statistics
import time

NAME = "midi"
TITLE = "MIDI: message → cursor, per message"
TICK_BUDGET_US = 10_000.0  # one tick at 100 Hz
BURST = 64
#: A poll with a message in it, as a share of a tick, at most (100 µs: the HID sources' order).
GOAL_RATIO = 0.01


def _messages(n: int) -> list[bytes]:
    return [bytes([0xB0, 7, (i * 5) % 128]) for i in range(n)]


def _message_to_cursor_us(messages: list[bytes], per_poll: int, repeats: int) -> float:
    from driver.input.config import parse_input_config
    from driver.input.sources._midi import MidiSource, midi_table

    config = parse_input_config({"midi": {"x": "cc:1:7", "y": "cc14:1:1", "z": "pitch:1",
                                          "note:10:36": "set_key", "note:10:37": "estop"}},
                                None)
    chunks = [b"".join(messages[i:i + per_poll]) for i in range(0, len(messages), per_poll)]
    best = []
    for _ in range(repeats):
        queue: list[bytes] = []

        def take(now_s: float, queue: list[bytes] = queue) -> list[bytes]:
            out = queue[:]
            queue.clear()
            return out

        source = MidiSource(config, midi_table(config), lambda: 0.0, take, "midi", "bench")
        start = time.perf_counter()
        for i, chunk in enumerate(chunks):
            queue.append(chunk)
            source.poll((i + 1) * 0.01)
        best.append((time.perf_counter() - start) / len(messages) * 1e6)
        assert source.stats["reports"] == len(messages)
    return statistics.median(best)


def _mido_parse_us(messages: list[bytes], repeats: int) -> float:
    import mido

    data = b"".join(messages)
    best = []
    for _ in range(repeats):
        start = time.perf_counter()
        parsed = mido.Parser(data).messages
        best.append((time.perf_counter() - start) / len(messages) * 1e6)
        assert len(parsed) == len(messages)
    return statistics.median(best)


def run(quick: bool = False) -> dict:
    n, repeats = (640, 3) if quick else (6400, 7)
    messages = _messages(n)
    out = {
        "one_per_poll_us": _message_to_cursor_us(messages, 1, repeats),
        "burst_per_message_us": _message_to_cursor_us(messages, BURST, repeats),
        "mido_parse_us": _mido_parse_us(messages, repeats),
        "tick_budget_us": TICK_BUDGET_US,
    }
    out["ratio"] = out["one_per_poll_us"] / TICK_BUDGET_US
    return out


def headline(f: dict):
    from driver.bench import Headline, at_most, detail

    return Headline("MIDI message → cursor, one per poll", f["one_per_poll_us"], "µs",
                    baseline=f["tick_budget_us"], baseline_name="one tick at 100 Hz",
                    ratio=f["ratio"], ratio_name="of a tick", goal=at_most(GOAL_RATIO, "ratio"),
                    details=[detail(f"in a burst of {BURST} per poll, per message",
                                    f["burst_per_message_us"], "µs"),
                             detail("  mido parsing the same bytes, per message",
                                    f["mido_parse_us"], "µs")])
