"""One contract, every backend: the same checks against Dynamixel (dynamixel_sdk)
and Feetech (scservo_sdk), each talking to a simulated bus through a real pty. Every bus
the module uses (a class's own, the one each class's test ends, the old XL330's) is served
by one simulator process for the module, the wire-tapped buses by one more; a test takes
its bus fresh (`tests.sim.helpers.fresh`: servos as they started, faults cleared)."""

from __future__ import annotations

import contextlib
import re
import time
from typing import ClassVar

import dynamixel_sdk
import pytest
import scservo_sdk

from driver.bus import FeedbackFault, FeedbackTimeout, backend, open_bus
from driver.errors import BusError, PortError, SafetyStop, ServoFaultError, ServoTimeoutError
from sim import SimulatedBus
from tests.driver.bus.conftest import bus_spec, servo_specs
from tests.sim.helpers import fresh, served_together, wait_for


def _contracts() -> list[type]:
    """This module's contract classes: every subclass of `BusContract`, at any depth."""
    found, todo = [], [BusContract]
    while todo:
        for sub in todo.pop().__subclasses__():
            found.append(sub)
            todo.append(sub)
    return found


@pytest.fixture(scope="module")
def module_sims():
    """{(class, "sim"): its bus, (class, "own"): the one its test ends, (TestDynamixel,
    "old_xl330"): beside an XL430}, each its own pty and servos, served by one simulator
    process for the module (`SimulatedBus.start_together`)."""
    sims = {}
    for k, contract in enumerate(_contracts()):
        for use in ("sim", "own"):
            sims[contract, use] = SimulatedBus(contract.PROTOCOL, contract.MODELS,
                                               name=f"{contract.__name__}-{use}-{k}")
    sims[TestDynamixel, "old_xl330"] = SimulatedBus(
        TestDynamixel.PROTOCOL, {1: "XL430-W250", 3: "XL330-M288@52"}, name="old-xl330")
    with served_together(sims):
        yield sims


@pytest.fixture(scope="module")
def tapped_sims():
    """{class: a `TappedBus` of its servos}, served by one more process for the module (its
    server logs each request)."""
    from driver.bench._wiretap import TappedBus

    with served_together({contract: TappedBus(contract.PROTOCOL, contract.MODELS,
                                              name=f"{contract.__name__}-tapped")
                          for contract in _contracts()}) as sims:
        yield sims


