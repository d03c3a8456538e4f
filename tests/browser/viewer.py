"""Does the Rerun web viewer load a recording without errors?  Checked in headless Chromium.

    python tests/browser/viewer.py RECORDING.rrd [--screenshot OUT.png]
    python tests/browser/viewer.py ARCHIVE.mcap --screenshot OUT.png   (replayed first)

Everything runs on 127.0.0.1 and is started and stopped here by its own PID:

* the recording is served by a small HTTP server (a thread of this process) that counts the
  bytes of each response, so "the viewer fetched the whole .rrd" is observed, not assumed;
* the web viewer bundled with rerun-sdk is served by its own CLI binary (``rerun --serve-web
  --bind 127.0.0.1 --web-viewer-port 0 URL``: with an http URL it hosts only the viewer, no
  gRPC server), with its usage analytics off through a private config directory;
* headless Chromium, driven through the DevTools protocol (tornado's websocket client, which
  dask.distributed already installs), opens ``http://127.0.0.1:PORT/?url=<the .rrd>``.  Its
  host resolver maps every name but 127.0.0.1 to "not found", so nothing leaves the machine;
  every request it makes is recorded and one to another host is reported.

The recording has loaded when the whole file was sent and the viewer's own copy of the
active recording (``WebHandle.save_recording()``, read back with ``rerun.chunk.RrdReader``)
holds every entity and every time point of the file.  Then screenshots are taken until two in
a row are identical (the viewer has finished drawing) and checked not to be one colour.

Exit status of the command line: 0 on success, 1 with one line naming what went wrong
(console errors, an exception, the recording never loaded, a blank screenshot, a request
that left 127.0.0.1), 3 when no Chromium is installed (``apt-get install chromium``).
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import contextlib
import http.server
import importlib.util
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
import urllib.request
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

HOST = "127.0.0.1"
SIZE = (1600, 900)
#: how long the viewer may take to start and load the recording (software rendering on two
#: cores takes ~10 s); reaching it is a failure ("never loaded"), never a timing assertion
LOAD_DEADLINE_S = 120.0

#: Chromium's executables, in the order they are looked for (``$CHROMIUM`` first)
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")

# The page asks for these hosts besides 127.0.0.1; Chromium's resolver refuses them (nothing
# leaves the machine), and each refusal is logged at error level.  (pattern of the URL, why)
REFUSED_HOSTS: tuple[tuple[str, str], ...] = (
    # index.html of the viewer links the "Inter" web font of its loading screen from Google
    # Fonts; the viewer itself draws with fonts compiled into its wasm
    (r"^https://fonts\.(googleapis|gstatic)\.com/", "the loading screen's web font"),
    # the web viewer's usage analytics: rerun 0.41's web viewer has no switch for them (the
    # `rerun analytics disable` done here covers the native server process only)
    (r"^https://tel\.rerun\.io/", "the web viewer's usage analytics"),
    # the viewer's check for a newer release (an app option index.html does not take from
    # the URL, so it cannot be turned off without changing the page)
    (r"^https://api\.github\.com/repos/rerun-io/rerun/releases/latest$", "its update check"),
)

# Console messages that are expected and harmless: (kind, level, pattern of the text, why).
# A message at error level is a failure unless listed here; so is an unlisted exception.
# Warnings are listed to say why they appear; an unlisted warning is reported (-v), not failed.
BENIGN: tuple[tuple[str, str, str, str], ...] = (
    # each refused request above, as Chromium logs it (the URL is checked separately)
    ("log", "error", r"^Failed to load resource: net::ERR_NAME_NOT_RESOLVED$", "refused host"),
    # the viewer's own console.error for a refused fetch() (analytics, update check): it names
    # no URL, so it is benign only as many times as such a fetch was refused (see errors)
    ("console", "error", r"^TypeError: Failed to fetch\b", "refused fetch of the viewer"),
    # no WebGPU adapter in headless Chromium on SwiftShader: the viewer falls back to WebGL
    ("log", "warning", r"^No available adapters\.$", "no WebGPU, WebGL is used"),
    # rendering on the CPU (SwiftShader) is what this check does on purpose
    ("console", "warning", r"Software rasterizer detected", "software rendering on purpose"),
    # eframe's web backend ignores window commands of the native viewer
    ("console", "warning", r"Unhandled egui viewport command: .* not implemented in web", "web"),
    # wasm-bindgen's glue as called by rerun's own index.html
    ("console", "warning", r"^using deprecated parameters for the initialization function", ""),
)


class ViewerError(Exception):
    """The check could not be run or went wrong; the message is one line."""


class NoChromium(ViewerError):
    """No Chromium executable was found."""


@dataclass
class Message:
    """A console message, log entry or exception of the page."""

    kind: str  # "console", "log" or "exception"
    level: str  # "error", "warning", "info", "debug", ...
    text: str
    url: str = ""

    def line(self) -> str:
        """The message on one line (its first two lines, at most 300 characters)."""
        text = " ".join(self.text.splitlines()[:2])
        text = text if len(text) <= 300 else text[:297] + "..."
        where = f" ({self.url})" if self.url else ""
        return f"[{self.kind} {self.level}] {text}{where}"

    def benign(self) -> str | None:
        """Why this message is harmless, or None if :data:`BENIGN` does not list it (or it is
        a failed load of a URL that :data:`REFUSED_HOSTS` does not list)."""
        for kind, level, pattern, why in BENIGN:
            if (kind, level) == (self.kind, self.level) and re.search(pattern, self.text):
                if kind == "log" and level == "error" and refused(self.url) is None:
                    return None
                return why or "listed"
        return None

    @property
    def failed_fetch(self) -> bool:
        """A refused fetch() of the viewer (a request it sends itself, not a <link> of the
        page): it is followed by the viewer's "TypeError: Failed to fetch"."""
        return (
            self.kind == "log"
            and self.level == "error"
            and refused(self.url) is not None
            and not re.search(REFUSED_HOSTS[0][0], self.url)
        )


