"""Browser-test fixtures: the real server in a subprocess, and Debian's Chromium.

* ``live_server``: a fresh database of the backend under test (SQLite or
  PostgreSQL, ``IMULAB_TEST_DATABASE``), migrated, with one technician token,
  served by ``imulab serve`` on a free port (on PostgreSQL with one ``imulab worker``
  beside it for the background jobs). Yields ``LiveServer(base_url, token)``.
* ``browser``: headless Chromium from ``/usr/bin/chromium`` driven by
  Playwright (never a downloaded browser build); the tests are skipped, with the
  reason, when it is missing.
* Every page of every context made from ``browser`` is watched: a Content
  Security Policy violation (the ``securitypolicyviolation`` event, or
  Chromium's "Content Security Policy" console text), an uncaught page error or
  any console error fails the test, except Chromium's "Failed to load
  resource: ... status of 4xx" lines, which the tests that send bad input on
  purpose cause (the signed-out page load must not cause one:
  tests/e2e/test_security_page.py). The session's totals are printed at the end.
  Under the CSP, ``page.wait_for_function`` needs a function ("() => ..."): a
  bare expression string is run by eval, which ``script-src 'self'`` blocks.
"""

from __future__ import annotations

import contextlib
import os
import re
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--no-first-run"]
#: Seconds allowed for the server to answer /api/health (migrations + import; a loaded 2-core CI box needs > 30).
STARTUP_S = float(os.environ.get("IMULAB_E2E_STARTUP_S", "120"))


@dataclass(frozen=True)
class LiveServer:
    base_url: str
    token: str

    def headers(self, token: str | None = None) -> dict:
        return {"Authorization": f"Bearer {token or self.token}"}

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.base_url, headers=self.headers(), timeout=30.0)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _log_tail(path: Path, n: int = 40) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(no log)"


def migrated_with_token(url: str, name: str = "e2e-technician") -> str:
    """Migrate the database at ``url`` and return a new technician token."""
    from imulab.app.auth.service import create_token
    from imulab.app.db import make_engine, make_sessionmaker, upgrade

    upgrade(url)
    engine = make_engine(url)
    try:
        with make_sessionmaker(engine)() as s:
            _, token = create_token(s, role="technician", name=name)
            s.commit()
    finally:
        engine.dispose()
    return token


@contextlib.contextmanager
def running_server(url: str, token: str, workdir, *, simulate: bool = False, env: dict | None = None, args=(),
                   port: int | None = None):
    """``imulab serve`` in a subprocess on a free port (or ``port``: a restart on the same address) until the
    block ends (log in workdir/server.log); ``args``: more options of ``imulab serve`` (``["--imus", "4"]``)."""
    port = port or _free_port()
    log = workdir / "server.log"
    # No demo drives: they would share the two cores with the test (tests/app tests the seeding).
    full_env = {**os.environ, "PYTHONUNBUFFERED": "1", "IMULAB_DEMOS": "0", **(env or {})}
    full_env.pop("IMULAB_DATABASE_URL", None)
    cmd = [sys.executable, "-m", "imulab.cli", "serve", "--host", "127.0.0.1", "--port", str(port), "--database", url]
    if simulate:
        cmd.append("--simulate")
    cmd.extend(args)
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=full_env, cwd=workdir)
    base_url = f"http://127.0.0.1:{port}"
    worker = None
    if url.startswith("postgresql"):  # on PostgreSQL the server defers background jobs: one worker runs them
        with open(workdir / "worker.log", "wb") as out:
            worker = subprocess.Popen([sys.executable, "-m", "imulab.cli", "worker", "--database", url],
                                      stdout=out, stderr=subprocess.STDOUT, env=full_env, cwd=workdir)
    try:
        deadline = time.monotonic() + STARTUP_S
        while True:
            if proc.poll() is not None:
                pytest.fail(f"{' '.join(cmd[3:])} exited with {proc.returncode} before answering:\n{_log_tail(log)}")
            try:
                if httpx.get(f"{base_url}/api/health", timeout=1.0).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"imulab serve did not answer /api/health within {STARTUP_S:g} s:\n{_log_tail(log)}")
            time.sleep(0.1)
        yield LiveServer(base_url, token)
    finally:
        for p in (proc, worker):
            if p is None:
                continue
            p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)


@pytest.fixture()
def live_server(fresh_database, tmp_path):
    with running_server(fresh_database, migrated_with_token(fresh_database), tmp_path) as server:
        yield server


@pytest.fixture(scope="session")
def _playwright():
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: install Debian's chromium (make chromium) to run the browser tests")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        yield p


