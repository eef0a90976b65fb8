"""Lockstep with the mock vessel: one virtual clock for the vessel and the loop, through the real serial ports.

The mock vessel owns virtual time. The loop's threads (the loop itself, the GPS and compass readers, the
motor drivers' writers) wait only through :class:`LockstepClock`; when every one of them is waiting, the
clock asks the vessel to advance to the earliest deadline anyone waits for. The vessel steps its physics,
carries the bytes on every port at the port's line speed, and stops early at the first moment it delivers
bytes to the loop (someone may react to them), then says how far it got and how many bytes it has written on
each port. The readers blocked on those ports wake, read exactly that many bytes (so no byte is in flight
when time moves), and once everyone waits again the next step is asked for. Bytes the loop writes are counted
too, and the vessel reads exactly those before it moves: a motor command written at virtual time t starts on
the wire at t and its echo comes back at the time the real line speed gives.

**The channel** is a pair of anonymous pipes inherited by the mock process (``--lockstep-fds``): no socket,
nothing another process can reach, strict ordering, and end-of-file on either side the moment the other dies,
so neither can hang on a dead partner. One line each way per step, in ASCII:

    loop → vessel   A <T_ns> <gen>:<tx> …      advance to T at most; the loop has written tx bytes per port
    vessel → loop   T <t_ns> <gen>:<n>[:<path>]|- … x y ψ u v r
                                               now at t ≤ T; n bytes written per port (``-``: port closed),
                                               with the pty's path the first time a generation is open;
                                               the truth at t (pose in the mission frame, body velocity)

``gen`` counts a port's openings on the vessel (a ``port_close`` fault makes a new pty), so counts of a pty
that is gone are never mistaken for the new one's. A reopened port is opened at the path the vessel said: the
kernel numbers a new pty by whatever else on the machine holds ptys at that moment, so the old path may be
gone or, worse, someone else's. Times are integer nanoseconds, so every run adds them up the same way.

**Determinism**: nothing here reads the wall clock, and one thread of the run runs at a time. A thread that
is woken (its deadline came, or it was notified) joins a queue and runs when the one running waits: threads
due at the same instant run one after the other in the order they began to wait, whatever the operating
system's scheduler or the machine's load would have chosen. (Without this a motor driver's keep-alive and the
loop's stop, due at the same virtual instant, wrote their bytes in either order.) The loop also calls
:meth:`LockstepClock.settle` before it drains its inputs, so a tick sees everything delivered up to its time.
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
from collections import deque
from typing import Callable

import serial

from asvops.errors import DeviceError

__all__ = ["LockstepClock", "LockstepPort", "MockLink", "MockLinkError", "share_one_cpu"]

INF = math.inf
MAX_HOP_NS = 1_000_000_000  # never ask for more than 1 s at once: the vessel answers for each second anyway
REAL_READ_TIMEOUT_S = 10.0  # the bytes the vessel says it wrote are in the pty: this only catches a broken pty


class MockLinkError(DeviceError):
    """The mock vessel's end of the lockstep channel closed or said something unexpected."""


class MockLink:
    """The loop's end of the lockstep pipes (module notes): :meth:`advance` is one step."""

    def __init__(self, read_fd: int, write_fd: int, devices: list[str], pid: int | None = None) -> None:
        self._r = os.fdopen(read_fd, "rb", buffering=0)
        self._w = write_fd
        self.devices = list(devices)
        self.pid = pid  # the vessel's process, when known (share_one_cpu)
        self._buf = bytearray()
        self.steps = 0

    def advance(self, until_ns: int, tx: list[tuple[int, int]]
                ) -> tuple[int, list[tuple[int, int | None, str | None]], tuple[float, ...]]:
        parts = " ".join(f"{g}:{n}" for g, n in tx)
        try:
            os.write(self._w, f"A {until_ns} {parts}\n".encode("ascii"))
            line = self._readline()
        except OSError as e:
            raise MockLinkError(f"the mock vessel's lockstep channel failed: {e}") from None
        self.steps += 1
        fields = line.split()
        n = len(self.devices)
        try:
            if len(fields) != 8 + n or fields[0] != b"T":
                raise ValueError("wrong field count")
            counts: list[tuple[int, int | None, str | None]] = []
            for f in fields[2:2 + n]:
                g, _, rest = f.partition(b":")
                c, colon, path = rest.partition(b":")
                counts.append((int(g), None if c == b"-" else int(c), path.decode() if colon else None))
            return int(fields[1]), counts, tuple(float(x) for x in fields[2 + n:])
        except ValueError:
            raise MockLinkError(f"the mock vessel said {bytes(line)[:200]!r} (expected "
                                f"'T <ns> <gen>:<count>[:<path>] …' for {n} ports, then six truth values)") from None

    def _readline(self) -> bytes:
        while True:
            i = self._buf.find(b"\n")
            if i >= 0:
                line = bytes(self._buf[:i])
                del self._buf[:i + 1]
                return line
            chunk = self._r.read(4096)
            if not chunk:
                raise MockLinkError("the mock vessel closed the lockstep channel (it stopped or crashed)")
            self._buf += chunk

    def close(self) -> None:
        for close in (lambda: os.close(self._w), self._r.close):
            try:
                close()
            except OSError:
                pass


