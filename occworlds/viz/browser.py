"""A headless Chromium, driven through the DevTools protocol over a pipe (no websocket, no driver
package): to screenshot the viewer for a slide or a document, and to test it as a browser runs it.

WebGL runs on SwiftShader, Chromium's CPU renderer, so no GPU or display is needed.
"""

from __future__ import annotations

import base64
import json
import os
import select
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from ..errors import OccworldsError

__all__ = ["BROWSERS", "Browser", "BrowserError", "find_browser"]

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable", "chrome")


class BrowserError(OccworldsError, RuntimeError):
    """No browser, or the browser failed or timed out."""


def find_browser() -> str | None:
    """The path of a Chromium-family browser on PATH (or ``$OCCWORLDS_BROWSER``), None when there is none."""
    named = os.environ.get("OCCWORLDS_BROWSER")
    if named:
        return shutil.which(named) or (named if Path(named).is_file() else None)
    return next((path for name in BROWSERS if (path := shutil.which(name))), None)


class Browser:
    """One headless page of `size` (width, height) CSS pixels. Use as a context manager::

        with Browser() as page:
            page.open("view.html")
            page.screenshot("view.png")

    `console_errors` collects the page's uncaught exceptions and console errors; `requests` every URL
    the page asked for.
    """

    def __init__(self, size: tuple[int, int] = (1280, 800), *, timeout: float = 60.0) -> None:
        executable = find_browser()
        if executable is None:
            raise BrowserError(
                f"No Chromium-family browser found (looked for {', '.join(BROWSERS)}): install one (Debian: "
                "apt-get install chromium) or name it in OCCWORLDS_BROWSER."
            )
        self.size, self.timeout = size, timeout
        self.console_errors: list[str] = []
        self.requests: list[str] = []
        # Chromium's helper processes may still write to the profile as it closes: cleaning up is best effort.
        self._profile = tempfile.TemporaryDirectory(prefix="occworlds-browser-", ignore_cleanup_errors=True)
        ours_read, chrome_write = os.pipe()
        chrome_read, ours_write = os.pipe()
        flags = [
            "--headless=new",
            "--remote-debugging-pipe",
            f"--user-data-dir={self._profile.name}",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",  # WebGL on the CPU
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-extensions",
            "--disable-background-networking",
            "--hide-scrollbars",
            "--mute-audio",
        ]
        if os.geteuid() == 0:
            flags.append("--no-sandbox")  # Chromium refuses to run as root with its sandbox (containers, CI)

        def child_fds() -> None:  # the protocol's pipe is fds 3 (to Chromium) and 4 (from it)
            read, write = os.dup(chrome_read), os.dup(chrome_write)  # neither can be 3 or 4 once both are moved
            os.dup2(read, 3)
            os.dup2(write, 4)

        self._process = subprocess.Popen(
            [executable, *flags, "about:blank"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            pass_fds=(3, 4),  # kept open: preexec_fn put the pipe there
            preexec_fn=child_fds,
        )
        os.close(chrome_read)
        os.close(chrome_write)
        self._to, self._from = os.fdopen(ours_write, "wb"), os.fdopen(ours_read, "rb")
        self._next_id, self._buffer, self._events = 0, b"", []
        self._session: str | None = None

    # ---- the protocol
    def _send(self, method: str, params: dict[str, Any] | None = None, *, session: bool = True) -> dict[str, Any]:
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params or {}}
        if session and self._session:
            message["sessionId"] = self._session
        self._to.write(json.dumps(message).encode() + b"\0")
        self._to.flush()
        reply = self._wait(lambda m: m.get("id") == self._next_id)
        if "error" in reply:
            raise BrowserError(f"{method}: {reply['error'].get('message', reply['error'])}")
        return reply.get("result", {})

    def _read(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buffer:
            if not select.select([self._from], [], [], max(0.0, deadline - time.monotonic()))[0]:
                raise BrowserError(f"The browser did not answer within {self.timeout:g} s.")
            chunk = os.read(self._from.fileno(), 1 << 20)
            if not chunk:
                raise BrowserError("The browser closed its protocol pipe (it crashed or was killed).")
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b"\0", 1)
        message = json.loads(line)
        self._note(message)
        return message

    def _note(self, message: dict[str, Any]) -> None:
        method, params = message.get("method"), message.get("params", {})
        if method == "Runtime.exceptionThrown":
            details = params["exceptionDetails"]
            self.console_errors.append(details.get("exception", {}).get("description") or details.get("text", ""))
        elif method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
            self.console_errors.append(" ".join(str(a.get("value", a.get("description", ""))) for a in params["args"]))
        elif method == "Log.entryAdded" and params["entry"].get("level") == "error":
            self.console_errors.append(params["entry"].get("text", ""))
        elif method == "Network.requestWillBeSent":
            self.requests.append(params["request"]["url"])

    def _wait(self, match: Any) -> dict[str, Any]:
        """The first message (already read or new) that `match`es."""
        for n, message in enumerate(self._events):
            if match(message):
                return self._events.pop(n)
        deadline = time.monotonic() + self.timeout
        while True:
            message = self._read(deadline)
            if match(message):
                return message
            if "method" in message:
                self._events.append(message)

    def __enter__(self) -> Browser:
        target = self._send("Target.createTarget", {"url": "about:blank"}, session=False)["targetId"]
        self._session = self._send("Target.attachToTarget", {"targetId": target, "flatten": True}, session=False)[
            "sessionId"
        ]
        for domain in ("Page", "Runtime", "Log", "Network"):
            self._send(f"{domain}.enable")
        width, height = self.size
        self._send(
            "Emulation.setDeviceMetricsOverride",
            {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
        )
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """End the browser (asked to close, killed if it does not) and remove its profile."""
        if self._process.poll() is None:
            try:
                self._send("Browser.close", session=False)
                self._process.wait(timeout=10)
            except (BrowserError, OSError, subprocess.TimeoutExpired):
                self._process.kill()
                self._process.wait()
        self._to.close()
        self._from.close()
        self._profile.cleanup()

    # ---- the page
    def open(self, path: str | Path, *, ready: str = "document.body.dataset.ready === 'true'") -> None:
        """Load the local file `path` and wait until the JavaScript expression `ready` holds."""
        self._send("Page.navigate", {"url": Path(path).resolve().as_uri()})
        self._wait(lambda m: m.get("method") == "Page.loadEventFired")
        self.wait_for(ready)

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page (promises awaited)."""
        result = self._send("Runtime.evaluate", {"expression": expression, "awaitPromise": True, "returnByValue": True})
        if "exceptionDetails" in result:
            raise BrowserError(f"{expression!r} threw: {result['exceptionDetails'].get('text')}")
        return result["result"].get("value")

    def wait_for(self, expression: str) -> None:
        """Poll `expression` until it is true (the page's errors, if any, in the message on timeout)."""
        deadline = time.monotonic() + self.timeout
        while not self.evaluate(f"Boolean({expression})"):
            if time.monotonic() > deadline:
                raise BrowserError(
                    f"{expression} did not become true within {self.timeout:g} s; page errors: {self.console_errors}"
                )
            time.sleep(0.1)

    def screenshot(self, path: str | Path | None = None) -> bytes:
        """A PNG of the page as it is drawn now (written to `path` when given)."""
        png = base64.b64decode(self._send("Page.captureScreenshot", {"format": "png"})["data"])
        if path is not None:
            Path(path).write_bytes(png)
        return png
