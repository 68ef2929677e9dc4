"""Serial ports and pseudo-terminals.

* :func:`open_serial` opens a real port, a pty (or a symlink to one) or a
  pyserial URL with one set of options, and turns pyserial's failures into
  messages for the technician.
* :class:`PortPump` is a port's own reader thread: it only moves bytes from
  the port into memory (large reads, no parsing), so a host too loaded to
  run the parser for a while loses nothing: the kernel's tty buffer (a pty's
  holds ~20 kB, 3 s of a 200 Hz GX3 stream) never fills.
* :class:`PtyLink` is the simulators' end of a "cable": a raw pty pair whose
  slave is published under a stable symlink; :meth:`PtyLink.unplug` closes it
  (the host sees the port vanish, as when a USB cable is pulled) and
  :meth:`PtyLink.plug` makes a new pty behind the same symlink.
"""

from __future__ import annotations

import errno
import fcntl
import os
import select
import termios
import threading
import time
import tty

import serial

from .errors import DeviceError, PortNotFound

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


class PortPump:
    """A thread that drains an open port's file descriptor into memory, nothing else.

    Parameters
    ----------
    fd : int
        The port's descriptor (pyserial's ``Serial.fileno()``); the port stays
        the caller's (writes, termios), this only reads it.
    name : str
        The thread's name.
    limit : int
        Bytes kept when nobody takes them (the oldest go first, counted in
        :attr:`overflow`): 8 MiB is ~20 min of a 200 Hz 0xC2 stream.

    Notes
    -----
    The loop is ``select`` + one ``os.read`` of up to 64 KiB + an append under
    a lock; it holds the GIL for microseconds per wake-up, so it keeps up on a
    host where the thread that parses and hands out the samples is starved
    for seconds. A read error (the port vanished) is kept and raised by the
    next :meth:`read` once the bytes before it are taken.
    """

    CHUNK = 65536

    def __init__(self, fd: int, name: str = "port-pump", limit: int = 8 << 20):
        self.fd = fd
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
        self._wake_r, self._wake_w = os.pipe()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self):
        try:
            while not self._closing:
                r, _, _ = select.select([self.fd, self._wake_r], [], [], 1.0)
                if self._closing:
                    break
                if self.fd not in r:
                    continue
                try:
                    data = os.read(self.fd, self.CHUNK)
                except BlockingIOError:  # pyserial opens the port non-blocking; select woke for nothing
                    continue
                if not data:  # readable but empty: the other end is gone (pyserial says the same)
                    raise OSError(errno.EIO, "the device reports readiness to read but returned no data")
                with self._cv:
                    self._buf += data
                    self.received += len(data)
                    self._last_rx = time.time()
                    if len(self._buf) > self.limit:
                        cut = len(self._buf) - self.limit
                        del self._buf[:cut]
                        self.overflow += cut
                    self._cv.notify_all()
        except (OSError, ValueError) as e:  # ValueError: select on a descriptor closed under it
            with self._cv:
                self._error = e if isinstance(e, OSError) else OSError(errno.EBADF, str(e))
                self._cv.notify_all()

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
        """Stop the thread (before the port is closed, so it never reads a reused descriptor)."""
        self._closing = True
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass
        if self._thread is not threading.current_thread():
            self._thread.join(timeout)
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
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