@dataclass
class Fetch:
    """One response of the recording's HTTP server."""

    path: str
    status: int
    sent: int
    size: int

    @property
    def complete(self) -> bool:
        return self.status == 200 and self.sent == self.size


@dataclass
class Report:
    """What the browser showed and logged."""

    recording: Path
    viewer_url: str = ""
    messages: list[Message] = field(default_factory=list)
    fetches: list[Fetch] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)
    #: entity path -> time points (timeline, value) in the file and in the viewer's copy
    expected: dict[str, set[tuple[str, int]]] = field(default_factory=dict)
    loaded: dict[str, set[tuple[str, int]]] = field(default_factory=dict)
    #: names of the views in the file's blueprint and in the viewer's active blueprint
    expected_views: set[str] = field(default_factory=set)
    shown_views: set[str] = field(default_factory=set)
    panic: str | None = None
    screenshot: bytes | None = None

    @property
    def blueprint_shown(self) -> bool:
        """The viewer lays the recording out by the file's blueprint (its views, by name),
        not by its own heuristics."""
        return bool(self.expected_views) and self.expected_views <= self.shown_views

    @property
    def errors(self) -> list[Message]:
        """Error-level messages and exceptions that :data:`BENIGN` does not list; the viewer's
        "Failed to fetch" counts as benign only as often as one of its fetches was refused."""
        allowance = sum(m.failed_fetch for m in self.messages)
        out = []
        for m in self.messages:
            if m.level != "error":
                continue
            why = m.benign()
            if why is not None and m.kind == "console":
                allowance -= 1
                if allowance < 0:
                    why = None
            if why is None:
                out.append(m)
        return out

    @property
    def warnings(self) -> list[Message]:
        """Warnings that :data:`BENIGN` does not list (reported, not failed)."""
        return [m for m in self.messages if m.level == "warning" and m.benign() is None]

    @property
    def exceptions(self) -> list[Message]:
        return [m for m in self.messages if m.kind == "exception"]

    @property
    def fetched(self) -> bool:
        """The viewer received the whole .rrd from the HTTP server."""
        return any(f.complete for f in self.fetches)

    @property
    def missing(self) -> dict[str, set[tuple[str, int]]]:
        """Entities / time points of the file that the viewer's recording lacks."""
        out = {}
        for entity, points in self.expected.items():
            if entity not in self.loaded:
                out[entity] = points or {("static", 0)}
            elif points - self.loaded[entity]:
                out[entity] = points - self.loaded[entity]
        return out

    @property
    def external_requests(self) -> list[str]:
        """Requests of the page to another host than 127.0.0.1."""
        return [u for u in self.requests if _is_external(u)]

    def problems(self) -> list[str]:
        """One line per thing that went wrong; empty when the check passed."""
        out = []
        if self.panic is not None:
            out.append(f"the viewer panicked: {self.panic}")
        if self.errors:
            out.append(f"{len(self.errors)} console error(s), first: {self.errors[0].line()}")
        unknown = [u for u in self.external_requests if refused(u) is None]
        if unknown:
            out.append(f"{len(unknown)} request(s) to hosts other than {HOST}: {unknown[0]}")
        if not self.fetched:
            got = ", ".join(f"{f.path} {f.status} {f.sent}/{f.size} B" for f in self.fetches)
            out.append(f"the recording was never fetched completely ({got or 'no request'})")
        elif not self.loaded:
            out.append("the viewer never had an active recording")
        elif self.missing:
            entity, points = next(iter(sorted(self.missing.items())))
            out.append(
                f"the viewer's recording lacks {len(self.missing)} entit(y/ies) of the file, "
                f"first {entity} ({len(points)} time point(s))"
            )
        if self.screenshot is None:
            out.append("no screenshot was taken")
        else:
            spread = pixel_spread(self.screenshot)
            if spread == 0.0:
                out.append("the screenshot is blank (one colour)")
        return out