class BusContract:
    PROTOCOL: str
    MODELS: dict[int, str]
    HELD_EEPROM_NEEDS_TORQUE_OFF = False  # Dynamixel X: EEPROM writes need torque off
    WRONG_MODEL_NUMBER = 1234
    SYNC_READS = 1  # requests one failed feedback read makes before unicast retries
    # Where the servos' zero is, and how many ticks the checks' 4096-tick moves take here
    # (1024-tick models: a quarter).
    ZERO = 2048
    SCALE = 1.0

    def at(self, offset: float) -> int:
        """The tick `offset` 4096-tick ticks from zero, scaled to this model's resolution."""
        return self.ZERO + round(offset * self.SCALE)

    @pytest.fixture
    def sim(self, module_sims):
        """Fresh servos, faults cleared, counters zero, on the class's bus and port."""
        sim = module_sims[type(self), "sim"]
        fresh([sim])
        self.prepare(sim)
        return sim

    def prepare(self, sim) -> None:
        """What a class does to its fresh servos before each test."""

    @pytest.fixture
    def own_sim(self, module_sims):
        """A bus of the test's own (the class's second), for a test that ends it
        (``vanish_port``): fresh, and started again if a test ended it before."""

        @contextlib.contextmanager
        def own():
            sim = module_sims[type(self), "own"]
            fresh([sim])
            self.prepare(sim)
            yield sim

        return own

    def open(self, sim, models=None, **options):
        return open_bus(bus_spec(self.PROTOCOL, sim.port),
                        servo_specs(models or self.MODELS, zero=self.ZERO), **options)

    @pytest.fixture
    def bus(self, sim):
        with self.open(sim) as bus:
            yield bus

    def factory_return_delay(self, sim) -> None:
        """As from the factory: 500 µs in EEPROM, written with the vendor's own SDK."""
        address = backend(self.PROTOCOL).table["return_delay_time"].address
        port = self.SDK.PortHandler(sim.port)
        assert port.openPort()
        handler = self.SDK.PacketHandler(self.SDK_PROTOCOL)
        for servo_id in self.MODELS:
            # The bare SDK allows 34 ms for a reply: on a loaded machine, try again.
            assert any(handler.write1ByteTxRx(port, servo_id, address, 250)[0]
                       == self.SDK.COMM_SUCCESS for _ in range(5))
        port.closePort()

    def test_connect_zeroes_return_delay_for_good_through_the_eeprom_guard(self, sim):
        self.factory_return_delay(sim)
        guard, on = self.EEPROM_GUARD
        if guard != "torque_enable":
            sim.poke(1, guard, on)
        with self.open(sim) as bus:
            assert bus.ids == tuple(sorted(self.MODELS))
            assert [sim.peek(i, "return_delay_time") for i in self.MODELS] == [0] * len(self.MODELS)
            assert sim.peek(1, guard) == (0 if guard == "torque_enable" else on)
        sim.inject("brownout")  # a power cycle keeps only what EEPROM really took
        assert [sim.peek(i, "return_delay_time") for i in self.MODELS] == [0] * len(self.MODELS)

    def test_connect_never_lets_a_held_servo_go_for_its_return_delay(self, sim):
        """A servo found with torque on (an earlier run's `hold`) keeps it through connect:
        where its EEPROM takes writes only with torque off (Dynamixel X), its Return Delay
        Time is left as it is and a warning names it and the fix."""
        self.factory_return_delay(sim)
        guard, on = self.EEPROM_GUARD
        if guard != "torque_enable":
            sim.poke(1, guard, on)
        sim.poke(1, "torque_enable", 1)
        goal = sim.peek(1, "goal_position")
        # A hand holds the horn a little off its goal, too little for an overload: torque
        # going off and on would make the servo take the held position as its goal.
        held = sim.move(1, goal + 10)
        with self.open(sim) as bus:
            assert sim.peek(1, "torque_enable") == 1
            assert (sim.peek(1, "goal_position"), sim.peek(1, "present_position")) == (goal, held)
            delays = [sim.peek(i, "return_delay_time") for i in self.MODELS]
            if self.HELD_EEPROM_NEEDS_TORQUE_OFF:
                assert delays == [250] + [0] * (len(self.MODELS) - 1)
                assert any(w.startswith("bus 'body' servo 1 (body_1): Return Delay Time "
                                        "(register 9) is 250 (500 us),"
                                        " so its replies come that much later; it was found with "
                                        "torque on") and w.endswith("sets it to 0 (with torque off)")
                           for w in bus.warnings), bus.warnings
            else:
                assert delays == [0] * len(self.MODELS)
                if guard != "torque_enable":
                    assert sim.peek(1, guard) == on

    def test_model_mismatch_names_bus_id_expected_and_found(self, sim):
        sim.poke(2, "model_number", self.WRONG_MODEL_NUMBER)
        bus = self.open(sim)
        expected = self.MODELS[2]
        with pytest.raises(BusError, match=rf"bus 'body' servo 2: .*is a {expected} .*"
                                           rf"model number {self.WRONG_MODEL_NUMBER}") as info:
            bus.connect()
        assert info.value.servo_id == 2

    def test_absent_servo_is_named_at_connect(self, sim):
        bus = self.open(sim, {**self.MODELS, 9: self.MODELS[1]})
        with pytest.raises(ServoTimeoutError, match=r"bus 'body' servo 9: servo\(s\) 9 \(body_9\) "
                                                    r"do not answer") as info:
            bus.connect()
        assert (info.value.bus, info.value.servo_id) == ("body", 9)

    def test_sync_write_moves_every_servo(self, sim, bus):
        bus.set_torque(on=True)
        goals = {i: self.at(150 * k) for k, i in enumerate(self.MODELS, 1)}
        bus.write_goals(goals)
        assert wait_for(lambda: all(sim.peek(i, "present_position") == g
                                      for i, g in goals.items()))
        assert [sim.peek(i, "goal_position") for i in goals] == list(goals.values())
        assert bus.stats.sync_writes == 1

    def test_feedback_reads_what_the_servos_hold(self, sim, bus):
        bus.set_torque(on=True)
        goals = {i: self.at(-148 + 100 * k) for k, i in enumerate(self.MODELS)}
        bus.write_goals(goals)
        assert wait_for(lambda: bus.read_positions() == goals)
        feedback = bus.read_feedback()
        assert {i: f.position_ticks for i, f in feedback.items()} == goals
        for servo_id, f in feedback.items():
            assert f.temperature_c == sim.peek(servo_id, "present_temperature")
            assert f.hardware_error == 0
            assert -1.0 <= f.load <= 1.0

    def test_feedback_reads_torque_back_and_a_brownout_shows_as_torque_off(self, sim, bus):
        assert {f.torque_on for f in bus.read_feedback().values()} == {False}
        bus.set_torque(on=True)
        assert {f.torque_on for f in bus.read_feedback().values()} == {True}
        sim.inject("brownout", servo_id=2)  # its RAM back to defaults: torque off
        feedback = bus.read_feedback()
        assert {i: f.torque_on for i, f in feedback.items()} == {1: True, 2: False, 3: True}
        assert not feedback[1].reset and not feedback[3].reset

    def test_feedback_in_two_halves_reads_the_same_and_the_wire_time_it_says(self, sim):
        # Roomy timeouts: a simulator stalled past the default slack on a loaded machine
        # gets its READ retried, and the retry's wire time is not the one read's.
        with self.open(sim, timeout_slack_ms=300) as bus:
            bus.set_torque(on=True)
            goals = {i: self.at(-148 + 100 * k) for k, i in enumerate(self.MODELS)}
            bus.write_goals(goals)
            assert wait_for(lambda: bus.read_positions() == goals)
            ids = sorted(self.MODELS)[1:]
            wire_before = sim.stats()["wire_time_s"]
            bus.begin_feedback(ids)
            time.sleep(0.005)  # the live loop computes its next tick meanwhile
            feedback = bus.finish_feedback()
            assert {i: f.position_ticks for i, f in feedback.items()} == {i: goals[i] for i in ids}
            # One group read, or one READ per servo in turn: the wire time of them all.
            wire_s = sim.stats()["wire_time_s"] - wire_before
            assert wire_s == pytest.approx(bus.feedback_wire_s(len(ids))), bus.stats
            assert feedback == bus.read_feedback(ids)
            with pytest.raises(BusError, match="no feedback read is in flight; call begin_feedback"):
                bus.finish_feedback()

    def test_a_call_while_a_read_is_in_flight_waits_for_its_replies(self, sim, bus):
        # The line is the servos' until they are done: a write sent into their replies
        # would collide on a real half-duplex bus. The read is still there to finish.
        first = sorted(self.MODELS)[0]
        bus.begin_feedback()
        bus.set_torque([first], on=True)
        assert sim.peek(first, "torque_enable") == 1
        assert set(bus.finish_feedback()) == set(self.MODELS)
        sim.inject("absent", servo_id=first)
        bus.begin_feedback()
        bus.write_goals({i: self.ZERO for i in self.MODELS})
        with pytest.raises(FeedbackTimeout, match=rf"servo\(s\) {first} "):
            bus.finish_feedback()
        assert bus.stats.sync_reads == 2 and bus.stats.sync_writes == 1

    def test_torque_off_then_on(self, sim, bus):
        bus.set_torque(on=True)
        assert [sim.peek(i, "torque_enable") for i in self.MODELS] == [1] * len(self.MODELS)
        first = next(iter(self.MODELS))
        bus.set_torque([first], on=False)
        assert sim.peek(first, "torque_enable") == 0
        assert all(sim.peek(i, "torque_enable") == 1 for i in self.MODELS if i != first)

    def test_torque_off_reaches_every_servo_and_names_each_it_could_not(self, sim, bus):
        bus.set_torque(on=True)
        absent = sorted(self.MODELS)[:2]
        for servo_id in absent:
            sim.inject("absent", servo_id=servo_id)
        with pytest.raises(ServoTimeoutError, match=rf"bus 'body' servo {absent[0]}: no reply "
                                                    "to write of torque_enable=0") as info:
            bus.set_torque(on=False)
        assert sorted(info.value.failures) == absent
        assert f"also: bus 'body' servo {absent[1]}: no reply" in "".join(info.value.__notes__)
        assert [sim.peek(i, "torque_enable") for i in self.MODELS] == [
            int(i in absent) for i in self.MODELS]

    def test_torque_off_is_one_sync_write_to_every_servo_before_each_is_confirmed(
            self, tapped_sims):
        sync_write, write, broadcast = 0x83, 0x03, 0xFE  # alike in every protocol here
        reg = backend(self.PROTOCOL).table["torque_enable"]
        sim = tapped_sims[type(self)]  # a TappedBus: fresh servos, as when it started
        fresh([sim])
        with self.open(sim) as bus:
            bus.set_torque(on=True)
            sim.packets()
            bus.set_torque(on=False)
            packets = sim.packets()
            assert [sim.peek(i, "torque_enable") for i in self.MODELS] == [0] * len(self.MODELS)
        (inst, _, _, to, params), *each = packets
        assert (inst, to) == (sync_write, broadcast)
        two = self.PROTOCOL == "dynamixel2"  # 2-byte address and length
        at, size = ((params[0] | params[1] << 8, params[2] | params[3] << 8) if two
                    else (params[0], params[1]))
        body = params[4 if two else 2:]
        assert (at, size) == (reg.address, reg.size)
        assert {body[k]: body[k + 1:k + 1 + size] for k in range(0, len(body), 1 + size)} == {
            i: bytes(size) for i in self.MODELS}
        # Then each servo's own write, confirmed, as before.
        assert [(p[0], p[3]) for p in each] == [(write, i) for i in self.MODELS]

    def test_torque_off_still_names_a_servo_that_stopped_replying_to_writes(self, sim, bus):
        bus.set_torque(on=True)
        from driver.protocols import get_protocol

        level, _ = get_protocol(self.PROTOCOL).status_level
        sim.poke(2, level, 0)  # after connect, which would refuse it: replies to PING only
        with pytest.raises(ServoTimeoutError, match=r"servo 2: no reply to write of "
                                                    "torque_enable=0") as info:
            bus.set_torque(on=False)
        assert sorted(info.value.failures) == [2]
        assert [sim.peek(i, "torque_enable") for i in self.MODELS] == [0] * len(self.MODELS)

    def test_overload_is_a_fault_with_bits_until_cleared(self, sim, bus):
        bus.set_torque(on=True)
        sim.inject("hardware_error", servo_id=2, kind="overload")
        # Torque as the same read found it (overload is in the Shutdown mask: off), where
        # the backend's feedback holds Torque Enable.
        with pytest.raises(FeedbackFault, match=rf"servo 2 \(body_2\): overload(, torque read "
                                                rf"off| \(torque not read\))\).*"
                                                rf"then {re.escape(bus.clear_fault)}$") as info:
            bus.read_feedback()
        fault = info.value
        assert isinstance(fault, ServoFaultError)
        assert (fault.bus, fault.servo_id, fault.names) == ("body", 2, ("overload",))
        latched = next(s["hardware_error"] for s in sim.state() if s["id"] == 2)
        assert fault.status_bits == latched != 0
        assert set(fault.feedback) == set(self.MODELS)  # every servo's reading comes along
        with pytest.raises(ServoFaultError, match=r"refused torque on: hardware error overload "
                                                  rf"is latched; {re.escape(bus.clear_fault)}"):
            bus.set_torque([2], on=True)
        self.clear_fault(sim, bus, 2)
        assert bus.read_feedback()[2].hardware_error == 0
        bus.set_torque([2], on=True)
        assert sim.peek(2, "torque_enable") == 1

    def test_a_hardware_error_says_the_torque_the_read_found(self, sim, bus):
        # Whether a servo cuts torque for an input voltage error is its shutdown mask's say
        # (the X series' default leaves it on): the message says what the read found.
        bus.set_torque(on=True)
        sim.inject("hardware_error", servo_id=2, kind="input_voltage")
        with pytest.raises(FeedbackFault) as info:
            bus.read_feedback()
        torque = (", torque read still on (its shutdown mask does not cut torque for this "
                  "error)" if sim.peek(2, "torque_enable") else ", torque read off")
        assert re.search(rf"servo 2 \(body_2\): input_voltage({re.escape(torque)}| \(torque "
                         r"not read\))\)", str(info.value)), str(info.value)
        assert "cut its torque" not in str(info.value)

    def test_corrupt_replies_are_retried_bounded_and_counted(self, sim):
        # Roomy timeouts, so a loaded machine adds no retries of its own to the count.
        bus = self.open(sim, timeout_slack_ms=300).connect()
        sim.inject("corrupt_reply", servo_id=1)
        with pytest.raises(FeedbackTimeout, match=r"servo\(s\) 1 \(body_1\) gave no valid reply"):
            bus.read_feedback()
        stats = bus.stats
        # The sync read's replies, then `retries` unicast reads: every one corrupt.
        assert (stats.retries, stats.corrupt) == (self.SYNC_READS - 1 + bus.retries,
                                                  self.SYNC_READS + bus.retries)
        sim.clear_faults()
        assert set(bus.read_feedback()) == set(self.MODELS)
        bus.close()

    def test_unplugged_servo_is_reported_by_id_and_the_rest_keep_working(self, sim, bus):
        bus.set_torque(on=True)
        sim.inject("absent", servo_id=2)
        with pytest.raises(FeedbackTimeout) as info:
            bus.read_feedback()
        lost = info.value
        assert isinstance(lost, ServoTimeoutError)
        assert (lost.bus, lost.servo_id, lost.missing_ids) == ("body", 2, (2,))
        assert set(lost.received) == set(self.MODELS) - {2}
        others = [i for i in self.MODELS if i != 2]
        goal = self.at(52)
        bus.write_goals({i: goal for i in others})
        assert wait_for(lambda: bus.read_positions(others) == {i: goal for i in others})

    def test_a_read_given_a_deadline_retries_only_while_a_try_can_end_by_it(self, sim):
        # Each try of a silent servo takes 0.1 s of reply timeout, and as long again for the
        # line to go quiet before the next: the whole retry budget would be 0.5 s and more.
        with self.open(sim, timeout_slack_ms=100) as bus:
            sim.inject("absent", servo_id=1)
            start_s = time.monotonic()
            bus.begin_feedback(deadline_s=start_s + 0.25)
            with pytest.raises(FeedbackTimeout) as info:
                bus.finish_feedback()
            elapsed_s = time.monotonic() - start_s
            assert 1 in info.value.missing_ids
            assert "time" in str(info.value)  # it ran out of time, not of tries
            assert elapsed_s < 0.25 + 0.15  # no try started that could not end by then
            sim.clear_faults()
            assert set(bus.read_feedback()) == set(self.MODELS)  # no deadline: all answer

    def test_a_late_reply_to_an_earlier_request_is_skipped_not_taken(self, sim):
        with self.open(sim, timeout_slack_ms=1000) as bus:
            sim.inject("delay_reply", servo_id=1, delay_s=0.05)
            # A READ of present position left outstanding on this port (as a timed-out
            # try leaves one); its late 2- or 4-byte reply must not answer what follows.
            position = bus.table["present_position"]
            self.SDK.PacketHandler(self.SDK_PROTOCOL).readTx(bus._port, 1, position.address,
                                                            position.size)
            bus._port.is_using = False
            bus.set_torque([1], on=True)  # a write (0-byte reply), then a 1-byte read back
            assert sim.peek(1, "torque_enable") == 1
            assert bus.stats.stale == 1

    def test_vanished_port_is_a_port_error_that_sticks(self, own_sim):
        with own_sim() as sim, self.open(sim) as bus:
            sim.inject("vanish_port")
            with pytest.raises(PortError, match=r"port .* failed .*unplugged"):
                for _ in range(50):  # the first write may still land in the pty's buffer
                    bus.read_feedback()
                    time.sleep(0.02)
            with pytest.raises(PortError):
                bus.write_goals({1: self.ZERO})
            bus.close()
            bus.close()

    def test_goals_outside_limits_are_refused_and_nothing_is_sent(self, sim, bus):
        low, high = bus.tick_limits(1)
        quarter = bus._servos[1].model_info.ticks_per_rev / 4  # ±90° around zero
        assert abs(low - (self.ZERO - quarter)) < 1 and abs(high - (self.ZERO + quarter)) < 1
        before = sim.stats()["packets_in"]
        with pytest.raises(SafetyStop, match=rf"servo 1 \(body_1\): goal {high + 1} ticks is "
                                             rf"outside its limits {low}\.\.{high}"):
            bus.write_goals({2: self.ZERO, 1: high + 1})
        assert sim.stats()["packets_in"] == before

    @pytest.mark.parametrize("goal", [float("nan"), float("inf"), 2048.5])
    def test_a_goal_that_is_not_whole_ticks_names_bus_and_servo_and_sends_nothing(self, sim, bus,
                                                                                  goal):
        before = sim.stats()["packets_in"]
        with pytest.raises(ValueError, match=rf"bus 'body' servo 2 \(body_2\): goal {goal!r} is "
                                             r"not a whole number of ticks; nothing was sent"):
            bus.write_goals({1: self.ZERO, 2: goal})
        assert sim.stats()["packets_in"] == before

    def test_a_goal_outside_the_limits_is_allowed_only_back_from_where_the_servo_was_read(
            self, sim, bus):
        # Sagged or nudged by hand 20 ticks past its upper limit (1.8 deg): the first command
        # is where it is, and the way back in, but never further out.
        low, high = bus.tick_limits(1)
        sim.hand_move(1, high + 20)
        with pytest.raises(SafetyStop, match=rf"goal {high + 20} ticks is outside its limits"):
            bus.write_goals({1: high + 20})  # not measured yet: the limits alone
        assert bus.read_positions([1]) == {1: high + 20}
        bus.write_goals({1: high + 20})
        bus.write_goals({1: high + 7})
        with pytest.raises(SafetyStop, match=rf"goal {high + 21} ticks is outside its limits "
                                             rf"{low}\.\.{high} \({high + 20} as last read\)"):
            bus.write_goals({1: high + 21})
        # A goal write is not answered (Feetech's sync write): a read's reply, on the same
        # line, comes once the simulator has taken every write before it.
        bus.read_positions([1])
        assert sim.peek(1, "goal_position") == high + 7
        sim.hand_move(1, high - 50)
        bus.read_feedback()  # inside again: the allowance is gone
        with pytest.raises(SafetyStop):
            bus.write_goals({1: high + 7})

    def test_missing_port_says_what_to_do(self):
        bus = open_bus(bus_spec(self.PROTOCOL, "/dev/ttyNOSUCHADAPTER"),
                       servo_specs(self.MODELS, zero=self.ZERO))
        with pytest.raises(PortError, match=r"cannot open port '/dev/ttyNOSUCHADAPTER'.*--sim"):
            bus.connect()
        bus.close()

    def test_a_baud_rate_the_sdk_cannot_drive_is_named(self, sim):
        bus = open_bus(bus_spec(self.PROTOCOL, sim.port, baudrate=123_456),
                       servo_specs(self.MODELS, zero=self.ZERO))
        with pytest.raises(BusError, match=r"bus 'body': the vendor SDK cannot drive 123456 "
                                           r"baud; use one of .*1000000"):
            bus.connect()
        bus.close()

    def test_close_is_idempotent_and_a_closed_bus_refuses_work(self, bus):
        bus.close()
        bus.close()
        with pytest.raises(BusError, match="closed"):
            bus.read_feedback()