def share_one_cpu(pids: list[int]) -> Callable[[], None]:
    """Pin this process and the processes ``pids`` (every thread of each) to the CPU this thread runs on; return
    what restores this process's threads to the CPUs they had (the others are the vessel's, which ends with the
    run). A no-op where the system cannot (not Linux, one CPU allowed, refused).

    Why: in lockstep one side runs at a time, so a second CPU cannot make it faster; it only makes every hand-over
    (the channel's line, a thread's turn, a pty's bytes) wake another CPU from idle, which costs tens of
    microseconds on a bare machine and more in a virtual one. Measured on a two-core virtual machine,
    ``tank-setpoint --mock --speed max`` took a quarter less wall time and CPU with both processes on one CPU.
    The pin is taken after the start-up, which does run side by side (the vessel's imports and the loop's)."""
    if not hasattr(os, "sched_setaffinity"):
        return lambda: None
    try:
        original = os.sched_getaffinity(0)
        with open("/proc/thread-self/stat", "rb") as f:
            cpu = int(f.read().rsplit(b")", 1)[1].split()[36])  # field 39, "processor": where it last ran
    except (OSError, ValueError, IndexError):
        return lambda: None
    if len(original) < 2 or cpu not in original:
        return lambda: None
    for pid in (os.getpid(), *pids):
        for tid in _tasks(pid):
            try:
                os.sched_setaffinity(tid, {cpu})
            except OSError:  # a thread that just ended; a process that is not ours
                pass

    def restore() -> None:
        for tid in _tasks(os.getpid()):
            try:
                os.sched_setaffinity(tid, original)
            except OSError:
                pass

    return restore


def _tasks(pid: int) -> list[int]:
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except (OSError, ValueError):
        return []


class _Waiter:
    __slots__ = ("lock", "deadline", "cond", "settle", "notified")

    def __init__(self, deadline: float, cond: "_Condition | None", settle: bool) -> None:
        self.lock = threading.Lock()
        self.lock.acquire()
        self.deadline = deadline
        self.cond = cond
        self.settle = settle
        self.notified = False


class _Condition:
    """``threading.Condition`` on the clock's one lock; ``wait(timeout)`` counts virtual seconds."""

    def __init__(self, clock: "LockstepClock") -> None:
        self._clock = clock
        self._waiters: deque[_Waiter] = deque()

    def __enter__(self) -> "_Condition":
        self._clock._lock.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self._clock._lock.release()

    def acquire(self, blocking: bool = True, timeout: float = -1) -> bool:
        return self._clock._lock.acquire(blocking, timeout)

    def release(self) -> None:
        self._clock._lock.release()

    def wait(self, timeout: float | None = None) -> bool:
        return self._clock._wait(self, self._clock._deadline(timeout))

    def wait_for(self, predicate: Callable[[], object], timeout: float | None = None):
        result = predicate()
        if result:
            return result
        clock = self._clock
        end = clock._deadline(timeout)
        while not result and clock._now_ns < end:
            clock._wait(self, end)
            result = predicate()
        return result

    def notify(self, n: int = 1) -> None:
        if self._waiters:
            for _ in range(min(n, len(self._waiters))):
                self._clock._wake(self._waiters[0], True)
            self._clock._advance()  # from outside the run (a signal handler's stop): someone must take over

    def notify_all(self) -> None:
        if self._waiters:
            while self._waiters:
                self._clock._wake(self._waiters[0], True)
            self._clock._advance()


