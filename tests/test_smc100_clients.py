"""An SMC100 client that no one here wrote, on the project's SMC100 simulator behind a pty.

The client is the ``SMC100`` controller class of pymodaq-plugins-newport (PyMoDAQ's Newport
plugins), over pyvisa with the pure-Python pyvisa-py backend: the class its DAQ_Move plugin
drives. The plugin class itself needs PyMoDAQ's Qt stack; the controller class needs only pyvisa
(docs/hardware-clients.md has the quirks).

The simulator runs on virtual time: a test advances the clock itself, after a query has made
sure the simulator has taken the silent set-command before it (the line is serial: a reply to
the query means every line before it was handled).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import pytest
from pymodaq_plugins_newport.hardware.smc100 import SMC100

from drivers.base import VirtualClock
from drivers.sim.serial_transport import PtyServer
from drivers.sim.smc100_sim import Smc100Simulator

#: the stage's true angle at power-on, degrees (the encoder reads 0 there until homing)
START_DEG = 7.5


@dataclass(frozen=True)
class Rig:
    """pymodaq's client on a pty, the simulator behind it and the simulator's clock."""

    client: SMC100
    sim: Smc100Simulator
    clock: VirtualClock

    def accepted(self) -> None:
        """The last set-command was taken without error (``TE`` answers ``@``)."""
        assert self.client.get_last_command_error() == "@"

    def state(self) -> str:
        """The controller state of ``TS``, two hex digits."""
        return str(self.client.error_and_controller_status()[1])

    def run_s(self, seconds: float) -> None:
        """Let ``seconds`` of station time pass, once the simulator has every line sent."""
        self.client.query("TE")
        self.clock.sleep(seconds)

    def homed(self) -> None:
        self.client.homing()
        self.accepted()
        self.run_s(5.0)  # 7.5° at the homing speed of 10 °/s, then settling
        assert self.state() == "32"  # READY from HOMING


@pytest.fixture
def rig() -> Iterator[Rig]:
    clock = VirtualClock()
    sim = Smc100Simulator(clock, start_deg=START_DEG, record=True)
    with PtyServer(sim) as server:
        client = SMC100(server.port, dev_number=1)
        try:
            yield Rig(client, sim, clock)
        finally:
            client.close()


def test_it_opens_the_pty_as_the_manual_sets_the_line_and_identifies_the_stage(
        rig: Rig) -> None:
    device = rig.client._device
    assert device.baud_rate == 57600 and device.data_bits == 8
    assert device.read_termination == "\r\n" and device.write_termination == "\r\n"
    assert rig.client.idn == "URS100BCC"
    assert rig.client.error_and_controller_status() == ("0000", "0A")  # NOT REFERENCED
    assert rig.sim.transcript[0] == (b"1ID?", b"1IDURS100BCC\r\n")


def test_home_finds_the_reference(rig: Rig) -> None:
    rig.client.homing()  # OR; its home() is a move to 0 (PA0), not a reference search
    rig.accepted()
    assert rig.state() == "1E"  # HOMING (RS-232)
    assert not rig.client.is_moving  # its is_moving sees only MOVING (28)
    rig.run_s(5.0)
    assert rig.state() == "32"
    assert rig.client.position == 0.0 and rig.client.query("TP") == "0"
    assert rig.sim.true_angle_deg() == pytest.approx(0.0, abs=1e-9)


def test_absolute_and_relative_moves_end_where_asked(rig: Rig) -> None:
    rig.homed()
    rig.client.move_abs(30.0)
    rig.accepted()
    assert rig.client.is_moving
    rig.run_s(3.0)  # 30° at 20 °/s with 80 °/s² ramps: 1.75 s, then settling
    assert not rig.client.is_moving and rig.state() == "33"  # READY from MOVING
    assert rig.client.position == 30.0 and float(rig.client.query("TP")) == 30.0
    rig.client.move_rel(-5.5)
    rig.accepted()
    rig.run_s(2.0)
    assert rig.client.position == 24.5 and float(rig.client.query("TP")) == 24.5
    assert rig.sim.true_angle_deg() == pytest.approx(24.5, abs=1e-3)
    assert (b"1PA30.0", b"") in rig.sim.transcript and (b"1PR-5.5", b"") in rig.sim.transcript


def test_stop_halts_a_move_and_position_still_reads_the_target(rig: Rig) -> None:
    rig.homed()
    rig.client.move_abs(90.0)
    rig.accepted()
    rig.run_s(1.0)
    rig.client.stop()
    rig.accepted()
    rig.run_s(1.0)
    assert not rig.client.is_moving and rig.state() == "33"
    stopped = float(rig.client.query("TP"))  # the encoder
    assert 10.0 < stopped < 30.0 and rig.sim.true_angle_deg() == pytest.approx(stopped, abs=1e-3)
    assert rig.client.position == 90.0  # PA?: the target, not where the stage is


def test_refused_moves_are_silent_until_te_is_asked(rig: Rig) -> None:
    rig.client.move_abs(10.0)  # before homing
    assert rig.client.get_last_command_error() == "H"  # not allowed in NOT REFERENCED
    rig.homed()
    rig.client.move_abs(1000.0)  # beyond SR = 360
    assert rig.client.get_last_command_error() == "G"  # displacement out of limits
    assert rig.client.get_last_command_error() == "@"  # TE clears what it reports
    assert rig.state() == "32"  # nothing moved


def test_speed_and_acceleration_read_and_set(rig: Rig) -> None:
    assert (rig.client.speed, rig.client.acceleration) == (20.0, 80.0)
    rig.homed()
    rig.client.speed = 10.0
    rig.accepted()
    assert rig.client.speed == 10.0
    rig.client.reset()  # what its DAQ_Move plugin sends on close: back to NOT REFERENCED
    rig.run_s(0.1)
    assert rig.state() == "0A" and rig.client.speed == 20.0  # the saved parameters again


def test_a_two_digit_address_breaks_its_replies() -> None:
    # its query() drops three characters, an echo of a one-digit address and the command;
    # the manual's echo of address 12 is "12TP", so the value loses its first character
    clock = VirtualClock()
    sim = Smc100Simulator(clock, address=12, start_deg=START_DEG, record=True)
    with PtyServer(sim) as server:
        client = SMC100(server.port, dev_number=12)
        try:
            assert client.query("TP") == "P0"
            assert sim.transcript[-1] == (b"12TP", b"12TP0\r\n")
            with pytest.raises(ValueError):
                client.position  # noqa: B018 - the property is the query
        finally:
            client.close()
