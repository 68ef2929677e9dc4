"""Fast, strict JSON request bodies.

Calibration bodies are large arrays of numbers (6 faces x 10 s x 200 Hz is
0.8 MB). The standard library parses them at ~15 MB/s; orjson at ~150 MB/s,
which is most of a request's budget. orjson (like json) silently keeps the
last of two equal keys, and a fixture that sends face "+x" twice has a bug we
must report, so a pass over the structural bytes (found with numpy) finds
repeated keys in any object before the parse.

Python's ``NaN``/``Infinity`` literals are not JSON; orjson refuses them, and
we fall back to ``json.loads`` so that the validation layer can name the
non-finite field instead of answering "invalid JSON".
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import gc
import json
import threading
import weakref
from collections.abc import Callable

import numpy as np
import orjson
from fastapi import Request
from fastapi.routing import APIRoute
from starlette.concurrency import run_in_threadpool

from ..core.errors import InputError
from .errors import input_error_response

_QUOTE, _LBRACE, _RBRACE, _BACKSLASH = 34, 123, 125, 92


def find_duplicate_key(body: bytes) -> str | None:
    """Dotted path of the first repeated key in any object of ``body``, or None.

    numpy finds the few structural bytes (quotes, braces, backslashes) in one
    pass; only those are walked in Python, so the arrays of numbers that make
    up a calibration body cost nothing. An object nested in an array is named
    by the array's key (``cases.rpm``).
    """
    b = np.frombuffer(body, dtype=np.uint8)
    idx = np.flatnonzero((b == _QUOTE) | (b == _LBRACE) | (b == _RBRACE) | (b == _BACKSLASH)).tolist()
    stack: list[tuple[str, set]] = []
    last_key = ""
    start = None  # index of the opening quote of the current string
    skip = -1
    for i in idx:
        if i == skip:
            continue
        c = body[i]
        if start is not None:  # inside a string: only an unescaped quote ends it
            if c == _BACKSLASH:
                skip = i + 1
            elif c == _QUOTE:
                j = i + 1
                while j < len(body) and body[j] in b" \t\r\n":
                    j += 1
                if j < len(body) and body[j] == 58 and stack:  # ':' -> it was a key
                    key = json.loads(body[start:i + 1])
                    path, seen = stack[-1]
                    if key in seen:
                        return f"{path}.{key}" if path else key
                    seen.add(key)
                    last_key = key
                start = None
        elif c == _QUOTE:
            start = i
        elif c == _LBRACE:
            parent = stack[-1][0] if stack else None
            stack.append(("" if parent is None else f"{parent}.{last_key}".strip("."), set()))
        elif c == _RBRACE and stack:
            stack.pop()
    return None


def duplicate_key_error(body: bytes) -> InputError | None:
    dup = find_duplicate_key(body)
    if dup is None:
        return None
    return InputError(dup, f"key {dup.rsplit('.', 1)[-1]!r} appears twice in one object; send it once")


def loads(body: bytes):
    try:
        return orjson.loads(body)
    except orjson.JSONDecodeError:
        try:
            return json.loads(body)  # NaN/Infinity literals, or a real syntax error with its position
        except UnicodeDecodeError as exc:
            # FastAPI turns JSONDecodeError (not UnicodeDecodeError) into a 422 naming the body.
            raise json.JSONDecodeError(f"the body is not UTF-8 text ({exc.reason} at byte {exc.start})",
                                       "", 0) from None


#: Bodies above this size are handled with the cyclic GC paused (see _paused_gc).
BIG_BODY = 256 * 1024
_gc_lock = threading.Lock()
_gc_pauses = 0


@contextlib.contextmanager
def _paused_gc():
    """Pause the cyclic garbage collector while a large body is handled.

    A body of 10^5 numbers becomes 10^5 lists (parse, validation, arrays);
    each batch of new containers triggers collections that walk the whole
    heap: 3-5x the request's own work, measured. A request creates no
    reference cycles worth collecting, so the pause costs nothing; nested
    pauses from concurrent requests are counted.
    """
    global _gc_pauses
    with _gc_lock:
        _gc_pauses += 1
        was_enabled = gc.isenabled() if _gc_pauses == 1 else None
        gc.disable()
    try:
        yield
    finally:
        with _gc_lock:
            _gc_pauses -= 1
            if _gc_pauses == 0 and (was_enabled or was_enabled is None):
                gc.enable()


class WholeBody:
    """A body parsed as one document (:func:`loads`), its repeated keys found first."""

    def __init__(self, body: bytes):
        self.body = body

    def duplicate_key(self) -> InputError | None:
        return duplicate_key_error(self.body)

    def value(self):
        return loads(self.body)


class Read:
    """A body parser whose value is computed at once (on the thread that parses a large body, so that
    ``request.json()`` costs the event loop nothing); an error the parse raised (invalid JSON) is raised
    again when the value is asked for, where FastAPI turns it into its 422 as before."""

    def __init__(self, parsed):
        self.parsed, self.error = parsed, None
        try:
            self.doc = parsed.value()
        except Exception as exc:  # noqa: BLE001 - kept, raised in the request's own place
            self.doc, self.error = None, exc

    def duplicate_key(self) -> InputError | None:
        return self.parsed.duplicate_key()

    def value(self):
        if self.error is not None:
            raise self.error
        return self.doc


class StrictJSONRequest(Request):
    parsed = None  # the route's body parser, set before the handler runs

    async def json(self):
        if not hasattr(self, "_json"):
            self._json = self.parsed.value() if self.parsed is not None else loads(await self.body())
        return self._json


_gates: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def compute_gate(request: Request) -> asyncio.Semaphore | None:
    """The app's turn-taking for large bodies (``compute_slots``, per event loop; None: no limit): a body of
    10^5 numbers costs 30-100 ms of CPU under the GIL, and 40 of them at once on the thread pool each take
    40 times as long (processor sharing: the slowest kind sets the p99) and contend for the GIL. Taking
    turns keeps the latency near the mean (first come, first served) and the waiters hold no thread."""
    settings = getattr(request.app.state, "settings", None)
    slots = getattr(settings, "compute_slots", 0)
    if not slots:
        return None
    per_app = _gates.setdefault(asyncio.get_running_loop(), {})
    gate = per_app.get(id(request.app))
    if gate is None:
        gate = per_app[id(request.app)] = asyncio.Semaphore(slots)
    return gate


class _Turn:
    """A request's turn at the compute gate, given back once: by the handler when its computation is done
    (:func:`computed`, from its worker thread), else when the request ends."""

    def __init__(self, gate: asyncio.Semaphore):
        self.gate, self.loop, self._held, self._lock = gate, asyncio.get_running_loop(), True, threading.Lock()

    def _take_back(self) -> bool:
        with self._lock:
            held, self._held = self._held, False
        return held

    def release_from_thread(self) -> None:
        if self._take_back():
            self.loop.call_soon_threadsafe(self.gate.release)

    def release(self) -> None:
        if self._take_back():
            self.gate.release()


#: The compute turn of the request being handled (a worker thread runs in a copy of the request's context).
_TURN: contextvars.ContextVar[_Turn | None] = contextvars.ContextVar("imulab_compute_turn", default=None)


def computed() -> None:
    """The request's computation is done: its turn goes to the next large body now, not after its database
    write (whose waits, a lock or a commit's fsync, use no CPU: holding the turn through them idled the
    process while the other requests queued). Called on the handler's worker thread; no-op without a turn."""
    turn = _TURN.get()
    if turn is not None:
        turn.release_from_thread()