# --------------------------------------------------------------------------- helpers


def _is_external(url: str) -> bool:
    parts = urllib.parse.urlsplit(url)
    return parts.scheme in ("http", "https", "ws", "wss") and parts.hostname != HOST


def refused(url: str) -> str | None:
    """Why the page may ask for ``url`` on another host (:data:`REFUSED_HOSTS`), or None."""
    for pattern, why in REFUSED_HOSTS:
        if re.search(pattern, url):
            return why
    return None


def find_chromium() -> str:
    """The Chromium executable: ``$CHROMIUM`` or the first of :data:`CHROMIUM_NAMES` on PATH."""
    env = os.environ.get("CHROMIUM")
    candidates = [env] if env else []
    candidates += [shutil.which(n) or "" for n in CHROMIUM_NAMES]
    for c in candidates:
        if c and os.access(c, os.X_OK):
            return c
    raise NoChromium(
        "no chromium found (apt-get install chromium, or set CHROMIUM=/path/to/chromium)"
    )


def rerun_binary() -> Path:
    """The ``rerun`` CLI binary of rerun-sdk itself (not the Python wrapper in bin/, which
    runs it as a child, so its PID would not be the server's)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        raise ViewerError("rerun-sdk's rerun_cli is not installed")
    exe = Path(spec.origin).with_name("rerun")
    if not exe.is_file():
        raise ViewerError(f"rerun-sdk ships no CLI binary at {exe}")
    return exe


def time_points(rrd: Path | str) -> dict[str, set[tuple[str, int]]]:
    """Entity path -> the (timeline, value) pairs logged on it, of the first recording of
    ``rrd`` (an empty set for static-only entities)."""
    from rerun.chunk import RrdReader

    out: dict[str, set[tuple[str, int]]] = {}
    for chunk in RrdReader(str(rrd)).stream():
        points = out.setdefault(chunk.entity_path, set())
        if chunk.timeline_names:
            batch = chunk.to_record_batch()
            for name in chunk.timeline_names:
                points.update((name, int(v)) for v in batch.column(name).cast("int64").to_pylist())
    return out


def view_names(rrd: Path | str) -> set[str]:
    """The names of the views of the first blueprint in ``rrd`` (none without one)."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(rrd))
    stores = reader.blueprints()
    names: set[str] = set()
    if not stores:
        return names
    for chunk in reader.stream(store=stores[0]):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            for row in batch.column("ViewBlueprint:display_name").to_pylist():
                names.update(n for n in row or [] if n)
    return names


def decode_png(png: bytes):
    """The pixels of a PNG as a float array (rows, columns, channels) in [0, 1]."""
    import matplotlib.image

    return matplotlib.image.imread(io.BytesIO(png), format="png")


