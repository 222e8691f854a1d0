"""Open a page in headless Chromium and talk to it over the DevTools protocol.

Used to check a written report in a real browser (``sieve report DIR --check``, the tests
and ``benchmarks/bench_report.py``). Chromium is started with ``--remote-debugging-pipe``:
the DevTools protocol then runs over two inherited file descriptors (3: commands in,
4: replies out, each message a JSON object ending in a NUL byte), so no port is opened
and no websocket library is needed. Protocol reference: the Chrome DevTools Protocol
documentation (``Target``, ``Page``, ``Runtime``, ``Log`` domains).
"""

from __future__ import annotations

import base64
import contextlib
import fcntl
import json
import logging
import os
import select
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

from sieve.errors import MissingDependencyError, SieveError

__all__ = ["BrowserError", "ChromiumPage", "ConsoleMessage", "find_chromium"]

log = logging.getLogger(__name__)

_CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
# Flags that keep a headless run quiet, local and reproducible.
_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-quic",
    "--disable-extensions",
    "--disable-default-apps",
    "--no-first-run",
    "--no-default-browser-check",
    "--mute-audio",
    "--hide-scrollbars",
    "--remote-debugging-pipe",
)


class BrowserError(SieveError):
    """Chromium could not be started, or a DevTools command failed or timed out."""


@dataclass(frozen=True)
class ConsoleMessage:
    """One console message or uncaught exception seen while the page ran."""

    level: str
    """``error``, ``warning``, ``log``, ... (uncaught exceptions are ``error``)."""
    text: str
    source: str = ""


def find_chromium() -> str:
    """The Chromium executable: ``$SIEVE_CHROMIUM`` or the first of the usual names on PATH."""
    explicit = os.environ.get("SIEVE_CHROMIUM")
    if explicit:
        if not (Path(explicit).is_file() or shutil.which(explicit)):
            raise MissingDependencyError(f"SIEVE_CHROMIUM={explicit!r} is not an executable")
        return explicit
    for name in _CANDIDATES:
        found = shutil.which(name)
        if found:
            return found
    raise MissingDependencyError(
        "headless Chromium is required to check a report in a browser: install Debian's "
        "package (apt-get install chromium, or run scripts/ensure_chromium.sh) or set "
        "SIEVE_CHROMIUM to the executable"
    )


@dataclass
class _Pipe:
    to_browser: int
    from_browser: int
    buffer: bytearray = field(default_factory=bytearray)


