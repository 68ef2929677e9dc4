"""Serial ports and pseudo-terminals.

* :func:`open_serial` opens a real port, a pty (or a symlink to one) or a
  pyserial URL with one set of options, and turns pyserial's failures into
  messages for the technician.
* :class:`PortPump` moves a port's bytes into memory or to a consumer; the
  process's one selector thread reads every pump's port (large reads, no
  parsing), so a host too loaded to run the parser for a while loses
  nothing: the kernel's tty buffer (a pty's holds ~20 kB, 3 s of a 200 Hz
  GX3 stream) never fills.
* :class:`PtyLink` is the simulators' end of a "cable": a raw pty pair whose
  slave is published under a stable symlink; :meth:`PtyLink.unplug` closes it
  (the host sees the port vanish, as when a USB cable is pulled) and
  :meth:`PtyLink.plug` makes a new pty behind the same symlink.
"""

from __future__ import annotations

import errno
import fcntl
import logging
import os
import select
import termios
import threading
import time
import tty

import serial

from .errors import DeviceError, PortNotFound
from .hub import batched

log = logging.getLogger(__name__)

__all__ = ["open_serial", "PortPump", "PtyLink", "termios_baud"]

_SPEEDS = {}
for _b in (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000,
           921600, 1000000, 1152000, 1500000, 2000000):
    _c = getattr(termios, f"B{_b}", None)
    if _c is not None:
        _SPEEDS[_c] = _b


def termios_baud(fd: int) -> int | None:
    """The output speed (baud) currently set on a tty fd, or None if unknown."""
    try:
        return _SPEEDS.get(termios.tcgetattr(fd)[5])
    except (termios.error, OSError):
        return None


def open_serial(port: str, baud: int, *, timeout: float = 0.02, exclusive: bool = True):
    """Open ``port`` (path or pyserial URL) 8N1 without flow control.

    Raises
    ------
    PortNotFound
        The path does not exist (unplugged adapter, simulator not running).
    DeviceError
        The port exists but cannot be opened (busy, permissions).
    """
    is_url = "://" in port
    if not is_url and not os.path.exists(port):
        raise PortNotFound(port, f"port {port} does not exist: check that the unit or its USB adapter is "
                                 "plugged in and the path is right (see ls /dev/serial/by-id)")
    kw = dict(baudrate=baud, timeout=timeout, write_timeout=2.0, bytesize=8, parity="N", stopbits=1,
              rtscts=False, xonxoff=False)
    if not is_url:
        kw["exclusive"] = exclusive
    try:
        return serial.serial_for_url(port, **kw)
    except serial.SerialException as e:
        text = str(e)
        if "No such file" in text or getattr(e, "errno", None) == errno.ENOENT:
            raise PortNotFound(port, f"port {port} vanished while opening it; plug the unit back in") from e
        if "lock" in text.lower() or "busy" in text.lower():
            raise DeviceError(port, f"port {port} is in use by another program; close it (or stop the "
                                    "workbench's connection to it) and retry") from e
        if "ermission" in text:
            raise DeviceError(port, f"no permission to open {port}; add the user to the 'dialout' group") from e
        raise DeviceError(port, f"cannot open {port}: {text}") from e
    except ValueError as e:
        raise DeviceError(port, f"cannot open {port} at {baud} baud: {e}") from e