class TestDynamixel(BusContract):
    PROTOCOL = "dynamixel2"
    MODELS: ClassVar = {1: "XL430-W250", 2: "XM430-W350", 3: "XL330-M288"}
    ERROR_FIELD = "hardware_error_status"
    SYNC_READS = 2  # Fast Sync Read, then a plain one to find the culprit
    SDK, SDK_PROTOCOL = dynamixel_sdk, 2.0
    EEPROM_GUARD = ("torque_enable", 1)  # EEPROM refuses writes while torque is on
    HELD_EEPROM_NEEDS_TORQUE_OFF = True

    @staticmethod
    def clear_fault(sim, bus, servo_id):
        bus.reboot(servo_id)

    def test_fast_sync_read_is_used_when_every_model_has_it(self, bus):
        assert bus.fast_sync_read

    def test_feedback_comes_through_indirect_data_at_each_servos_own_address(self, sim, bus):
        # Today's XL330 firmware has Indirect Data 1 at 224, as the X430s: one Fast Sync
        # Read takes 9 bytes of each: request 14 + N, reply 8 + N(9 + 4).
        assert bus._fb_at == {1: 224, 2: 224, 3: 224}
        assert bus.feedback_bytes(3) == 14 + 3 + 8 + 3 * 13
        sim.inject("brownout", servo_id=3)  # the mapping is RAM: reset with it
        assert bus.read_feedback()[3].reset

    def test_an_xl330_up_to_firmware_52_is_read_at_208_beside_x430s_at_224(self, module_sims):
        # XL330 firmware up to v52 has Indirect Data 1 at 208 (its e-manual before July
        # 2025; ROBOTIS' xl330_m288_fw52.model): 224 is tried first and does not read back
        # the registers, 208 does, and the bus's servos differing, one Fast Bulk Read takes
        # 9 bytes of each at its own address: request 10 + 5N, reply 8 + N(9 + 4).
        sim = module_sims[type(self), "old_xl330"]
        fresh([sim])
        with self.open(sim, {1: "XL430-W250", 3: "XL330-M288"}) as bus:
            assert sim.peek(3, "firmware_version") == 52
            assert bus._fb_at == {1: 224, 3: 208}
            assert bus.feedback_bytes(2) == 10 + 5 * 2 + 8 + 2 * 13
            sim.move(3, self.at(300))
            feedback = bus.read_feedback()
            assert feedback[3].position_ticks == sim.peek(3, "present_position")
            assert feedback[3].temperature_c == sim.peek(3, "present_temperature") > 0
            assert not feedback[1].reset and not feedback[3].reset

    def test_a_reboot_sets_the_feedback_mapping_again(self, sim, bus):
        bus.set_torque(on=True)
        bus.reboot(1)
        feedback = bus.read_feedback()[1]
        assert not feedback.reset and feedback.torque_on is False
        assert feedback.temperature_c == sim.peek(1, "present_temperature") > 0

    def test_a_servo_that_takes_no_mapping_leaves_the_bus_on_the_direct_block(self, sim):
        from driver.protocols.dynamixel2.bus import DynamixelBus

        class NoMapping(DynamixelBus):
            def _map_indirect(self, servo_id):
                return None if servo_id == 2 else super()._map_indirect(servo_id)

        with NoMapping(bus_spec(self.PROTOCOL, sim.port), servo_specs(self.MODELS)) as bus:
            assert "servo 2 (body_2) does not read back its Indirect Data mapping" in \
                bus.warnings[-1]
            assert bus.feedback_bytes(3) == 14 + 3 + 8 + 3 * (83 + 4)
            bus.set_torque([1], on=True)
            feedback = bus.read_feedback()
            assert {i: f.torque_on for i, f in feedback.items()} == {1: True, 2: False, 3: False}
            assert {f.position_ticks for f in feedback.values()} == {2048}