def pixel_spread(png: bytes) -> float:
    """Standard deviation of the pixel values of a PNG: 0 for a one-colour image."""
    return float(decode_png(png)[..., :3].std())


# ---------------------------------------------------------------- the recording's server


class _RecordingServer:
    """Serves one file at ``/<name>`` on 127.0.0.1 (a thread), counting what it sends."""

    def __init__(self, path: Path):
        self.data = path.read_bytes()
        self.name = urllib.parse.quote(path.name)
        self.fetches: list[Fetch] = []
        self.origin = "*"
        server = self

        class Handler(http.server.BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, format, *args):  # noqa: A002 - silence the access log
                pass

            def do_GET(self):  # noqa: N802
                if self.path.split("?")[0] != f"/{server.name}":
                    body = b"not found"
                    self.send_response(404)
                    self._headers(len(body))
                    self.wfile.write(body)
                    server.fetches.append(Fetch(self.path, 404, 0, 0))
                    return
                fetch = Fetch(self.path, 200, 0, len(server.data))
                server.fetches.append(fetch)
                self.send_response(200)
                self._headers(len(server.data), "application/octet-stream")
                for i in range(0, len(server.data), 1 << 16):
                    self.wfile.write(server.data[i : i + (1 << 16)])
                    fetch.sent += len(server.data[i : i + (1 << 16)])
                self.wfile.flush()

            def _headers(self, length: int, ctype: str = "text/plain") -> None:
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(length))
                self.send_header("Access-Control-Allow-Origin", server.origin)
                self.send_header("Cache-Control", "no-store")
                self.end_headers()

        self.httpd = http.server.ThreadingHTTPServer((HOST, 0), Handler)
        self.httpd.daemon_threads = True
        self.url = f"http://{HOST}:{self.httpd.server_address[1]}/{self.name}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self) -> _RecordingServer:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join()


# ------------------------------------------------------------------------- processes