class _Selector:
    """The thread that reads every :class:`PortPump`'s descriptor, and the one that hands the bytes over.

    A port without a consumer is selected on and read as soon as bytes
    arrive (command replies: a waiting :meth:`PortPump.read` wakes at once).
    A port with a consumer (a streaming unit) is read on a fixed grid of
    ``TICK_S``; after each such tick the dispatch thread hands every port's
    bytes to its consumer (decode, emit), all ports of a tick inside one
    :func:`~imulab.devices.hub.batched` block, so an event loop is woken once
    per tick, not once per port and block. Reading and handing over are two
    threads so that a slow consumer (a starved parser, a slow subscriber)
    never stops the ports being drained into memory. Two threads in all
    instead of a reader and a pump per unit: at 32 units x 200 Hz the ~64
    threads' wake-ups and GIL hand-overs, not the work, were the cost.
    """

    #: Reading grid of the consumed (streaming) ports (s): a record waits at most this long in the kernel.
    TICK_S = 0.01

    def __init__(self):
        self._lock = threading.Lock()
        self._pumps: list[PortPump] = []
        self._turns = 0
        self._turn_cv = threading.Condition()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        self._due = threading.Event()  # a tick read the consumed ports: the dispatch thread hands them over
        self._thread = threading.Thread(target=self._run, name="port-selector", daemon=True)
        self._thread.start()
        self._dispatch = threading.Thread(target=self._dispatch_run, name="port-dispatch", daemon=True)
        self._dispatch.start()

    def add(self, pump: "PortPump") -> None:
        with self._lock:
            self._pumps.append(pump)
        self.wake()

    def remove(self, pump: "PortPump") -> None:
        """Stop reading ``pump``; returns after the turn under way ended: a select() holds a reference to each
        descriptor it watches, so the port would stay open (and locked) until it returned."""
        with self._lock:
            if pump in self._pumps:
                self._pumps.remove(pump)
        if threading.current_thread() is self._thread:
            return
        with self._turn_cv:
            n = self._turns
            self.wake()
            self._turn_cv.wait_for(lambda: self._turns > n, timeout=1.0)

    def wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass

    def _run(self):
        next_tick = time.monotonic()
        while True:
            try:
                next_tick = self._turn(next_tick)
            except Exception:  # a bug here must not stop every port's reading
                log.exception("port selector failed; going on")
                time.sleep(self.TICK_S)

    def _turn(self, next_tick: float) -> float:
        """One turn: wait for a command's bytes or the next tick, read, hand over; returns the next tick."""
        with self._lock:
            pumps = list(self._pumps)
        raw = [p for p in pumps if p._consumer is None and p._error is None]
        ticking = [p for p in pumps if p._consumer is not None]
        timeout = max(0.0, next_tick - time.monotonic()) if ticking else 1.0
        r = _ready([self._wake_r] + [p.fd for p in raw], timeout)
        if self._wake_r in r:
            try:
                os.read(self._wake_r, 4096)
            except OSError:
                pass
        for p in raw:
            if p.fd in r:
                p._read_once()
        now = time.monotonic()
        if ticking and now >= next_tick:
            next_tick = max(next_tick + self.TICK_S, now)  # a late tick is not made up for
            self._tick(ticking)
            self._due.set()
        with self._turn_cv:
            self._turns += 1
            self._turn_cv.notify_all()
        return next_tick

    @staticmethod
    def _tick(pumps):
        """Read the consumed ports that have bytes (a tty read without bytes returns b"" like a vanished
        port, so readiness is asked first)."""
        ready = _ready([p.fd for p in pumps], 0.0)
        for p in pumps:
            if p.fd in ready:
                p._read_once()

    def _dispatch_run(self):
        while True:
            self._due.wait()
            self._due.clear()
            with self._lock:
                pumps = [p for p in self._pumps if p._consumer is not None]
            try:
                with batched():
                    for p in pumps:
                        p._consume()
            except Exception:  # a bug here must not stop every port's hand-over
                log.exception("port dispatch failed; going on")


def _ready(fds, timeout: float) -> set:
    """The descriptors of ``fds`` readable within ``timeout`` s; one closed under us counts as readable (its
    read then fails and tells its pump)."""
    try:
        return set(select.select(fds, [], [], timeout)[0])
    except (OSError, ValueError):
        bad = set()
        for fd in fds:
            try:
                select.select([fd], [], [], 0)
            except (OSError, ValueError):
                bad.add(fd)
        return bad


_selector: _Selector | None = None
_selector_lock = threading.Lock()


def _the_selector() -> _Selector:
    global _selector
    with _selector_lock:
        if _selector is None:
            _selector = _Selector()
        return _selector


