"""One small interface over the two ways of driving thrusters: AX3500s directly, or the hub.

The loop calls :meth:`Motors.command` with newtons once per cycle (it never blocks: the drivers' own threads
do the serial I/O), reads :meth:`Motors.faults` and drains :meth:`Motors.events`; :meth:`Motors.stop_all`
zeroes every thruster at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import numpy as np

from asvops.clock import MONOTONIC, Clock
from asvops.devices.port import Tap, open_url, tapped_opener
from asvops.devices.rabbit import RabbitHub
from asvops.devices.roboteq import AX3500, MotorBank, ThrusterWiring
from asvops.devices.thrust_map import ThrustMap
from asvops.errors import DeviceError


@dataclass(frozen=True)
class MotorEvent:
    time: float  # monotonic, the drivers' clock
    device: str
    kind: str
    detail: str


class Motors(Protocol):
    n: int
    kind: str

    def command(self, thrust_n: np.ndarray) -> np.ndarray: ...
    def stop_all(self, wait: float = 0.2) -> bool: ...
    def keep_zero(self) -> None: ...
    def faults(self) -> tuple[bool, ...]: ...
    def events(self) -> list[MotorEvent]: ...
    def last_change(self) -> float | None: ...
    def close(self) -> None: ...


class RoboteqMotors:
    """Thrusters on AX3500s: commands are counts 0..127 in each thruster's forward letter."""

    kind = "roboteq"

    def __init__(self, bank: MotorBank) -> None:
        self.bank = bank
        self.n = bank.n

    def command(self, thrust_n: np.ndarray) -> np.ndarray:
        return self.bank.command(thrust_n)

    def stop_all(self, wait: float = 0.2) -> bool:
        return self.bank.stop_all(wait)

    def keep_zero(self) -> None:
        """Nothing to do: the AX3500 writers refresh every channel well inside the watchdog."""

    def faults(self) -> tuple[bool, ...]:
        return self.bank.faults()

    def events(self) -> list[MotorEvent]:
        return [MotorEvent(e.time, ctl.name, e.kind, e.detail) for ctl in self.bank.controllers for e in ctl.events()]

    def last_change(self) -> float | None:
        """When the newest changed command had reached its controller (see AX3500.last_change)."""
        return max((t for t in (c.last_change() for c in self.bank.controllers) if t is not None), default=None)

    def close(self) -> None:
        self.bank.close()


KEEPALIVE_S = 0.25  # a quarter of the controllers' 1 s watchdog


class HubMotors:
    """Thrusters behind the hub: one frame per cycle, commands in per-mille of full thrust."""

    kind = "rabbit"

    def __init__(self, hub: RabbitHub, maps: Sequence[ThrustMap]) -> None:
        self.hub = hub
        self.maps = tuple(maps)
        self.n = hub.n

    def command(self, thrust_n: np.ndarray) -> np.ndarray:
        permille = np.array([m.permille_for(x) for m, x in zip(self.maps, thrust_n)], dtype=np.int64)
        self.hub.send(permille)
        return permille

    def stop_all(self, wait: float = 0.2) -> bool:
        return self.hub.stop_all(wait)

    def keep_zero(self) -> None:
        """While nothing moves (pre-flight, until the first tick), another all-zero frame whenever the last
        one is a keep-alive period old, so the hub's 1 s watchdog never trips between the pre-flight's zero and
        the loop's first command. Only zeros: a loop that stops sending thrust must still trip the watchdog."""
        last = self.hub.last_frame
        if last is not None and not any(last[1]) and self.hub.clock.now() - last[0] >= KEEPALIVE_S:
            try:
                self.hub.send([0] * self.n)
            except DeviceError:
                pass  # the pre-flight's own checks report a hub that is gone

    def faults(self) -> tuple[bool, ...]:
        status = self.hub.status
        if status.sent > 0 and not status.responding:
            return (True,) * self.n  # the hub itself is gone: no thruster can be trusted
        return status.faulty

    def events(self) -> list[MotorEvent]:
        return [MotorEvent(e.time, self.hub.name, e.kind, e.detail) for e in self.hub.events()]

    def last_change(self) -> float | None:
        """When the newest frame had reached the hub (every cycle sends one)."""
        return self.hub.last_sent_at

    def close(self) -> None:
        self.hub.close()