# --------------------------------------------------------------------------- console / CSP watch
#: Console errors a test may cause on purpose: the browser's note of an HTTP 4xx answer.
ALLOWED_CONSOLE = re.compile(r"^Failed to load resource: the server responded with a status of 4\d\d")
CSP_TEXT = "Content Security Policy"
#: Reports every CSP violation as a console error, whatever the browser's own wording.
CSP_LISTENER = """
document.addEventListener("securitypolicyviolation", (e) => {
  console.error(`CSP violation (Content Security Policy): ${e.violatedDirective} blocked ${e.blockedURI || "inline"} `
                + `at ${e.sourceFile || "?"}:${e.lineNumber || 0}`);
});
"""
WATCH = {"problems": [], "csp": 0, "console_errors": 0, "allowed": 0, "pages": 0}


def _watch_page(page) -> None:
    WATCH["pages"] += 1

    def on_console(msg):
        if msg.type != "error":
            return
        text = msg.text
        if CSP_TEXT in text:
            if text.startswith("CSP violation"):  # CSP_LISTENER's line: one per violation
                WATCH["csp"] += 1
            WATCH["problems"].append(f"CSP violation on {page.url}: {text}")
        elif ALLOWED_CONSOLE.match(text):
            WATCH["allowed"] += 1
        else:
            WATCH["console_errors"] += 1
            WATCH["problems"].append(f"console error on {page.url}: {text}")

    page.on("console", on_console)
    def on_error(exc):
        if page.url != "about:blank":  # init scripts (localStorage seeding) also run in the blank first page
            WATCH["problems"].append(f"uncaught error on {page.url}: {exc}")

    page.on("pageerror", on_error)


class WatchedBrowser:
    """The Playwright Browser, with every new context's pages watched (see the module docstring)."""

    def __init__(self, browser):
        self._browser = browser

    def __getattr__(self, name):
        return getattr(self._browser, name)

    #: Contexts opened by the current test (closed when it ends, see _no_console_problems).
    open_contexts: list = []

    def new_context(self, **kwargs):
        ctx = self._browser.new_context(**kwargs)
        ctx.add_init_script(CSP_LISTENER)
        ctx.on("page", _watch_page)
        WatchedBrowser.open_contexts.append(ctx)
        return ctx

    def new_page(self, **kwargs):
        return self.new_context(**kwargs).new_page()


@pytest.fixture(autouse=True)
def _no_console_problems(request):
    """Fails the test on any CSP violation, uncaught page error or unexpected console error."""
    WATCH["problems"].clear()
    yield
    problems = list(WATCH["problems"])
    # A test that failed before its ctx.close() leaves pages running (a live page
    # reconnecting to its stopped server): close them, so the next test does not
    # inherit their errors.
    for ctx in WatchedBrowser.open_contexts:
        try:
            ctx.close()
        except Exception:
            pass
    WatchedBrowser.open_contexts.clear()
    WATCH["problems"].clear()
    if problems and not request.node.get_closest_marker("console_errors_expected"):
        pytest.fail("the browser reported:\n" + "\n".join(problems[:20]), pytrace=False)


#: Browser journeys that run once, in the SQLite pass (Makefile ``test-postgres`` leaves out
#: ``browser_once``): what they store goes through the same API routes that tests/app runs on
#: PostgreSQL, procedures across two processes included (tests/app/test_multiprocess.py). The
#: pages whose server work runs on the job engine with a worker on PostgreSQL (noise analyses,
#: replays, certificate PDFs) and the technician's whole day run in both passes.
ONCE = {"test_batch_page", "test_browser", "test_frontend_helpers", "test_gyro_page", "test_live_page",
        "test_procedures", "test_restart_page", "test_security_page", "test_thermal_page", "test_vehicle_page",
        "test_verify_page"}


def pytest_configure(config):
    config.addinivalue_line("markers", "console_errors_expected: the test causes console errors on purpose")
    config.addinivalue_line("markers", "browser_once: a browser journey run in the SQLite pass only (ONCE)")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.module.__name__.rsplit(".", 1)[-1] in ONCE:
            item.add_marker(pytest.mark.browser_once)


def pytest_terminal_summary(terminalreporter):
    if WATCH["pages"]:
        terminalreporter.write_line(
            f"browser watch: {WATCH['pages']} pages, {WATCH['csp']} CSP violations, "
            f"{WATCH['console_errors']} unexpected console errors, {WATCH['allowed']} expected 4xx resource notes")


@pytest.fixture(scope="session")
def browser(_playwright):
    b = _playwright.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
    yield WatchedBrowser(b)
    b.close()