def _stop(proc: subprocess.Popen, group: bool = False) -> None:
    """Stop a process started here, by its PID (and its own process group, which it leads:
    Chromium's renderer and GPU processes)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
    if group:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


def _lines(stream, sink: list[str]) -> None:
    for raw in iter(stream.readline, b""):
        sink.append(re.sub(r"\x1b\[[0-9;]*m", "", raw.decode(errors="replace")).rstrip())


@contextmanager
def _web_viewer(rrd_url: str, home: Path, deadline: float) -> Iterator[str]:
    """The rerun-sdk web viewer on 127.0.0.1 (a free port); yields its base URL."""
    exe = rerun_binary()
    env = dict(
        os.environ,
        XDG_CONFIG_HOME=str(home / "config"),
        XDG_DATA_HOME=str(home / "data"),
        XDG_CACHE_HOME=str(home / "cache"),
    )
    # usage analytics off in this private config (the user's own is not touched)
    subprocess.run(
        [exe, "analytics", "disable"],
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        check=True,
        timeout=60,
    )
    cmd = [str(exe), "--serve-web", "--bind", HOST, "--web-viewer-port", "0", rrd_url]
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    out: list[str] = []
    reader = threading.Thread(target=_lines, args=(proc.stderr, out), daemon=True)
    reader.start()
    try:
        pattern = re.compile(rf"web-viewer at (http://{re.escape(HOST)}:\d+)")
        while True:
            found = [m.group(1) for m in map(pattern.search, out) if m]
            if found:
                break
            if proc.poll() is not None or time.monotonic() > deadline:
                last = out[-1] if out else "no output"
                raise ViewerError(f"the rerun web viewer did not start: {last}")
            time.sleep(0.1)
        yield found[0]
    finally:
        _stop(proc)
        reader.join(5)


@contextmanager
def _chromium(exe: str, home: Path, size: tuple[int, int], deadline: float) -> Iterator[int]:
    """Headless Chromium with its DevTools endpoint on 127.0.0.1; yields the port."""
    profile = home / "chromium"
    profile.mkdir()
    cmd = [exe, *chromium_flags(profile, size), "about:blank"]
    log = (home / "chromium.log").open("wb")
    proc = subprocess.Popen(
        cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=log, start_new_session=True
    )
    try:
        port_file = profile / "DevToolsActivePort"
        while not (port_file.is_file() and port_file.read_text().strip()):
            if proc.poll() is not None or time.monotonic() > deadline:
                tail = (home / "chromium.log").read_text(errors="replace").strip().splitlines()
                raise ViewerError(f"chromium did not start: {tail[-1] if tail else 'no output'}")
            time.sleep(0.1)
        yield int(port_file.read_text().split()[0])
    finally:
        _stop(proc, group=True)
        log.close()


def chromium_flags(profile: Path, size: tuple[int, int]) -> list[str]:
    """Chromium's flags: headless, software GPU (SwiftShader) for the viewer's WebGL, DevTools
    on 127.0.0.1 only, and no traffic to any other host."""
    return [
        "--headless=new",
        # WebGL through ANGLE on SwiftShader, Chromium's CPU implementation of the GPU (there
        # is no GPU here). Without these two flags Chromium 156 still falls back to it, with
        # a warning that this automatic fallback is deprecated. WebGPU stays off: headless
        # Chromium offers no adapter ("No available adapters.") and the viewer uses WebGL;
        # forced onto SwiftShader (--enable-unsafe-webgpu --enable-features=Vulkan
        # --use-webgpu-adapter=swiftshader) the viewer panics in createBuffer (32 MiB
        # mappedAtCreation is too large for that implementation)
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist",
        "--remote-debugging-address=" + HOST,
        "--remote-debugging-port=0",  # the port chosen is written to DevToolsActivePort
        f"--user-data-dir={profile}",
        f"--window-size={size[0]},{size[1]}",
        # every host but 127.0.0.1 resolves to nothing, and no proxy is used
        f"--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE {HOST}",
        "--no-proxy-server",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-domain-reliability",
        "--disable-sync",
        "--disable-extensions",
        "--disable-default-apps",
        "--disable-breakpad",
        "--no-first-run",
        "--no-default-browser-check",
        "--password-store=basic",
        "--use-mock-keychain",
        "--disable-dev-shm-usage",  # /dev/shm of a container is small
        "--hide-scrollbars",
        "--mute-audio",
        # root (a container) cannot use Chromium's sandbox
        *(["--no-sandbox"] if hasattr(os, "geteuid") and os.geteuid() == 0 else []),
    ]


# ------------------------------------------------------------------- DevTools protocol


class _DevTools:
    """A minimal Chrome DevTools Protocol client on tornado's websocket."""

    def __init__(self, ws):
        self.ws = ws
        self.next_id = 0
        self.pending: dict[int, asyncio.Future] = {}
        self.listeners: list = []
        self.reader = asyncio.ensure_future(self._read())

    @classmethod
    async def connect(cls, url: str) -> _DevTools:
        from tornado.websocket import websocket_connect

        # a screenshot arrives as one message of a few MB (base64)
        return cls(await websocket_connect(url, max_message_size=256 << 20))

    async def _read(self) -> None:
        while True:
            raw = await self.ws.read_message()
            if raw is None:
                for fut in self.pending.values():
                    if not fut.done():
                        fut.set_exception(ViewerError("chromium closed the DevTools connection"))
                return
            msg = json.loads(raw)
            if "id" in msg:
                if msg["id"] not in self.pending:
                    continue
                fut = self.pending.pop(msg["id"])
                if fut.done():  # timed out
                    continue
                if "error" in msg:
                    fut.set_exception(ViewerError(f"DevTools: {msg['error'].get('message')}"))
                else:
                    fut.set_result(msg.get("result", {}))
            else:
                for listener in self.listeners:
                    listener(msg.get("method", ""), msg.get("params", {}))

    async def send(self, method: str, timeout: float = 60.0, **params: Any) -> dict:
        self.next_id += 1
        fut = asyncio.get_running_loop().create_future()
        self.pending[self.next_id] = fut
        await self.ws.write_message(
            json.dumps({"id": self.next_id, "method": method, "params": params})
        )
        return await asyncio.wait_for(fut, timeout)

    async def evaluate(self, expression: str) -> Any:
        res = await self.send(
            "Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True
        )
        if "exceptionDetails" in res:
            raise ViewerError(
                f"evaluating in the page failed: {_exception_text(res['exceptionDetails'])}"
            )
        return res["result"].get("value")

    def close(self) -> None:
        self.ws.close()
        self.reader.cancel()


