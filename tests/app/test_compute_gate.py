"""The compute gate (strict_json.compute_gate): large bodies take turns, and a request that says its computation
is done (strict_json.computed) gives its turn to the next one while it waits for its write."""

from __future__ import annotations

import threading
from types import SimpleNamespace

from fastapi import APIRouter, FastAPI, Request
from fastapi.testclient import TestClient

from imulab.app import strict_json

BIG = b'{"x": "' + b"a" * strict_json.BIG_BODY + b'"}'


def _app(events: dict) -> FastAPI:
    """One slot; POST /write/{name} computes, says so (or not), then waits for ``events[name]``."""
    router = APIRouter(route_class=strict_json.StrictJSONRoute)

    @router.post("/write/{name}")
    def write(name: str, request: Request, give_back: bool = True) -> dict:
        if give_back:
            strict_json.computed()
        events[f"{name}-waiting"].set()
        assert events[name].wait(30), "the test never let this request finish"
        return {"name": name}

    app = FastAPI()
    app.state.settings = SimpleNamespace(compute_slots=1)
    app.include_router(router)
    return app


def _post(client, name: str, out: dict, **params) -> threading.Thread:
    t = threading.Thread(target=lambda: out.__setitem__(name, client.post(f"/write/{name}", content=BIG,
                                                                          params=params).status_code))
    t.start()
    return t


def test_a_request_gives_its_turn_back_after_its_computation():
    events = {k: threading.Event() for k in ("a", "a-waiting", "b", "b-waiting")}
    out: dict = {}
    with TestClient(_app(events)) as client:
        first = _post(client, "a", out)
        assert events["a-waiting"].wait(30)
        events["b"].set()  # b need not wait for anything but its turn
        second = _post(client, "b", out)
        assert events["b-waiting"].wait(30), "b waited for a's write: a kept its turn after computing"
        second.join(30)
        events["a"].set()
        first.join(30)
    assert out == {"a": 200, "b": 200}


def test_a_request_that_does_not_say_so_keeps_its_turn_to_the_end_and_then_gives_it_back():
    events = {k: threading.Event() for k in ("a", "a-waiting", "b", "b-waiting")}
    out: dict = {}
    with TestClient(_app(events)) as client:
        first = _post(client, "a", out, give_back="false")
        assert events["a-waiting"].wait(30)
        events["b"].set()
        second = _post(client, "b", out, give_back="false")
        assert not events["b-waiting"].is_set()  # (not a proof that it waits: the next lines are)
        events["a"].set()
        first.join(30)
        assert events["b-waiting"].wait(30), "a's turn was never given back"
        second.join(30)
    assert out == {"a": 200, "b": 200}


def test_computed_outside_a_request_is_a_no_op():
    strict_json.computed()
