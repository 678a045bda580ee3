"""Headless Chromium driven over the DevTools protocol on a pipe (no extra packages).

``--remote-debugging-pipe`` makes Chromium read DevTools commands from fd 3 and write its
answers and events to fd 4, as NUL-terminated JSON. That is enough to open a page, wait
for it to render, collect console errors and uncaught exceptions, and take a screenshot.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import threading
import time
from pathlib import Path

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--remote-debugging-pipe", "--window-size=1600,1000",
         # loopback only: every other host name fails to resolve instead of going out
         "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1"]


def chromium_path() -> str | None:
    """Debian's chromium binary, if installed."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


class Chromium:
    """One headless browser; ``events`` collects every DevTools event received."""

    def __init__(self, user_data_dir: Path) -> None:
        exe = chromium_path()
        if exe is None:
            raise RuntimeError("chromium is not installed (apt-get install -y chromium)")
        to_chrome_r, self._w = os.pipe()
        self._r, from_chrome_w = os.pipe()

        def child_fds() -> None:  # the pipe ends must be fds 3 and 4 in the browser
            a, b = os.dup(to_chrome_r), os.dup(from_chrome_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(
            [exe, *FLAGS, f"--user-data-dir={user_data_dir}", "about:blank"],
            pass_fds=(3, 4), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=child_fds)
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._next_id = 0
        self._answers: dict[int, dict] = {}
        self.events: list[dict] = []
        self._cv = threading.Condition()
        threading.Thread(target=self._reader, daemon=True).start()
        self.session = ""

    def _reader(self) -> None:
        buf = b""
        with os.fdopen(self._r, "rb", buffering=0) as fh:
            while chunk := fh.read(65536):
                buf += chunk
                while b"\0" in buf:
                    raw, buf = buf.split(b"\0", 1)
                    msg = json.loads(raw)
                    with self._cv:
                        if "id" in msg:
                            self._answers[msg["id"]] = msg
                        else:
                            self.events.append(msg)
                        self._cv.notify_all()

    def call(self, method: str, timeout_s: float = 30.0, session: bool = True, **params) -> dict:
        """Send one command and wait for its answer (raises on a DevTools error)."""
        with self._cv:
            self._next_id += 1
            mid = self._next_id
        msg = {"id": mid, "method": method, "params": params}
        if session and self.session:
            msg["sessionId"] = self.session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while mid not in self._answers:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no answer to {method}")
                self._cv.wait(left)
            ans = self._answers.pop(mid)
        if "error" in ans:
            raise RuntimeError(f"{method}: {ans['error']}")
        return ans.get("result", {})

    def open(self, url: str, init_scripts: tuple[str, ...] = ()) -> None:
        """Attach to a new tab, enable console/exception reporting, navigate to ``url``.

        ``init_scripts`` run in the page before any of its own scripts (e.g. to keep a handle
        the page would otherwise hold in a local variable).
        """
        target = self.call("Target.createTarget", session=False, url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", session=False, targetId=target, flatten=True)["sessionId"]
        for domain in ("Page", "Runtime", "Log"):
            self.call(f"{domain}.enable")
        for source in init_scripts:
            self.call("Page.addScriptToEvaluateOnNewDocument", source=source)
        nav = self.call("Page.navigate", url=url)
        if nav.get("errorText"):
            raise RuntimeError(f"cannot load {url}: {nav['errorText']}")

    def errors(self) -> list[str]:
        """Uncaught exceptions and console/log entries of level error so far."""
        out = []
        with self._cv:
            events = list(self.events)
        for ev in events:
            m, p = ev.get("method"), ev.get("params", {})
            if m == "Runtime.exceptionThrown":
                out.append("exception: " + json.dumps(p.get("exceptionDetails", {}))[:500])
            elif m == "Runtime.consoleAPICalled" and p.get("type") == "error":
                out.append("console.error: " + json.dumps(p.get("args", []))[:500])
            elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                out.append("log error: " + json.dumps(p["entry"])[:500])
        return out

    def console_text(self) -> list[str]:
        """Every console message's text so far."""
        with self._cv:
            events = list(self.events)
        return [" ".join(str(a.get("value", a.get("description", ""))) for a in ev["params"].get("args", []))
                for ev in events if ev.get("method") == "Runtime.consoleAPICalled"]

    def evaluate(self, expression: str, timeout_s: float = 30.0):
        """Value of a JavaScript expression in the page (a promise is awaited); raises on a JS exception."""
        ans = self.call("Runtime.evaluate", timeout_s=timeout_s, expression=expression, returnByValue=True,
                        awaitPromise=True)
        if "exceptionDetails" in ans:
            raise RuntimeError(f"{expression[:60]}: {json.dumps(ans['exceptionDetails'])[:500]}")
        return ans["result"].get("value")

    def screenshot(self, path: Path) -> bytes:
        """Save a PNG of the page; returns its bytes."""
        data = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        Path(path).write_bytes(data)
        return data

    def close(self) -> None:
        """Ask the browser to quit, then make sure it is gone."""
        try:
            self.call("Browser.close", session=False, timeout_s=5.0)
        except Exception:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._w)