def _exception_text(details: dict) -> str:
    exc = details.get("exception") or {}
    return str(exc.get("description") or details.get("text") or exc).splitlines()[0]


def _console_text(params: dict) -> str:
    parts = []
    for arg in params.get("args", []):
        if "value" in arg:
            parts.append(str(arg["value"]))
        else:
            parts.append(str(arg.get("description") or arg.get("type")))
    return " ".join(parts)


# JS: the viewer's state as JSON-able values; `recording` and `blueprint` the active
# recording and blueprint encoded as .rrd by the viewer itself, in base64
_STATE_JS = """(() => {
  const h = window._handle;
  if (!h) return {started: false};
  if (h.has_panicked()) return {started: true, panic: String(h.panic_message())};
  const b64 = (bytes) => {
    let s = '';
    for (let i = 0; i < bytes.length; i += 0x8000)
      s += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
    return btoa(s);
  };
  const out = {started: true, recording: null, blueprint: null};
  try { out.recording = b64(h.save_recording()); } catch (e) { return out; }
  try { out.blueprint = b64(h.save_blueprint()); } catch (e) {}
  return out;
})()"""


async def _drive(
    port: int,
    viewer_url: str,
    report: Report,
    home: Path,
    size: tuple[int, int],
    deadline: float,
) -> None:
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # no proxy: 127.0.0.1
    with opener.open(f"http://{HOST}:{port}/json/list", timeout=30) as r:
        pages = [t for t in json.load(r) if t.get("type") == "page"]
    if not pages:
        raise ViewerError("chromium has no page to drive")
    cdp = await _DevTools.connect(pages[0]["webSocketDebuggerUrl"])

    def on_event(method: str, p: dict) -> None:
        if method == "Runtime.consoleAPICalled":
            level = {"warning": "warning", "error": "error", "assert": "error"}.get(
                p.get("type", ""), p.get("type", "")
            )
            frame = (p.get("stackTrace") or {}).get("callFrames") or [{}]
            report.messages.append(
                Message("console", level, _console_text(p), frame[0].get("url", ""))
            )
        elif method == "Runtime.exceptionThrown":
            d = p.get("exceptionDetails", {})
            report.messages.append(
                Message("exception", "error", _exception_text(d), d.get("url", ""))
            )
        elif method == "Log.entryAdded":
            e = p.get("entry", {})
            report.messages.append(
                Message("log", e.get("level", ""), e.get("text", ""), e.get("url", ""))
            )
        elif method == "Network.requestWillBeSent":
            report.requests.append(p.get("request", {}).get("url", ""))

    cdp.listeners.append(on_event)
    try:
        for domain in ("Runtime", "Log", "Network", "Page"):
            await cdp.send(f"{domain}.enable")
        await cdp.send(
            "Emulation.setDeviceMetricsOverride",
            width=size[0],
            height=size[1],
            deviceScaleFactor=1,
            mobile=False,
        )
        await cdp.send("Page.navigate", url=viewer_url)
        copy = home / "viewer-copy.rrd"
        while True:
            state = await cdp.evaluate(_STATE_JS)
            if state.get("panic") is not None:
                # "panicked at FILE:LINE:" then the message: both, on one line
                report.panic = " ".join(state["panic"].splitlines()[:2]) or "(no message)"
                return
            if state.get("recording"):
                copy.write_bytes(base64.b64decode(state["recording"]))
                try:
                    with warnings.catch_warnings():  # a partial copy has no footer yet
                        warnings.simplefilter("ignore")
                        report.loaded = time_points(copy)
                except (ValueError, RuntimeError):  # no recording store yet, or a partial one
                    report.loaded = {}
                if report.fetched and not report.missing:
                    break
            if time.monotonic() > deadline:
                return  # report.problems() names what is missing
            await asyncio.sleep(0.5)
        # the viewer draws the data over the next frames: screenshot until two agree
        previous = None
        while time.monotonic() < deadline:
            shot = await cdp.send("Page.captureScreenshot", format="png", fromSurface=True)
            png = base64.b64decode(shot["data"])
            report.screenshot = png
            if previous is not None and png == previous and pixel_spread(png) > 0:
                break
            previous = png
            await asyncio.sleep(1.0)
        # late messages of the last frames
        await asyncio.sleep(0.5)
        # the blueprint the viewer shows now, after it has drawn the recording
        state = await cdp.evaluate(_STATE_JS)
        if state.get("blueprint"):
            copy.write_bytes(base64.b64decode(state["blueprint"]))
            report.shown_views = view_names(copy)
    finally:
        try:
            await cdp.send("Browser.close", timeout=10)
        except (ViewerError, asyncio.TimeoutError):
            pass
        cdp.close()


