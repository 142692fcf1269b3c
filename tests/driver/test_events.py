"""Stop events have one home, `driver.events`: a stop that is not listed there is refused."""

import pytest

from driver.errors import SafetyStop
from driver.events import EVENTS, MEANINGS
from driver.profile import SafetyPolicy


def test_every_event_says_what_it_means_and_the_policy_covers_it():
    policy = SafetyPolicy(on_fault="torque_off", on_exit="hold", stall_timeout_s=0.1)
    assert tuple(MEANINGS) == EVENTS and "limit" in EVENTS
    for event in EVENTS:
        assert MEANINGS[event].strip()
        assert policy.action_for(event) == ("hold" if event == "exit" else "torque_off")


def test_a_stop_for_an_unlisted_reason_is_refused_not_turned_into_a_fault():
    assert SafetyStop("limit", "goal outside").reason == "limit"
    with pytest.raises(ValueError, match=r"unknown stop event 'limits'; add it to driver.events"):
        SafetyStop("limits", "goal outside")


def test_only_a_stop_about_servos_names_servos_to_switch_off():
    assert SafetyStop("tracking", "stuck", ("jaw",)).servos == ("jaw",)
    assert SafetyStop("stall", "late").servos == ()
    with pytest.raises(ValueError, match=r"a 'stall' stop names no servos to switch off; only "
                                         r"fault, out_of_limits, tracking do"):
        SafetyStop("stall", "late", ("jaw",))