class PortPump:
    """Moves an open port's bytes into memory (or to a consumer), read by the process's one selector thread.

    Parameters
    ----------
    fd : int
        The port's descriptor (pyserial's ``Serial.fileno()``, opened
        non-blocking); the port stays the caller's (writes, termios), this
        only reads it.
    name : str
        For messages.
    limit : int
        Bytes kept when nobody takes them (the oldest go first, counted in
        :attr:`overflow`): 8 MiB is ~20 min of a 200 Hz 0xC2 stream.

    Notes
    -----
    Without a consumer the bytes wait for :meth:`read` (a command's reply);
    with one (:meth:`attach`) the selector reads the port every
    :attr:`_Selector.TICK_S` and the dispatch thread calls
    ``consumer(data, rx_time)`` after each tick, then ``consumer(None,
    error)`` once if the port failed (after every byte before the failure).
    The selector only copies bytes between the kernel and memory, so a host
    too loaded to run the parser (or a slow consumer) loses nothing for a
    while: the kernel's tty buffer never fills. A read error (the
    port vanished) is kept and raised by the next :meth:`read` once the bytes
    before it are taken.
    """

    CHUNK = 65536

    def __init__(self, fd: int, name: str = "port-pump", limit: int = 8 << 20):
        self.fd = fd
        self.name = name
        self.limit = int(limit)
        self.overflow = 0
        self.received = 0
        #: time.time() at which the pump read the newest bytes :meth:`read` handed out (the latency budget's
        #: "bytes read by the port pump"; bench/live.py).
        self.taken_rx = 0.0
        self._last_rx = 0.0
        self._buf = bytearray()
        self._cv = threading.Condition()
        self._error: OSError | None = None
        self._closing = False
        self._consumer = None
        self._consuming = threading.Lock()  # held while the consumer runs: detach() waits for it
        self._told_error = False
        self._io = threading.Lock()
        self._selector = _the_selector()
        self._selector.add(self)

    def _read_once(self) -> None:
        """In the selector thread: one non-blocking read of what the kernel holds."""
        with self._io:  # close() takes it: never a read of a descriptor closed (and reused) meanwhile
            if self._error is not None or self._closing:
                return
            try:
                data = os.read(self.fd, self.CHUNK)
            except BlockingIOError:  # nothing waiting (pyserial opens the port non-blocking)
                return
            except (OSError, ValueError) as e:
                data, err = None, e
            else:
                err = None if data else OSError(errno.EIO, "the device reports readiness to read but returned "
                                                           "no data")
        with self._cv:
            if err is not None:
                self._error = err if isinstance(err, OSError) else OSError(errno.EBADF, str(err))
            else:
                self._buf += data
                self.received += len(data)
                self._last_rx = time.time()
                if len(self._buf) > self.limit:
                    cut = len(self._buf) - self.limit
                    del self._buf[:cut]
                    self.overflow += cut
            self._cv.notify_all()

    def _consume(self) -> None:
        """In the dispatch thread: hand the bytes read so far (then a failure, once) to the consumer."""
        with self._consuming:
            consumer = self._consumer
            if consumer is None:
                return
            with self._cv:
                data, rx = bytes(self._buf), self._last_rx
                self._buf.clear()
                err = self._error if not self._told_error else None
                self._told_error = self._told_error or err is not None
            if data:
                self.taken_rx = rx
                consumer(data, rx)
            if err is not None:
                consumer(None, err)

    def attach(self, consumer) -> None:
        """Hand every byte from now on (and those waiting) to ``consumer(data, rx_time)`` in the dispatch thread."""
        with self._consuming:
            self._consumer = consumer
            self._told_error = False
        self._selector.wake()

    def detach(self) -> None:
        """Stop handing bytes over; returns once a running consumer call has finished (bytes wait for read())."""
        with self._consuming:
            self._consumer = None
        self._selector.wake()

    def read(self, timeout: float) -> bytes:
        """Every byte received so far, waiting up to ``timeout`` s for the first (b"" if none).

        Raises
        ------
        OSError
            The port failed (and every byte before the failure was taken).
        """
        with self._cv:
            if not self._buf and self._error is None and not self._closing:
                self._cv.wait(timeout)
            if self._buf:
                data = bytes(self._buf)
                self._buf.clear()
                self.taken_rx = self._last_rx
                return data
            if self._error is not None:
                raise self._error
            return b""

    @property
    def waiting(self) -> int:
        with self._cv:
            return len(self._buf)

    def clear(self) -> None:
        """Forget the bytes not taken yet (a flush of the input)."""
        with self._cv:
            self._buf.clear()

    def close(self, timeout: float = 2.0) -> None:
        """Stop reading the port (before it is closed, so the selector never reads a reused descriptor)."""
        self.detach()
        with self._io:
            self._closing = True
        self._selector.remove(self)
        with self._cv:
            self._cv.notify_all()