def check_recording(
    recording: Path | str,
    screenshot: Path | str | None = None,
    size: tuple[int, int] = SIZE,
    deadline_s: float = LOAD_DEADLINE_S,
) -> Report:
    """Open ``recording`` (an .rrd) in the rerun-sdk web viewer in headless Chromium and
    report what it logged and showed (:meth:`Report.problems` is empty when all is well);
    ``screenshot``: also write the last screenshot (PNG) there.  Raises :class:`NoChromium`
    without a Chromium, :class:`ViewerError` when a server or the browser does not start."""
    recording = Path(recording)
    chromium = find_chromium()
    report = Report(recording)
    try:
        report.expected = time_points(recording)
        report.expected_views = view_names(recording)
    except (ValueError, RuntimeError, OSError) as e:
        raise ViewerError(f"{recording} is not a readable recording: {e}") from e
    deadline = time.monotonic() + deadline_s
    with tempfile.TemporaryDirectory(prefix="viewer-check-") as tmp:
        home = Path(tmp)
        with (
            _RecordingServer(recording) as server,
            _web_viewer(server.url, home, deadline) as viewer,
        ):
            server.origin = viewer
            report.fetches = server.fetches  # the same list: filled as the viewer fetches
            # persist=0: no viewer state kept between runs; both set, so index.html does not
            # warn that they are missing
            query = urllib.parse.urlencode({"url": server.url, "persist": "0", "notebook": "0"})
            report.viewer_url = f"{viewer}/?{query}"
            with _chromium(chromium, home, size, deadline) as port:
                asyncio.run(_drive(port, report.viewer_url, report, home, size, deadline))
    if screenshot is not None and report.screenshot is not None:
        Path(screenshot).parent.mkdir(parents=True, exist_ok=True)
        Path(screenshot).write_bytes(report.screenshot)
    return report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", type=Path, help="an .rrd, or an .mcap archive to replay first")
    ap.add_argument("--screenshot", type=Path, help="write the viewer's screenshot (PNG) here")
    ap.add_argument("--size", default=f"{SIZE[0]}x{SIZE[1]}", help="viewport WxH [px]")
    ap.add_argument("-v", "--verbose", action="store_true", help="print every console message")
    args = ap.parse_args(argv)
    size = tuple(int(v) for v in args.size.lower().split("x"))
    try:
        with tempfile.TemporaryDirectory(prefix="viewer-replay-") as tmp:
            rrd = args.recording
            if rrd.suffix == ".mcap":
                from pipeline.run.live import replay

                rrd = Path(tmp) / rrd.with_suffix(".rrd").name
                with contextlib.redirect_stdout(io.StringIO()):
                    if replay(args.recording, save=rrd) != 0:
                        raise ViewerError(f"replaying {args.recording} failed")
            report = check_recording(rrd, args.screenshot, size=(size[0], size[1]))
    except NoChromium as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    except (ViewerError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args.verbose:
        for m in report.messages:
            why = m.benign()
            print(m.line() + (f"  [benign: {why}]" if why else ""))
    for m in report.warnings:
        print(f"warning (not listed as benign): {m.line()}", file=sys.stderr)
    if report.screenshot is not None and not report.blueprint_shown:
        print(
            "note: the viewer lays the recording out by its own heuristics, not by the "
            "recording's blueprint",
            file=sys.stderr,
        )
    problems = report.problems()
    if problems:
        print(f"error: {'; '.join(problems)}", file=sys.stderr)
        return 1
    shot = f", screenshot {args.screenshot}" if args.screenshot else ""
    print(
        f"ok: {report.recording.name} loaded in the web viewer ({len(report.loaded)} entities, "
        f"{len(report.messages)} console message(s), none an error){shot}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