class TestFeetech(BusContract):
    PROTOCOL = "feetech-sts"
    MODELS: ClassVar = {1: "STS3215", 2: "STS3215", 3: "STS3215"}
    ERROR_FIELD = "status"
    SDK, SDK_PROTOCOL = scservo_sdk, 0
    EEPROM_GUARD = ("lock", 1)  # EEPROM writes are not kept while Lock is 1

    def test_another_packet_handler_flipping_the_global_byte_order_changes_nothing(self, sim,
                                                                                    bus):
        bus.set_torque(on=True)
        scservo_sdk.PacketHandler(1)  # an SCS-series bus elsewhere: SCS_END = 1, big-endian
        try:
            assert scservo_sdk.SCS_MAKEWORD(0x00, 0x08) == 8  # the SDK now misreads 2048
            goals = {1: 2048 + 300, 2: 2048 - 300, 3: 2048 + 5}
            bus.write_goals(goals)
            assert wait_for(lambda: bus.read_positions() == goals)
            assert [sim.peek(i, "goal_position") for i in goals] == list(goals.values())
        finally:
            scservo_sdk.SCS_SETEND(0)

    @staticmethod
    def clear_fault(sim, bus, servo_id):
        with pytest.raises(BusError, match=rf"servo {servo_id}: Feetech STS servos have no "
                                           "REBOOT.*cycle the servo's power"):
            bus.reboot(servo_id)
        sim.inject("brownout", servo_id=servo_id)  # what the error message asks for