class PtyLink:
    """A raw pseudo-terminal standing in for a serial cable.

    Parameters
    ----------
    link : str or None
        Path of a symlink to publish the slave under (replaced atomically on
        every :meth:`plug`, removed by :meth:`unplug` and :meth:`close`).
    """

    def __init__(self, link: str | None = None):
        self.link = os.path.abspath(link) if link else None
        self.master: int | None = None
        self._slave: int | None = None
        self.slave_name: str | None = None
        self.generation = 0
        self._lock = threading.Lock()

    @property
    def path(self) -> str | None:
        """What the host opens: the symlink if any, else the slave device."""
        return self.link or self.slave_name

    @property
    def plugged(self) -> bool:
        return self.master is not None

    def plug(self) -> str:
        """Create a new pty pair (raw, non-blocking master) and publish it."""
        with self._lock:
            if self.master is not None:
                return self.path
            master, slave = os.openpty()
            tty.setraw(slave)
            attrs = termios.tcgetattr(slave)
            attrs[3] &= ~(termios.ECHO | termios.ICANON | termios.ISIG | termios.IEXTEN)
            termios.tcsetattr(slave, termios.TCSANOW, attrs)
            fl = fcntl.fcntl(master, fcntl.F_GETFL)
            fcntl.fcntl(master, fcntl.F_SETFL, fl | os.O_NONBLOCK)
            # Keeping our own slave fd open means the master never sees EIO when
            # the host closes the port; the line just goes quiet, like a real one.
            self.master, self._slave = master, slave
            self.slave_name = os.ttyname(slave)
            self.generation += 1
            if self.link:
                if os.path.lexists(self.link) and not os.path.islink(self.link):
                    self._close_fds()
                    raise FileExistsError(f"{self.link} exists and is not a symlink; choose another --link path")
                tmp = f"{self.link}.tmp{os.getpid()}"
                if os.path.lexists(tmp):
                    os.unlink(tmp)
                os.symlink(self.slave_name, tmp)
                os.replace(tmp, self.link)
            return self.path

    def _close_fds(self):
        for fd in (self.master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self._slave = None

    def unplug(self):
        """Close the pty (the host's reads fail) and remove the symlink."""
        with self._lock:
            self._remove_link()
            self._close_fds()

    def _remove_link(self):
        if self.link and os.path.islink(self.link):
            try:
                if os.readlink(self.link) == self.slave_name:
                    os.unlink(self.link)
            except OSError:
                pass

    close = unplug

    def host_baud(self) -> int | None:
        """Speed the host configured on its end (a pty shares one termios)."""
        fd = self.master
        return termios_baud(fd) if fd is not None else None

    def read(self, n: int = 4096) -> bytes:
        """Non-blocking read of what the host sent (b"" if nothing)."""
        fd = self.master
        if fd is None:
            return b""
        try:
            return os.read(fd, n)
        except BlockingIOError:
            return b""
        except OSError as e:
            if e.errno == errno.EIO:  # no host has the port open
                return b""
            raise

    def write(self, data: bytes) -> int:
        """Non-blocking write; returns bytes accepted (0 when the host's buffer is full)."""
        fd = self.master
        if fd is None or not data:
            return 0
        try:
            return os.write(fd, data)
        except BlockingIOError:
            return 0
        except OSError as e:
            if e.errno in (errno.EIO, errno.EAGAIN):
                return 0
            raise

    def fileno(self) -> int:
        if self.master is None:
            raise ValueError("unplugged")
        return self.master
