"""Headless Chromium driven over the DevTools protocol: a page loaded until a condition holds, a
script's value read from its laid-out DOM, a screenshot of what it shows.

``--dump-dom`` gives the markup only; whether a column's header text fits its width is a question of
layout, which only a script in the page can answer.
"""

from __future__ import annotations

import asyncio
import base64
import itertools
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

__all__ = ["chromium", "evaluate"]

FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
)


def chromium() -> str | None:
    """Chromium's executable (``make install`` installs Debian's where apt-get works), or None."""
    return shutil.which("chromium")


def evaluate(
    url: str,
    script: str,
    *,
    ready: str = "document.readyState === 'complete'",
    screenshot: Path | None = None,
    size: tuple[int, int] = (1600, 900),
    timeout: float = 90.0,
):
    """Load ``url`` in a ``size`` viewport, wait until the expression ``ready`` is true, and return the
    value of the expression ``script`` (JSON-serialisable); the PNG of the viewport goes to
    ``screenshot``. Raises TimeoutError, with the page's text, when ``ready`` never holds."""
    # its own session, so that the browser's helper processes go with it
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
        proc = subprocess.Popen(
            [chromium(), *FLAGS, f"--user-data-dir={profile}", "--remote-debugging-port=0", "about:blank"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        try:
            endpoint = _devtools_endpoint(proc, Path(profile), timeout)
            return asyncio.run(_session(endpoint, url, script, ready, screenshot, size, timeout))
        finally:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _devtools_endpoint(proc: subprocess.Popen, profile: Path, timeout: float) -> str:
    """The browser's ``http://127.0.0.1:<port>``: with port 0 Chromium picks one and writes it as the
    first line of ``DevToolsActivePort`` in its profile."""
    deadline = time.monotonic() + timeout
    port_file = profile / "DevToolsActivePort"
    while time.monotonic() < deadline and proc.poll() is None:
        lines = port_file.read_text().split() if port_file.exists() else []
        if lines:
            return f"http://127.0.0.1:{lines[0]}"
        time.sleep(0.1)
    raise RuntimeError(f"chromium did not open its DevTools port (exit {proc.poll()})")


async def _session(endpoint, url, script, ready, screenshot, size, timeout):
    import aiohttp  # a dependency of mlflow

    async with aiohttp.ClientSession() as http:
        async with http.get(f"{endpoint}/json/list") as r:
            page = next(t for t in await r.json() if t["type"] == "page")
        async with http.ws_connect(page["webSocketDebuggerUrl"], max_msg_size=0) as ws:
            ids = itertools.count(1)

            async def call(method, **params):
                n = next(ids)
                await ws.send_str(json.dumps({"id": n, "method": method, "params": params}))
                async for msg in ws:
                    reply = json.loads(msg.data)
                    if reply.get("id") == n:
                        if "error" in reply:
                            raise RuntimeError(f"{method}: {reply['error']}")
                        return reply["result"]
                raise RuntimeError(f"{method}: the browser closed the connection")

            async def value(expression):
                out = await call("Runtime.evaluate", expression=expression, returnByValue=True)
                if "exceptionDetails" in out:
                    raise RuntimeError(f"{expression[:80]}: {out['exceptionDetails']}")
                return out["result"].get("value")

            width, height = size
            await call(
                "Emulation.setDeviceMetricsOverride",
                width=width,
                height=height,
                deviceScaleFactor=1,
                mobile=False,
            )
            await call("Page.navigate", url=url)
            deadline = time.monotonic() + timeout
            while not await value(f"Boolean({ready})"):
                if time.monotonic() > deadline:
                    text = await value("document.body ? document.body.innerText.slice(0, 2000) : ''")
                    raise TimeoutError(f"{url}: {ready!r} never held; the page shows:\n{text}")
                await asyncio.sleep(0.25)
            await asyncio.sleep(0.5)  # let the last layout pass settle
            result = await value(script)
            if screenshot is not None:
                png = await call("Page.captureScreenshot", format="png")
                Path(screenshot).write_bytes(base64.b64decode(png["data"]))
            return result