class TestDynamixel1(BusContract):
    """Protocol 1.0, all MX: feedback by one BULK_READ."""

    PROTOCOL = "dynamixel1"
    MODELS: ClassVar = {1: "MX-28", 2: "MX-64", 3: "MX-106"}
    SDK, SDK_PROTOCOL = dynamixel_sdk, 1.0
    EEPROM_GUARD = ("torque_enable", 1)
    BULK_READ = True  # every servo an MX

    def test_feedback_is_one_bulk_read_on_mxs_else_one_read_per_servo(self, sim, bus):
        assert bus.group_read == self.BULK_READ
        before = sim.stats()["packets_in"]
        bus.read_feedback()
        assert sim.stats()["packets_in"] == before + (1 if self.BULK_READ else len(self.MODELS))

    def test_a_goal_past_the_servos_own_angle_limit_is_named(self, sim, bus):
        sim.poke(1, "ccw_angle_limit", 2100)
        bus.set_torque([1], on=True)
        with pytest.raises(BusError, match=r"servo 1: .*goal outside the CW/CCW angle limits"):
            bus._write_register(1, "goal_position", 2200)

    @staticmethod
    def clear_fault(sim, bus, servo_id):
        with pytest.raises(BusError, match=rf"servo {servo_id}: Dynamixel Protocol 1.0 has no "
                                           "REBOOT.*cycle the servo's power"):
            bus.reboot(servo_id)
        sim.inject("brownout", servo_id=servo_id)