class StrictJSONRoute(APIRoute):
    """Routes whose JSON bodies go through :func:`loads` (``body_parser``: :class:`WholeBody`, or
    :class:`imulab.app.jsonarrays.Parsed` for bodies of sample matrices)."""

    body_parser = WholeBody

    def get_route_handler(self) -> Callable:
        handler = super().get_route_handler()

        async def route(request: Request):
            request = StrictJSONRequest(request.scope, request.receive)
            if request.method not in ("POST", "PUT", "PATCH"):
                return await handler(request)
            body = await request.body()
            if len(body) < BIG_BODY:
                parsed = self.body_parser(body)
                return await self._answer(handler, request, parsed, parsed.duplicate_key())
            gate = compute_gate(request)
            turn = None
            if gate is not None:
                await gate.acquire()
                turn = _Turn(gate)
            token = _TURN.set(turn)
            try:
                with _paused_gc():
                    # 10-30 ms of CPU for a 3 MB body, off the event loop (its accepts and I/O go on); the
                    # matrix kernel releases the GIL, so it overlaps other requests' Python work
                    return await self._answer(handler, request, *await run_in_threadpool(self._read, body))
            finally:
                _TURN.reset(token)
                if turn is not None:
                    turn.release()

        return route

    def _read(self, body: bytes) -> tuple:
        """(the parsed body, its value computed: :class:`Read`; the repeated-key error or None): all the
        parse's CPU, done on one thread before the handler."""
        parsed = self.body_parser(body)
        err = parsed.duplicate_key()
        return (parsed if err is not None else Read(parsed)), err

    async def _answer(self, handler, request, parsed, err: InputError | None):
        request.parsed = parsed
        if err is not None:
            return input_error_response(err)
        return await handler(request)