class ChromiumPage:
    """One headless Chromium with one page, driven over the DevTools pipe.

    >>> with ChromiumPage(width=1280, height=900) as page:      # doctest: +SKIP
    ...     page.navigate(Path("report.html").resolve().as_uri())
    ...     page.evaluate("document.title")
    """

    def __init__(
        self,
        *,
        width: int = 1280,
        height: int = 900,
        executable: str | None = None,
        timeout: float = 60.0,
    ) -> None:
        self.width = width
        self.height = height
        self.executable = executable
        self.timeout = timeout
        self.console: list[ConsoleMessage] = []
        self.requests: list[str] = []
        """Every URL the page asked for (file:, data:, blob: for a self-contained page)."""
        self._events: list[dict[str, Any]] = []
        self._next_id = 0
        self._proc: subprocess.Popen[bytes] | None = None
        self._pipe: _Pipe | None = None
        self._profile: tempfile.TemporaryDirectory[str] | None = None
        self._session: str | None = None

    # -- lifecycle -----------------------------------------------------------------
    def __enter__(self) -> ChromiumPage:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def start(self) -> None:
        exe = self.executable or find_chromium()
        self._profile = tempfile.TemporaryDirectory(prefix="sieve-chromium-")
        cmd_r, cmd_w = os.pipe()  # we write commands, Chromium reads them on fd 3
        out_r, out_w = os.pipe()  # Chromium writes replies on fd 4, we read them
        args = [
            exe,
            *_FLAGS,
            f"--user-data-dir={self._profile.name}",
            f"--window-size={self.width},{self.height}",
            "about:blank",
        ]

        def _child_fds() -> None:  # runs in the child between fork and exec
            # copy both ends above 9 first so that moving one cannot clobber the other
            r = fcntl.fcntl(cmd_r, fcntl.F_DUPFD, 10)
            w = fcntl.fcntl(out_w, fcntl.F_DUPFD, 10)
            os.dup2(r, 3, inheritable=True)
            os.dup2(w, 4, inheritable=True)

        log.debug("starting %s", " ".join(args))
        try:
            self._proc = subprocess.Popen(
                args,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                preexec_fn=_child_fds,
                close_fds=False,
            )
        except OSError as exc:
            raise BrowserError(f"could not start Chromium {exe!r}: {exc}") from exc
        finally:
            os.close(cmd_r)
            os.close(out_w)
        self._pipe = _Pipe(to_browser=cmd_w, from_browser=out_r)
        target = self.send("Target.createTarget", {"url": "about:blank"}, session=False)
        attached = self.send(
            "Target.attachToTarget",
            {"targetId": target["targetId"], "flatten": True},
            session=False,
        )
        self._session = attached["sessionId"]
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.send(f"{domain}.enable")
        self.send(
            "Emulation.setDeviceMetricsOverride",
            {"width": self.width, "height": self.height, "deviceScaleFactor": 1, "mobile": False},
        )

    def close(self) -> None:
        if self._pipe is not None:
            with contextlib.suppress(BrowserError, OSError):
                self.send("Browser.close", session=False, timeout=5)
            for fd in (self._pipe.to_browser, self._pipe.from_browser):
                with contextlib.suppress(OSError):
                    os.close(fd)
            self._pipe = None
        if self._proc is not None:
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout=10)
            self._proc = None
        if self._profile is not None:
            self._profile.cleanup()
            self._profile = None

    # -- protocol ------------------------------------------------------------------
    def send(
        self,
        method: str,
        params: dict[str, Any] | None = None,
        *,
        session: bool = True,
        timeout: float | None = None,
    ) -> dict[str, Any]:
        """Send one DevTools command and return its ``result`` (events are collected)."""
        if self._pipe is None:
            raise BrowserError("the browser is not running: use ChromiumPage as a context manager")
        self._next_id += 1
        message: dict[str, Any] = {"id": self._next_id, "method": method, "params": params or {}}
        if session and self._session is not None:
            message["sessionId"] = self._session
        data = json.dumps(message).encode() + b"\0"
        os.write(self._pipe.to_browser, data)
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            reply = self._read(deadline, what=method)
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise BrowserError(f"{method} failed: {reply['error']}")
                result: dict[str, Any] = reply.get("result", {})
                return result
            self._on_event(reply)

    def wait_for_event(self, method: str, *, timeout: float | None = None) -> dict[str, Any]:
        """Wait until an event named ``method`` arrives (or return one already seen)."""
        for i, event in enumerate(self._events):
            if event.get("method") == method:
                del self._events[i]
                return event
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            message = self._read(deadline, what=method)
            if "id" in message:
                continue
            if message.get("method") == method:
                self._on_event(message, keep=False)
                return message
            self._on_event(message)

    def _read(self, deadline: float, *, what: str) -> dict[str, Any]:
        assert self._pipe is not None  # checked by the callers
        pipe = self._pipe
        while b"\0" not in pipe.buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise BrowserError(f"timed out waiting for {what} from Chromium")
            ready, _, _ = select.select([pipe.from_browser], [], [], left)
            if not ready:
                continue
            chunk = os.read(pipe.from_browser, 1 << 20)
            if not chunk:
                raise BrowserError(f"Chromium closed the DevTools pipe while waiting for {what}")
            pipe.buffer.extend(chunk)
        end = pipe.buffer.index(b"\0")
        raw = bytes(pipe.buffer[:end])
        del pipe.buffer[: end + 1]
        message: dict[str, Any] = json.loads(raw)
        return message

    def _on_event(self, message: dict[str, Any], *, keep: bool = True) -> None:
        method = message.get("method", "")
        params = message.get("params", {})
        if method == "Runtime.consoleAPICalled":
            text = " ".join(
                str(arg.get("value", arg.get("description", ""))) for arg in params.get("args", [])
            )
            self.console.append(ConsoleMessage(params.get("type", "log"), text, "console"))
        elif method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            text = details.get("exception", {}).get("description") or details.get("text", "")
            self.console.append(ConsoleMessage("error", text, "exception"))
        elif method == "Log.entryAdded":
            entry = params.get("entry", {})
            self.console.append(
                ConsoleMessage(entry.get("level", "info"), entry.get("text", ""), "log")
            )
        elif method == "Network.requestWillBeSent":
            url = params.get("request", {}).get("url", "")
            self.requests.append(url[:200])
        if keep and method.startswith("Page."):
            self._events.append(message)

    # -- conveniences --------------------------------------------------------------
    def navigate(self, url: str, *, timeout: float | None = None) -> float:
        """Load ``url`` and wait for its load event; returns the seconds that took."""
        self._events = [e for e in self._events if e.get("method") != "Page.loadEventFired"]
        start = time.perf_counter()
        result = self.send("Page.navigate", {"url": url})
        if result.get("errorText"):
            raise BrowserError(f"could not open {url}: {result['errorText']}")
        self.wait_for_event("Page.loadEventFired", timeout=timeout)
        return time.perf_counter() - start

    def evaluate(self, expression: str, *, timeout: float | None = None) -> Any:
        """Evaluate JavaScript in the page (promises awaited) and return the JSON value."""
        result = self.send(
            "Runtime.evaluate",
            {"expression": expression, "awaitPromise": True, "returnByValue": True},
            timeout=timeout,
        )
        if "exceptionDetails" in result:
            details = result["exceptionDetails"]
            text = details.get("exception", {}).get("description") or details.get("text")
            raise BrowserError(f"JavaScript failed: {text}")
        return result.get("result", {}).get("value")

    def type_text(self, selector: str, text: str) -> None:
        """Focus the element ``selector`` and type ``text`` into it (real input events)."""
        found = self.evaluate(
            f"(function(){{var el=document.querySelector({json.dumps(selector)});"
            "if(!el){return false;} el.focus(); el.select && el.select(); return true;})()"
        )
        if not found:
            raise BrowserError(f"no element matches {selector!r}")
        self.send("Input.insertText", {"text": text})

    def click(self, selector: str) -> None:
        """Click the middle of the element ``selector`` with a real mouse event."""
        box = self.evaluate(
            f"(function(){{var el=document.querySelector({json.dumps(selector)});"
            "if(!el){return null;} el.scrollIntoView({block:'center'});"
            "var r=el.getBoundingClientRect(); return [r.x + r.width/2, r.y + r.height/2];})()"
        )
        if box is None:
            raise BrowserError(f"no element matches {selector!r}")
        x, y = box
        for kind in ("mousePressed", "mouseReleased"):
            self.send(
                "Input.dispatchMouseEvent",
                {"type": kind, "x": x, "y": y, "button": "left", "clickCount": 1},
            )

    def screenshot(self, path: Path, *, full_page: bool = True) -> Path:
        """Save a PNG of the page (the whole scrollable page when ``full_page``)."""
        params: dict[str, Any] = {"format": "png"}
        if full_page:
            metrics = self.send("Page.getLayoutMetrics")
            size = metrics.get("cssContentSize") or metrics["contentSize"]
            params["clip"] = {
                "x": 0,
                "y": 0,
                "width": max(1, int(size["width"])),
                "height": max(1, min(int(size["height"]), 16000)),
                "scale": 1,
            }
            params["captureBeyondViewport"] = True
        data = self.send("Page.captureScreenshot", params)["data"]
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(base64.b64decode(data))
        return path

    def errors(self) -> list[ConsoleMessage]:
        """Console errors and uncaught exceptions seen so far."""
        return [m for m in self.console if m.level in ("error", "assert")]