class TestDynamixel1WithAnAX(TestDynamixel1):
    """Protocol 1.0 with an AX (no BULK_READ): feedback by one READ per servo in turn;
    10-bit positions over 300 deg."""

    MODELS: ClassVar = {1: "AX-12A", 2: "AX-18A", 3: "MX-28"}
    ZERO, SCALE = 512, 0.25
    BULK_READ = False

    def prepare(self, sim) -> None:
        for i in (1, 2):  # the AX stops within its Compliance Margin; these check to the tick
            sim.poke(i, "cw_compliance_margin", 0)
            sim.poke(i, "ccw_compliance_margin", 0)

    def test_a_goal_past_the_servos_own_angle_limit_is_named(self, sim, bus):
        sim.poke(1, "ccw_angle_limit", 600)
        bus.set_torque([1], on=True)
        with pytest.raises(BusError, match=r"servo 1: .*goal outside the CW/CCW angle limits"):
            bus._write_register(1, "goal_position", 700)


class TestFeetechScs(BusContract):
    PROTOCOL = "feetech-scs"
    MODELS: ClassVar = {1: "SCS0009", 2: "SCS15", 3: "SCS0009"}
    SDK, SDK_PROTOCOL = scservo_sdk, 1  # the SCS byte order, as a user's own code would
    EEPROM_GUARD = ("lock", 1)
    ZERO, SCALE = 512, 0.25

    @pytest.fixture(autouse=True)
    def sts_byte_order_after(self):
        yield
        scservo_sdk.SCS_SETEND(0)  # PacketHandler(1) set it for the whole process

    def test_no_sync_read_answers_so_feedback_reads_each_servo_in_turn(self, sim, bus):
        assert not bus.group_read
        before = sim.stats()["packets_in"]
        feedback = bus.read_feedback()
        assert sim.stats()["packets_in"] == before + len(self.MODELS)
        assert {f.position_ticks for f in feedback.values()} == {512}

    def test_words_go_high_byte_first_whatever_the_sdks_global_says(self, sim, bus):
        scservo_sdk.SCS_SETEND(0)  # the STS order, as an STS bus elsewhere leaves it
        bus.set_torque(on=True)
        goals = {1: 512 + 200, 2: 512 - 150, 3: 512 + 3}
        bus.write_goals(goals)
        assert wait_for(lambda: bus.read_positions() == goals)
        assert [sim.peek(i, "goal_position") for i in goals] == list(goals.values())

    @staticmethod
    def clear_fault(sim, bus, servo_id):
        with pytest.raises(BusError, match=rf"servo {servo_id}: Feetech SCS servos have no "
                                           "REBOOT.*cycle the servo's power"):
            bus.reboot(servo_id)
        sim.inject("brownout", servo_id=servo_id)
