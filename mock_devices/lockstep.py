"""The mock vessel in lockstep with the loop: the vessel's end of :mod:`asvops.runtime.lockstep`.

The vessel owns virtual time (integer nanoseconds). It waits for the loop's request ``A <T> <gen>:<tx> …``,
reads exactly the ``tx`` bytes the loop has written to each port since the last request, and moves on through
its events in time order until ``T``:

- plant steps, on a fixed grid (``step_s``); the step from t_k to t_k+1 is computed at t_k with the thrust
  commanded then, so the pose at any moment in between is known (GPS epochs are exact, as a PPS-locked
  receiver's are); at each grid point the emulators' timers run (AX3500 watchdog, hub status) and the compass
  emits what is due;
- GPS epochs at n / rate;
- fault starts and ends;
- each byte from the loop reaching its device, one character time after the previous one (start bit, data
  bits, parity, stop bits at the port's baud rate): a 9600 baud 7E1 AX3500 command of five characters takes
  5.2 ms, and what the device answers goes back on the wire the same way (an AX3500 echoes each character as
  it arrives, then ``+``). A device that acts only at a line end (the hub) gets a line's bytes together when
  its last one is through: what it does is the same, without an event for every character of every command;
- bytes reaching the loop: output is delivered to the pty when its last character is through, a line at a
  time (an answer to a command as one piece, echo and acknowledgement together). At the first such delivery
  the vessel stops and answers ``T <t> <gen>:<n> … <x> <y> <ψ> <u> <v> <r>`` (how many bytes it has written on
  each pty, then the truth: pose at t and body velocity, for the recording's ``/mock/truth``), because the
  loop may react to them at t. Otherwise it answers at ``T``. The first answer with a new pty (a port back from
  a ``port_close`` fault) says its path too, ``<gen>:<n>:<path>``: the kernel gives it whichever number is
  free then, which depends on every other pty on the machine, so the loop cannot know it otherwise.

``pace`` K (``--speed K``) holds each event back until K × the wall time since the first request, so a person
can watch; None (``--speed max``) runs as fast as the CPU allows. Either way the same bytes come at the same
virtual times.
"""

from __future__ import annotations

import logging
import math
import os
import select
import threading
import time
from collections import deque

from asvops.core.plant import step as plant_step
from asvops.errors import DeviceError

__all__ = ["LockstepServer", "char_ns"]

log = logging.getLogger(__name__)

NS = 1_000_000_000
# devices that act on the loop's bytes only at a line end: the hub parses $PASVT sentences, the GPS ignores input
LINE_DEVICES = frozenset({"rabbit", "gps"})
REAL_IO_TIMEOUT_S = 10.0  # the loop's bytes are in the pty when it asks; this only catches a broken pty


def char_ns(baudrate: int, bytesize: int = 8, parity: str = "N", stopbits: float = 1) -> int:
    """Nanoseconds one character takes on the line: start bit, data bits, parity bit, stop bits."""
    bits = 1 + int(bytesize) + (0 if str(parity).upper() == "N" else 1) + float(stopbits)
    return int(round(bits * NS / int(baudrate)))


class _Wire:
    """One port's two directions in virtual time. ``lines``: the device acts on what the loop sends only at a
    line end (CR or LF), so the bytes of a line reach it together, at the time of its last one (module notes)."""

    def __init__(self, char: int, lines: bool = False) -> None:
        self.char = char
        self.lines = lines
        self.fed = False                          # a byte of this generation has reached the device
        self.gen = 0
        self.out_free = 0                         # when the line towards the loop is free
        self.segments: deque[list] = deque()      # [end_ns, bytearray], not yet delivered, in order
        self.in_free = 0                          # when the line from the loop is free
        self.arrivals: deque[tuple[int, bytes]] = deque()  # (ns, bytes) from the loop, in order
        self.delivered = 0                        # bytes put on the pty (this generation)
        self.received = 0                         # bytes read from the pty (this generation)
        self.told = 0                             # the generation whose path the loop has been told

    def reset(self, gen: int) -> None:
        """A new pty (the first, or a reopened one): counts start again. Output queued while it was closed was
        dropped when written; what is queued now is for this one."""
        self.gen = gen
        self.arrivals.clear()
        self.delivered = self.received = 0
        self.fed = False

    def send(self, data: bytes, t: int) -> None:
        """Queue ``data`` produced at ``t``: back to back after what is still on the line; a new piece after
        each line feed, else joined to the piece still being sent (an echo and its ``+``)."""
        start = 0
        while start < len(data):
            end = data.find(b"\n", start) + 1 or len(data)
            chunk = data[start:end]
            begin = max(t, self.out_free)
            self.out_free = begin + len(chunk) * self.char
            last = self.segments[-1] if self.segments else None
            if last is not None and not last[1].endswith(b"\n") and last[0] >= t:
                last[0] = self.out_free
                last[1] += chunk
            else:
                self.segments.append([self.out_free, bytearray(chunk)])
            start = end

    def receive(self, data: bytes, t: int) -> None:
        """Queue what the loop wrote at ``t``: each byte reaches the device one character time after the last,
        a line-oriented device's by the line (the first byte of a generation alone: a device may start its
        clocks at the first byte it sees)."""
        at = max(t, self.in_free)
        for piece in (self._lines(data) if self.lines else (data[i:i + 1] for i in range(len(data)))):
            at += self.char * len(piece)
            self.arrivals.append((at, piece))
        self.in_free = at

    def _lines(self, data: bytes) -> list[bytes]:
        pieces, start = [], 0
        if data and not self.fed:
            self.fed = True
            pieces.append(data[:1])
            start = 1
        for i in range(start, len(data)):
            if data[i] == 0x0D or data[i] == 0x0A:
                pieces.append(data[start:i + 1])
                start = i + 1
        if start < len(data):
            pieces.append(data[start:])
        return pieces