class _Event:
    def __init__(self, clock: "LockstepClock") -> None:
        self._cond = _Condition(clock)
        self._flag = False

    def is_set(self) -> bool:
        return self._flag

    def set(self) -> None:
        with self._cond:
            self._flag = True
            self._cond.notify_all()

    def clear(self) -> None:
        with self._cond:
            self._flag = False

    def wait(self, timeout: float | None = None) -> bool:
        with self._cond:
            return bool(self._cond.wait_for(lambda: self._flag, timeout))


class _PortState:
    __slots__ = ("gen", "path", "announced", "consumed", "tx", "closed", "cond")

    def __init__(self, clock: "LockstepClock") -> None:
        self.gen = 1  # the vessel's ptys start at their first opening
        self.path: str | None = None  # where this generation's pty is (the vessel says; the first: bind_paths)
        self.announced = 0  # bytes the vessel has written on this pty (its current generation)
        self.consumed = 0   # of those, read by the loop
        self.tx = 0         # bytes the loop has written to it
        self.closed = False
        self.cond = _Condition(clock)


class LockstepClock:
    """The mock vessel's virtual time, for every thread of the run (module notes).

    ``link`` is the channel to the vessel (None: no vessel, time jumps straight to each deadline, which tests
    use). ``devices`` names the vessel's ports in its order; :meth:`opener` opens them as
    :class:`LockstepPort`. Threads take part by being started with :meth:`start_thread`, or, for the calling
    thread, with :meth:`attach`.
    """

    def __init__(self, link: MockLink | None = None, devices: list[str] | None = None) -> None:
        self._lock = threading.RLock()
        self._now_ns = 0
        self._running = 0  # threads of the run that are not waiting: 1 at most, once started
        self._waiters: list[_Waiter] = []
        self._ready: deque[_Waiter] = deque()  # woken, in the order they were woken, to run one at a time
        self._advancing = False
        self._local = threading.local()
        self._exit = _Condition(self)
        self._threads: set[threading.Thread] = set()
        self.link = link
        self.devices = list(devices if devices is not None else (link.devices if link is not None else []))
        self._ports = [_PortState(self) for _ in self.devices]
        self._paths: dict[str, int] = {}
        self.error: str | None = None  # why the vessel cannot be reached any more
        self.truth: tuple[float, ...] | None = None  # the vessel's (x, y, ψ, u, v, r) at now, from its last answer

    # ---- the Clock interface -----------------------------------------------------------------------------

    def now(self) -> float:
        return self._now_ns * 1e-9

    def now_ns(self) -> int:
        return self._now_ns

    def condition(self) -> _Condition:
        return _Condition(self)

    def event(self) -> _Event:
        return _Event(self)

    def sleep(self, seconds: float) -> None:
        cond = _Condition(self)
        with cond:
            end = self._deadline(seconds)
            while self._now_ns < end:
                self._wait(cond, end)

    def start_thread(self, target: Callable[[], object], name: str) -> threading.Thread:
        turn = _Waiter(INF, None, False)

        def run() -> None:
            turn.lock.acquire()  # its turn: it starts when the thread that started it waits
            self._local.participant = True
            try:
                target()
            finally:
                with self._lock:
                    self._running -= 1
                    self._threads.discard(threading.current_thread())
                    self._exit.notify_all()
                    self._advance()

        thread = threading.Thread(target=run, name=name, daemon=True)
        with self._lock:
            self._threads.add(thread)
            self._ready.append(turn)  # time must not move before it first waits
            thread.start()
            self._advance()
        return thread

    def join(self, thread: threading.Thread | None, timeout: float) -> None:
        if thread is None or thread is threading.current_thread():
            return
        with self._exit:
            end = self._deadline(timeout)
            while thread in self._threads and self._now_ns < end:
                self._wait(self._exit, end)

    def settle(self) -> None:
        """Return once every other thread of the run waits (everything due now has been handled)."""
        with self._lock:
            self._wait(None, INF, settle=True)

    def attach(self) -> None:
        """Make the calling thread take part (the loop's own thread), once it is its turn."""
        with self._lock:
            if getattr(self._local, "participant", False):
                return
            self._local.participant = True
            turn = _Waiter(INF, None, False)
            self._ready.append(turn)
            self._advance()  # nobody runs: the first in the queue goes on (its lock released)
            saved = self._lock._release_save()
            try:
                turn.lock.acquire()
            finally:
                self._lock._acquire_restore(saved)

    def detach(self) -> None:
        with self._lock:
            if getattr(self._local, "participant", False):
                self._local.participant = False
                self._running -= 1
                self._advance()

    # ---- ports ---------------------------------------------------------------------------------------------

    def bind_paths(self, paths: dict[str, int]) -> None:
        """Which port index each URL the drivers will open is (the vessel's ports file, so also where each
        port's first pty is)."""
        self._paths = dict(paths)
        for url, index in paths.items():
            self._ports[index].path = url

    def opener(self, url: str, **kw: object) -> "LockstepPort":
        """``serial_for_url`` for the vessel's ports, as a :class:`LockstepPort` (DeviceError on failure)."""
        index = self._paths.get(url)
        if index is None:
            raise DeviceError(f"{url}: not a port of the mock vessel ({', '.join(self._paths) or 'none'})")
        with self._lock:
            st = self._ports[index]
            if st.closed:
                raise DeviceError(f"{url}: cannot open serial port: the mock vessel closed it")
            path = st.path  # the current pty (module notes); the vessel cannot change it while this thread runs
        try:
            # the pty itself, not pyserial's open: that flushes the input, and bytes the vessel delivered
            # before the open (counted, and still in the pty) would be lost without the count knowing
            fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        except OSError as e:
            raise DeviceError(f"{url}: cannot open serial port: {e}") from None
        return LockstepPort(self, index, url, fd, kw)

    # ---- the scheduler (lock held) -----------------------------------------------------------------------

    def _deadline(self, timeout: float | None) -> float:
        """The virtual ns at which a wait of ``timeout`` s from now ends (a part of a ns counts as one)."""
        return INF if timeout is None else self._now_ns + max(0, math.ceil(timeout * 1e9))

    def _wait(self, cond: _Condition | None, deadline: float, settle: bool = False) -> bool:
        """Block until notified (True), until virtual time reaches ``deadline`` (ns; False) or, with
        ``settle``, until everyone else waits. The lock is held (it is released meanwhile)."""
        if not getattr(self._local, "participant", False):
            raise RuntimeError(f"{threading.current_thread().name}: waits on the lockstep clock without taking part "
                               "(start it with clock.start_thread or call clock.attach)")
        if deadline <= self._now_ns and not settle:
            return False
        w = _Waiter(deadline, cond, settle)
        self._waiters.append(w)
        if cond is not None:
            cond._waiters.append(w)
        self._running -= 1
        self._advance()
        saved = self._lock._release_save()
        try:
            w.lock.acquire()
        finally:
            self._lock._acquire_restore(saved)
        return w.notified

    def _wake(self, w: _Waiter, notified: bool) -> None:
        """(lock held) ``w`` joins the queue of threads to run."""
        self._waiters.remove(w)
        if w.cond is not None:
            w.cond._waiters.remove(w)
        w.notified = notified
        self._ready.append(w)

    def _advance(self) -> None:
        """(lock held) Nobody runs: hand the turn to the first woken thread; else wake the settlers; else move
        time to the earliest deadline (asking the vessel) and wake those due, in the order they began waiting."""
        if self._advancing:  # a notify from inside _step: the loop below hands the turn on when it is done
            return
        self._advancing = True
        try:
            self._advance_locked()
        finally:
            self._advancing = False

    def _advance_locked(self) -> None:
        while self._running == 0:
            if self._ready:
                self._running = 1
                self._ready.popleft().lock.release()
                return
            if not self._waiters:
                return
            settlers = [w for w in self._waiters if w.settle]
            if settlers:
                for w in settlers:
                    self._wake(w, True)
                continue
            target = min(w.deadline for w in self._waiters)
            if target > self._now_ns:
                target = min(target, self._now_ns + MAX_HOP_NS)
                self._step(int(target))
            for w in [w for w in self._waiters if w.deadline <= self._now_ns]:
                self._wake(w, False)

    def _step(self, target: int) -> None:
        if self.link is None or self.error is not None:
            self._now_ns = target
            return
        try:
            t, counts, self.truth = self.link.advance(target, [(p.gen, p.tx) for p in self._ports])
        except MockLinkError as e:
            self.error = str(e)
            self._now_ns = target
            for p in self._ports:  # nothing more will come: readers see the port gone
                p.closed = True
                p.cond.notify_all()
            return
        if not self._now_ns <= t <= target:
            self.error = f"the mock vessel went to {t} ns, outside {self._now_ns}..{target}"
            t = target
        self._now_ns = t
        for p, (gen, n, path) in zip(self._ports, counts):
            if gen != p.gen:
                p.gen, p.announced, p.consumed, p.tx = gen, 0, 0, 0
                p.cond.notify_all()
            if path is not None:
                p.path = path
            if n is None:
                if not p.closed:
                    p.closed = True
                    p.cond.notify_all()
                continue
            p.closed = False
            if n != p.announced:
                p.announced = n
                p.cond.notify_all()