def thrust_maps(thrusters: Sequence) -> tuple[ThrustMap, ...]:
    """Each profile thruster's map: its measured curve, or thrust proportional to duty."""
    maps = []
    for t in thrusters:
        if t.curve is None:
            maps.append(ThrustMap.linear(t.tau_max_n))
        else:
            maps.append(ThrustMap(np.array(t.curve.duty), np.array(t.curve.thrust_n), t.curve.deadband_n))
    return tuple(maps)


def open_motors(profile, kind: str, urls: Sequence[str], *, tap_for: Callable[[str], Tap | None] = lambda name: None,
                time_scale: float = 1.0, clock: Clock = MONOTONIC,
                opener: Callable[..., object] = open_url, virtual_time: bool = False) -> Motors:
    """Open the profile's thrusters as wired by ``kind`` ("roboteq": one URL per AX3500; "rabbit": one URL).

    ``time_scale`` > 1 (a mock vessel running K× faster on the wall clock) shortens the keep-alive so the
    controllers' 1 s watchdog, which then lasts 1/K s of wall time, still never trips. ``tap_for(name)`` gives
    each port's raw-byte tap for the recording. ``clock`` and ``opener`` are the drivers' clock and ports (a
    lockstep mock's virtual ones). ``virtual_time``: on a virtual clock every timed wait costs the vessel a
    step, so the drivers block until bytes come instead of polling every few milliseconds (an unprompted
    AX3500 ``W`` is then seen at the next keep-alive, at most 0.25 s later).
    """
    maps = thrust_maps(profile.thrusters)
    if kind == "roboteq":
        wiring = [ThrusterWiring(t.controller, t.channel, t.forward_upper) for t in profile.thrusters]
        ports = profile.devices.roboteq
        controllers = []
        try:
            for i, url in enumerate(urls):
                port = ports[i] if i < len(ports) else None
                name = f"roboteq{i}"
                settings = {} if port is None else dict(baudrate=port.baudrate, bytesize=port.bytesize,
                                                        parity=port.parity, stopbits=port.stopbits)
                timing = (dict(poll_interval=0.05, idle_poll=0.25) if virtual_time else {})
                ctl = AX3500(url, name=name, keepalive_period=min(0.25, 0.25 / time_scale),
                             opener=tapped_opener(tap_for(name), opener), clock=clock, **timing, **settings)
                controllers.append(ctl)
                ctl.enter_serial_mode()
                # its zeros at once: the next controller's serial-mode entry takes half a second, and this
                # one's 1 s watchdog counts from now
                for w in wiring:
                    if w.controller == i:
                        ctl.set(w.channel, 0, reverse=not w.forward_upper)
                ctl.start()
            bank = MotorBank(controllers, wiring, maps)
            bank.start()
        except BaseException:
            for ctl in controllers:
                ctl.close(stop_motors=False)
            raise
        return RoboteqMotors(bank)
    if kind == "rabbit":
        if len(urls) != 1:
            raise DeviceError(f"the hub is one port, got {len(urls)}: {list(urls)}")
        port = profile.devices.rabbit
        settings = {} if port is None else dict(baudrate=port.baudrate, bytesize=port.bytesize, parity=port.parity,
                                                stopbits=port.stopbits)
        hub = RabbitHub(urls[0], len(profile.thrusters), name="rabbit",
                        opener=tapped_opener(tap_for("rabbit"), opener), clock=clock,
                        **(dict(read_timeout=None) if virtual_time else {}), **settings)
        return HubMotors(hub, maps)
    raise DeviceError(f"unknown motor wiring {kind!r}; expected roboteq or rabbit")
