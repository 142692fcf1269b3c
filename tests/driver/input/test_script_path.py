"""`script_path`, the cursor of a script or a recording as a function of time."""

import tracemalloc

import numpy as np

from driver.input.sources.script import script_path


def _path(n: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.001, 0.02, n))
    return t, rng.normal(size=(n, 3)), rng.integers(0, 4, n)


def test_the_cursor_is_np_interps_to_the_bit_held_before_and_after_the_ends():
    t, xyz, buttons = _path(500)
    at = script_path(t, xyz, buttons)
    rng = np.random.default_rng(2)
    times = np.r_[rng.uniform(t[0] - 1, t[-1] + 1, 2000), t, t[0] - 1e-9, t[-1] + 5.0]
    for t_s in times:
        cursor, pressed = at(float(t_s))
        expected = [np.interp(t_s, t, xyz[:, i]) for i in range(3)]
        np.testing.assert_array_equal(cursor, expected)
        index = np.searchsorted(t, t_s, side="right") - 1
        assert pressed == (int(buttons[index]) if index >= 0 else 0)
    np.testing.assert_array_equal(at(-1.0)[0], xyz[0])
    np.testing.assert_array_equal(at(t[-1] + 1.0)[0], xyz[-1])


def test_a_single_sample_is_held_at_every_time():
    at = script_path(np.array([0.5]), np.array([[1.0, 2.0, 3.0]]), np.array([2]))
    assert at(0.0)[0].tolist() == [1.0, 2.0, 3.0] and at(0.0)[1] == 0
    assert at(9.0)[0].tolist() == [1.0, 2.0, 3.0] and at(9.0)[1] == 2


def test_a_call_copies_nothing_the_size_of_the_recording():
    # An hour at 100 Hz: a per-axis np.interp copied each 2.9 MB strided column every call,
    # so a tick's cost grew with the recording's length. Allocations, not time, are checked.
    t, xyz, buttons = _path(360_000)
    at = script_path(t, xyz, buttons)
    at(1.0)
    tracemalloc.start()
    try:
        for t_s in np.linspace(0.0, t[-1], 50):
            at(float(t_s))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64 * 1024, f"a call allocated up to {peak} bytes"