class LockstepPort:
    """A port of the mock vessel under the lockstep clock, with the part of pyserial's interface the drivers
    use: ``read``/``write``/``in_waiting``/``cancel_read``/``close``, ``timeout`` in virtual seconds.
    ``in_waiting`` is what the vessel has delivered and the loop not yet read: the same on every run, whatever
    the kernel's pty buffering does. The line settings are kept as given (the vessel times the wire by the
    profile's; a pty itself has no speed)."""

    def __init__(self, clock: LockstepClock, index: int, url: str, fd: int, settings: dict) -> None:
        self._clock = clock
        self._st = clock._ports[index]
        self._gen = self._st.gen
        self._fd: int | None = fd
        self._cancelled = False
        self.port = url
        self.timeout = settings.get("timeout")
        self.baudrate = settings.get("baudrate", 9600)
        self.bytesize = settings.get("bytesize", 8)
        self.parity = settings.get("parity", "N")
        self.stopbits = settings.get("stopbits", 1)

    @property
    def is_open(self) -> bool:
        return self._fd is not None

    def _gone(self) -> bool:
        return self._st.gen != self._gen or self._st.closed or self._fd is None

    @property
    def in_waiting(self) -> int:
        with self._clock._lock:
            if self._gone():
                raise serial.SerialException("the mock vessel closed this port")
            return self._st.announced - self._st.consumed

    @property
    def timeout(self) -> float | None:
        return self._timeout

    @timeout.setter
    def timeout(self, value: float | None) -> None:
        object.__setattr__(self, "_timeout", value)

    def read(self, size: int = 1) -> bytes:
        st = self._st
        with st.cond:
            self._cancelled = False
            st.cond.wait_for(lambda: self._gone() or self._cancelled or st.announced > st.consumed, self._timeout)
            if self._gone():
                raise serial.SerialException("the mock vessel closed this port")
            n = min(size, st.announced - st.consumed)
            if n <= 0:
                return b""
        data = self._read_exactly(n)
        with self._clock._lock:
            st.consumed += n
        return data

    def read_some(self) -> bytes:
        """Everything the vessel has delivered and the loop not yet read, once there is a byte (within the
        timeout): what :func:`asvops.devices.port.read_some` does in two reads, in one."""
        return self.read(1 << 30)

    def _read_exactly(self, n: int) -> bytes:
        """The ``n`` bytes the vessel says are there (in the pty, perhaps not yet through its buffer)."""
        out = bytearray()
        end = time.monotonic() + REAL_READ_TIMEOUT_S
        try:
            while len(out) < n:
                left = end - time.monotonic()
                if left <= 0 or not select.select([self._fd], [], [], left)[0]:
                    raise serial.SerialException(f"lockstep: the mock vessel wrote {n} bytes, {len(out)} arrived")
                out += os.read(self._fd, n - len(out))
        except (OSError, TypeError) as e:  # TypeError: closed under us
            raise serial.SerialException(f"{self.port}: read failed: {e}") from None
        return bytes(out)

    def write(self, data: bytes) -> int | None:
        if self._gone():
            raise serial.SerialException("the mock vessel closed this port")
        view = memoryview(bytes(data))
        try:
            while view:
                view = view[os.write(self._fd, view):]
        except (OSError, TypeError) as e:
            raise serial.SerialException(f"{self.port}: write failed: {e}") from None
        with self._clock._lock:
            self._st.tx += len(data)
        return len(data)

    def cancel_read(self) -> None:
        with self._st.cond:
            self._cancelled = True
            self._st.cond.notify_all()

    def close(self) -> None:
        self.cancel_read()
        fd, self._fd = self._fd, None
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass
