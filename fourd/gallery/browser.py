"""Headless Chromium driven over the Chrome DevTools protocol, with the standard library only.

The browser is started with ``--remote-debugging-pipe`` (it reads protocol messages from file descriptor 3 and
writes them to 4, each a JSON object ended by a NUL byte), so no port is opened and no third-party client is needed.
WebGL runs on SwiftShader (software), so this works on machines without a GPU::

    with Chromium() as browser:
        page = browser.open("file:///.../index.html", width=1280, height=900)
        page.evaluate("document.title")
        png = page.screenshot()
        page.errors          # console errors, uncaught exceptions and failed loads, in order

``python -m fourd.gallery.browser <page> <screenshot.png> [--width W --height H --wait S]`` saves a screenshot of
a gallery page (after its on-screen models have loaded).
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import queue
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

__all__ = ["CHROMIUM", "BrowserError", "Chromium", "Page", "find_chromium"]

#: Debian's ``chromium`` package (``apt-get install chromium``).
CHROMIUM = "/usr/bin/chromium"

FLAGS = (
    "--headless=new", "--remote-debugging-pipe", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader", "--disable-background-networking", "--disable-component-update",
    "--no-first-run", "--no-default-browser-check", "--disable-extensions", "--disable-sync", "--mute-audio",
    "--hide-scrollbars", "--disable-features=Translate,MediaRouter", "--password-store=basic",
)


class BrowserError(RuntimeError):
    """The browser exited, answered a command with an error, or did not answer in time."""


def find_chromium(path: Optional[str] = None) -> Optional[str]:
    """``path`` if given and executable, else Debian's `CHROMIUM` when installed; None when there is none."""
    for candidate in ([path] if path else [CHROMIUM]):
        if candidate and os.path.isfile(candidate) and os.access(candidate, os.X_OK):
            return candidate
    return None


def _above_ten(fd: int) -> int:
    """A duplicate of ``fd`` numbered 10 or more (``fd`` is closed)."""
    high = fcntl.fcntl(fd, fcntl.F_DUPFD, 10)
    os.close(fd)
    return high


class Chromium:
    """One headless Chromium process with a fresh profile folder (removed on `close`)."""

    def __init__(self, executable: Optional[str] = None, *, timeout: float = 60.0, extra_flags=()):
        exe = find_chromium(executable)
        if exe is None:
            raise BrowserError(f"no Chromium at {executable or CHROMIUM} (Debian: apt-get install -y chromium)")
        self.timeout = float(timeout)
        self.profile = tempfile.mkdtemp(prefix="fourd-chromium-")
        to_browser_r, self._out = os.pipe()
        self._in, from_browser_w = os.pipe()
        # bash maps the browser's ends of the two pipes onto its fds 3 and 4 and execs it (no preexec_fn); they are
        # first moved to fds >= 10 so that neither is 3 or 4 already
        to_browser_r, from_browser_w = _above_ten(to_browser_r), _above_ten(from_browser_w)
        script = f'exec "$0" "$@" 3<&{to_browser_r} 4>&{from_browser_w} {to_browser_r}<&- {from_browser_w}>&-'
        cmd = ["/bin/bash", "-c", script, exe, *FLAGS, *extra_flags, f"--user-data-dir={self.profile}",
               "about:blank"]
        self.proc = subprocess.Popen(cmd, pass_fds=(to_browser_r, from_browser_w), stdin=subprocess.DEVNULL,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._next_id = 0
        self._lock = threading.Lock()
        self._replies: Dict[int, "queue.Queue[dict]"] = {}
        self._listeners: List = []
        self._stderr: List[bytes] = []
        threading.Thread(target=self._read, daemon=True).start()
        threading.Thread(target=self._read_stderr, daemon=True).start()
        try:
            self.version = self.send("Browser.getVersion")["product"]
        except Exception:
            self.close()
            raise

    # ----------------------------------------------------------------------------------------- protocol plumbing
    def _read(self) -> None:
        buf = b""
        with os.fdopen(self._in, "rb", buffering=0) as fh:
            while True:
                chunk = fh.read(1 << 16)
                if not chunk:
                    break
                buf += chunk
                while b"\0" in buf:
                    raw, buf = buf.split(b"\0", 1)
                    msg = json.loads(raw)
                    if "id" in msg:
                        q = self._replies.get(msg["id"])
                        if q is not None:
                            q.put(msg)
                    else:
                        for listener in list(self._listeners):
                            listener(msg)
        for q in list(self._replies.values()):
            q.put({"error": {"message": "the browser closed the protocol pipe"}})

    def _read_stderr(self) -> None:
        for line in self.proc.stderr:
            self._stderr.append(line)
            del self._stderr[:-50]

    def send(self, method: str, params: Optional[dict] = None, *, tab: Optional[str] = None,
             timeout: Optional[float] = None) -> dict:
        """Send one protocol command and wait for its result (a `BrowserError` on an error reply or a timeout)."""
        with self._lock:
            self._next_id += 1
            msg_id = self._next_id
            q: "queue.Queue[dict]" = queue.Queue()
            self._replies[msg_id] = q
            msg = {"id": msg_id, "method": method, "params": params or {}}
            if tab:
                msg["sessionId"] = tab  # the protocol's name for an attached tab
            data = json.dumps(msg).encode() + b"\0"
            while data:
                data = data[os.write(self._out, data):]
        try:
            reply = q.get(timeout=self.timeout if timeout is None else timeout)
        except queue.Empty:
            raise BrowserError(f"{method}: no answer in {self.timeout if timeout is None else timeout:g} s") from None
        finally:
            self._replies.pop(msg_id, None)
        if "error" in reply:
            tail = b"".join(self._stderr[-5:]).decode(errors="replace").strip()
            raise BrowserError(f"{method}: {reply['error'].get('message')}" + (f" (browser: {tail})" if tail else ""))
        return reply.get("result", {})

    # ----------------------------------------------------------------------------------------------- pages
    def open(self, url: str, *, width: int = 1280, height: int = 900, wait_load: bool = True) -> "Page":
        """A new tab of ``width`` x ``height`` CSS pixels showing ``url``; returns once its load event fired."""
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        tab = self.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        page = Page(self, tab, target)
        for domain in ("Runtime", "Log", "Page"):
            page.send(f"{domain}.enable")
        page.send("Emulation.setDeviceMetricsOverride",
                  {"width": int(width), "height": int(height), "deviceScaleFactor": 1, "mobile": False})
        page.navigate(url, wait_load=wait_load)
        return page

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send("Browser.close", timeout=5)
            except BrowserError:
                pass
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        try:
            os.close(self._out)
        except OSError:
            pass
        shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self) -> "Chromium":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Page:
    """One attached tab: commands go to it; its errors and console lines are collected as they come."""

    def __init__(self, browser: Chromium, tab: str, target: str):
        self.browser, self.tab, self.target = browser, tab, target
        self.errors: List[str] = []
        self.console: List[str] = []
        self._loaded = threading.Event()
        browser._listeners.append(self._on_event)

    def _on_event(self, msg: dict) -> None:
        if msg.get("sessionId") != self.tab:
            return
        method, p = msg.get("method"), msg.get("params", {})
        if method == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", []))
            self.console.append(f"{p.get('type')}: {text}")
            if p.get("type") in ("error", "assert"):
                self.errors.append(f"console.{p.get('type')}: {text}")
        elif method == "Runtime.exceptionThrown":
            d = p.get("exceptionDetails", {})
            text = (d.get("exception") or {}).get("description") or d.get("text", "")
            self.errors.append(f"uncaught exception: {text} ({d.get('url', '')}:{d.get('lineNumber', '?')})")
        elif method == "Log.entryAdded":
            e = p.get("entry", {})
            if e.get("level") == "error":
                self.errors.append(f"{e.get('source')}: {e.get('text')} {e.get('url', '')}".strip())
        elif method == "Page.loadEventFired":
            self._loaded.set()

    def send(self, method: str, params: Optional[dict] = None, **kw) -> dict:
        return self.browser.send(method, params, tab=self.tab, **kw)

    def navigate(self, url: str, *, wait_load: bool = True) -> None:
        self._loaded.clear()
        reply = self.send("Page.navigate", {"url": url})
        if reply.get("errorText"):
            raise BrowserError(f"{url}: {reply['errorText']}")
        if wait_load and not self._loaded.wait(self.browser.timeout):
            raise BrowserError(f"{url}: no load event in {self.browser.timeout:g} s")

    def evaluate(self, expression: str, *, await_promise: bool = True, timeout: Optional[float] = None) -> Any:
        """The JSON value of a JavaScript expression (a promise is awaited); a `BrowserError` if it throws."""
        r = self.send("Runtime.evaluate", {"expression": expression, "awaitPromise": await_promise,
                                           "returnByValue": True}, timeout=timeout)
        if "exceptionDetails" in r:
            d = r["exceptionDetails"]
            raise BrowserError(f"evaluate: {(d.get('exception') or {}).get('description') or d.get('text')}")
        return r.get("result", {}).get("value")

    def screenshot(self, path=None) -> bytes:
        """A PNG of the viewport (written to ``path`` when given)."""
        data = base64.b64decode(self.send("Page.captureScreenshot", {"format": "png"})["data"])
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            Path(path).write_bytes(data)
        return data

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)

    def close(self) -> None:
        """Close the tab (its events stop being collected)."""
        self.browser.send("Target.closeTarget", {"targetId": self.target})
        if self._on_event in self.browser._listeners:
            self.browser._listeners.remove(self._on_event)

    def __enter__(self) -> "Page":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def main(argv=None) -> None:
    import argparse

    parser = argparse.ArgumentParser(description="Screenshot a fourd gallery page in headless Chromium.")
    parser.add_argument("page", help="an index.html (or any URL)")
    parser.add_argument("screenshot", help="the PNG to write")
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=900)
    parser.add_argument("--wait", type=float, default=30.0, help="seconds to wait for the on-screen models")
    parser.add_argument("--chromium", default=None, help=f"the browser executable (default {CHROMIUM})")
    args = parser.parse_args(argv)
    url = args.page if "://" in args.page else Path(args.page).resolve().as_uri()
    with Chromium(args.chromium) as browser:
        page = browser.open(url, width=args.width, height=args.height)
        state = page.evaluate(f"window.fourdGallery ? fourdGallery.settled({args.wait * 1000:.0f}) : null",
                              timeout=args.wait + 10)
        page.screenshot(args.screenshot)
    shown = None if state is None else {k: state[k] for k in ("onScreen", "loadedOnScreen", "views", "errors")}
    print(json.dumps({"screenshot": args.screenshot, "models": shown, "page_errors": page.errors}))


if __name__ == "__main__":
    main()