class LockstepServer:
    """Serve ``vessel`` (a :class:`~mock_devices.vessel.MockVessel`) in lockstep over the two pipe fds.

    Construct it before ``vessel.start(serve=False)``, so even the controllers' power-up ``OK`` goes over
    the simulated wire; then :meth:`serve` until the loop closes the channel or ``stop`` is set."""

    def __init__(self, vessel, read_fd: int, write_fd: int, *, pace: float | None = None) -> None:
        self.v = vessel
        self._r = read_fd
        self._w = write_fd
        self.pace = pace
        self.now = 0
        self.dt = int(round(vessel.options.step_s * NS))
        self._grid = 0  # the plant's state is at grid·dt (computed one step ahead, see the module notes)
        self._wall0: float | None = None
        self._buf = bytearray()
        self.requests = 0
        prof = vessel.profile
        d = prof.devices
        settings = {"gps": d.gps, "compass": d.compass, "rabbit": d.rabbit}
        self.wires: dict[str, _Wire] = {}
        for name, dev in vessel.devices.items():
            port = settings.get(name) if not name.startswith("roboteq") else (
                d.roboteq[int(name[7:])] if int(name[7:]) < len(d.roboteq) else None)
            if port is None:  # the drivers' defaults
                char = char_ns(9600, 7, "E", 1) if name.startswith("roboteq") else char_ns(115200)
            else:
                char = char_ns(port.baudrate, port.bytesize, port.parity, port.stopbits)
            wire = _Wire(char, lines=name in LINE_DEVICES)
            self.wires[name] = wire
            dev.schedule = lambda data, w=wire: w.send(data, self.now)
        vessel.virtual_now = lambda: self.now / NS
        vessel.io_clock_ns = lambda: self.now
        self.order = list(vessel.devices)
        self._told: list[bytes | None] = [None] * len(self.order)  # each port's last ``gen:tx`` from the loop
        self._last_guard = 0.0

    # ---- the channel -------------------------------------------------------------------------------------

    def serve(self, stop: threading.Event) -> None:
        """Answer requests until the loop closes the channel (EOF) or ``stop`` is set."""
        while not stop.is_set():
            line = self._request(stop)
            if line is None:
                return
            fields = line.split()
            if len(fields) != 2 + len(self.order) or fields[0] != b"A":
                raise DeviceError(f"lockstep: unexpected request {line[:200]!r}")
            until = int(fields[1])
            if self._wall0 is None:
                self._wall0 = time.monotonic()
            for i, (name, f) in enumerate(zip(self.order, fields[2:])):
                if f != self._told[i]:  # the same count as last time: the loop wrote nothing to this port
                    self._told[i] = f
                    g, _, n = f.partition(b":")
                    self._take(name, int(g), int(n))
            self.requests += 1
            self._advance(max(until, self.now))
            os.write(self._w, self._reply())
            wall = time.monotonic()
            if wall - self._last_guard >= 0.02:
                self._last_guard = wall
                for dev in self.v.devices.values():
                    dev.guard_termios()

    def _request(self, stop: threading.Event) -> bytes | None:
        while True:
            i = self._buf.find(b"\n")
            if i >= 0:
                line = bytes(self._buf[:i])
                del self._buf[:i + 1]
                return line
            ready = select.select([self._r], [], [], 0.2)[0]
            if stop.is_set():
                return None
            if not ready:
                continue
            chunk = os.read(self._r, 4096)
            if not chunk:
                return None
            self._buf += chunk

    def _reply(self) -> bytes:
        parts = []
        for name in self.order:
            dev, wire = self.v.devices[name], self._wire(name)
            if dev.pty is None:
                parts.append(f"{wire.gen}:-")
            elif wire.told != wire.gen:
                wire.told = wire.gen
                parts.append(f"{wire.gen}:{wire.delivered}:{dev.pty.path}")
            else:
                parts.append(f"{wire.gen}:{wire.delivered}")
        x, y, psi = self.v._pose_at(self.now / NS)
        u, v, r = (float(c) for c in self.v._state.nu)
        truth = " ".join(f"{c!r}" for c in (x, y, psi, u, v, r))
        return f"T {self.now} {' '.join(parts)} {truth}\n".encode("ascii")

    def _wire(self, name: str) -> _Wire:
        """The device's wire, reset when its pty is a new one (a port_close fault ended)."""
        wire = self.wires[name]
        gen = len(self.v.devices[name].paths)
        if gen != wire.gen:
            wire.reset(gen)
        return wire

    def _take(self, name: str, gen: int, tx: int) -> None:
        """Read what the loop wrote to ``name`` since the last request; it starts on the wire now."""
        dev, wire = self.v.devices[name], self._wire(name)
        if dev.pty is None or gen != wire.gen:
            return  # written to a pty that is gone
        need = tx - wire.received
        got = bytearray()
        deadline = time.monotonic() + REAL_IO_TIMEOUT_S
        while len(got) < need:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([dev.pty.master], [], [], left)[0]:
                raise DeviceError(f"lockstep: {name}: the loop wrote {need} bytes, {len(got)} arrived")
            got += dev.read()
        wire.received += len(got)
        wire.receive(bytes(got), self.now)

    # ---- virtual time ------------------------------------------------------------------------------------

    def _advance(self, until: int) -> None:
        v = self.v
        wires = self.wires.values()
        while True:
            t = min(self._due(until), min((w.arrivals[0][0] for w in wires if w.arrivals), default=until + 1),
                    min((w.segments[0][0] for w in wires if w.segments), default=until + 1))
            if t > until:
                self.now = until
                return
            self._hold_until(t)
            self.now = t
            ts = t / NS
            v._transitions(ts + 1e-9)  # a fault due at t fires at t, whatever the rounding to ns
            if t == self._grid * self.dt:
                self._plant_step(ts)
            self._arrive(t, ts)
            while self._gps_time() <= t:
                te = v._gps_next / v.gps_rate_hz
                v._gps_next += 1
                self._epoch(te)
            if self._deliver(t) or self._bytes_only(until):
                return

    def _due(self, until: int) -> int:
        """The next moment something other than bytes is due: a plant step, a GPS epoch, a fault, ``until``."""
        return min(self._grid * self.dt, self._gps_time(), self._fault_time(), until + 1)

    def _bytes_only(self, until: int) -> bool:
        """The moments at which only bytes from the loop reach their devices (most moments: a command's
        characters, one by one), taken as :meth:`_advance` takes them, without its bookkeeping of the other
        events, none of which is due. Stops before anything else is due; True if it delivered."""
        v = self.v
        wires = self.wires.values()
        t_due = self._due(until)
        faults_next = v.schedule.next_time()
        while True:
            t = min((w.arrivals[0][0] for w in wires if w.arrivals), default=t_due)
            if t >= t_due or any(w.segments and w.segments[0][0] <= t for w in wires):
                return False
            self._hold_until(t)
            self.now = t
            ts = t / NS
            v._transitions(ts + 1e-9)
            self._arrive(t, ts)
            if v.schedule.next_time() != faults_next:  # a fault fired: its end is the next thing due
                return self._deliver(t)

    def _arrive(self, t: int, ts: float) -> None:
        """Feed each device the bytes from the loop that have reached it by ``t``."""
        for name, wire in self.wires.items():
            if wire.arrivals and wire.arrivals[0][0] <= t:
                data = bytearray()
                while wire.arrivals and wire.arrivals[0][0] <= t:
                    data += wire.arrivals.popleft()[1]
                dev = self.v.devices[name]
                if dev.pty is not None:
                    self.v._feed(dev, bytes(data), ts)

    def _deliver(self, t: int) -> bool:
        """Put on the ptys every piece of output whose last character is through by ``t``; True if any."""
        delivered = False
        for name, wire in self.wires.items():
            while wire.segments and wire.segments[0][0] <= t:
                _, data = wire.segments.popleft()
                wire.delivered += self.v.devices[name].put(bytes(data))
                delivered = True
        return delivered

    def _hold_until(self, t: int) -> None:
        if self.pace is None or self._wall0 is None:
            return
        left = self._wall0 + t / NS / self.pace - time.monotonic()
        if left > 0:
            time.sleep(left)

    def _gps_time(self) -> int:
        return int(round(self.v._gps_next * NS / self.v.gps_rate_hz))

    def _fault_time(self) -> int:
        nxt = self.v.schedule.next_time()
        return math.ceil(nxt * NS) if nxt < math.inf else 1 << 62

    def _plant_step(self, ts: float) -> None:
        v = self.v
        v._prev = v._state
        v._state = plant_step(v.params, v._state, v._tau_cmd, self.dt / NS)
        self._grid += 1
        for i, emu in enumerate(v.roboteq):
            v.devices[f"roboteq{i}"].write(emu.tick(ts))
        if v.hub is not None:
            v.devices["rabbit"].write(v.hub.tick(ts))
        v._tau_cmd = v._command_thrust()
        v._emit_compass(ts)

    def _epoch(self, te: float) -> None:
        """One GPS epoch, unless the line is still busy with the last one (a receiver whose output does not
        fit its baud rate drops epochs)."""
        wire = self.wires["gps"]
        period = NS / self.v.gps_rate_hz
        if wire.out_free - self.now > period:
            self.v._event("gps_epoch_dropped", te, reason="the previous epoch is still on the line: the GPS "
                          "port's baud rate cannot carry this rate")
            return
        self.v._emit_epoch(te)
