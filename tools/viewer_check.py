"""Look at a Rerun recording as a person would: in the web viewer, in headless Chromium.

``make viewer-check`` runs it on a small recording.  It serves the recording's
folder over HTTP on 127.0.0.1 (with the CORS header the viewer's fetch needs),
starts Rerun's web viewer on 127.0.0.1 (``python -m rerun --serve-web``),
opens it in headless Chromium through Playwright, with WebGL on SwiftShader
(``--use-gl=angle --use-angle=swiftshader --enable-unsafe-swiftshader``: without a
GPU and without these flags the viewer draws a blank page), waits until the
picture is still and the tab bar shows as many tabs as the recording's
blueprint has (the viewer draws a layout of its own until the blueprint
arrives), then clicks each tab and saves a screenshot of each,
``tab-<k>.png``.  It checks each screenshot for the views the recording
should show, by their colours (the sink's, :data:`EXPECTED`): the first tab
(sampled) its rollouts' blue, the second (approximated) the approximation's
red and the candidates' orange, the last (run) the bar charts of the cases
and the metrics (blue) and of the failures (grey); and no tab may show
Rerun's orange warning badge.

Usage::

    python tools/viewer_check.py RECORDING.rrd OUT_DIR [--chromium PATH] [--timeout S]

Exit status 0 when every check passes, 1 otherwise (each failure is printed).
Needs the ``viewer`` extra (Playwright, used with the system's Chromium; no
browser download) and Pillow (a dependency of matplotlib).
"""

from __future__ import annotations

import argparse
import functools
import http.server
import io
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np
from PIL import Image

VIEWPORT = {"width": 1600, "height": 1000}
TAB_BAR = (40, 60)
"""Rows of the tab bar, CSS pixels at this viewport (the viewer's top panel is above)."""
VIEWPORT_X = (200, 1300)
"""Columns between the viewer's side panels at this viewport."""
TABS = 1
"""Rerun's ``ContainerKind`` of a tab container."""
TOLERANCE = 12
"""Largest per-channel difference of a pixel counted as a colour."""
BADGE = (223, 119, 0)
"""Rerun 0.41's warning badge on a view's title bar."""
EXPECTED: dict[str, list[tuple[str, tuple[int, int, int], int]]] = {
    "first": [("sampled rollouts (blue)", (31, 119, 180), 300)],
    "second": [
        ("approximated trajectories (red)", (214, 39, 40), 300),
        ("candidate successors (orange)", (255, 127, 14), 50),
    ],
    "last": [  # bars are drawn lighter than their colour: (31, 119, 180) and black
        ("per-unit bar charts (blue bars)", (87, 153, 199), 20000),
        ("per-unit failures (grey bars)", (64, 64, 64), 15000),
    ],
}
"""Per tab: (what, RGB, the fewest pixels of it) that the screenshot must show.

Measured at this viewport on a 4-unit fig4 recording: sampled blue 10,090 px
(other tabs 0-180), approximated red 6,501 and candidate orange 2,461 (others
0-37), the run tab's blue bars 120,089 (others 0-783) and grey bars 32,402
(others, text only, 3,124-4,421)."""
CHROMIUM_FLAGS = ["--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _CorsHandler(http.server.SimpleHTTPRequestHandler):
    """Static files with ``Access-Control-Allow-Origin: *`` (the viewer is on another port)."""

    def end_headers(self) -> None:
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def log_message(self, format: str, *args: object) -> None:
        """Quiet."""


def serve_folder(folder: Path) -> tuple[http.server.ThreadingHTTPServer, int]:
    """Serve ``folder`` on 127.0.0.1 from a daemon thread; returns the server and its port."""
    handler = functools.partial(_CorsHandler, directory=str(folder))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, int(server.server_address[1])


def start_viewer(timeout: float) -> tuple[subprocess.Popen, int]:
    """Rerun's web viewer (and its idle gRPC proxy) on 127.0.0.1; returns the process, port."""
    web, grpc = free_port(), free_port()
    command = [sys.executable, "-m", "rerun", "--serve-web", "--bind", "127.0.0.1"]
    command += ["--web-viewer-port", str(web), "--port", str(grpc), "--hide-welcome-screen"]
    # its own session: `python -m rerun` runs the rerun binary as a child, and both must stop
    process = subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=2).close()
            return process, web
        except OSError:
            time.sleep(0.5)
    stop(process)
    raise RuntimeError(f"the Rerun web viewer did not answer on 127.0.0.1:{web} in {timeout} s")


def expected_tabs(recording: Path) -> int:
    """How many tabs the recording's blueprint opens with (its largest ``Tabs`` container)."""
    from rerun.chunk import RrdReader

    reader = RrdReader(recording)
    counts = [0]
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            if "ContainerBlueprint:container_kind" not in batch.schema.names:
                continue
            kinds = batch.column("ContainerBlueprint:container_kind").to_pylist()
            contents = batch.column("ContainerBlueprint:contents").to_pylist()
            counts += [len(c or ()) for k, c in zip(kinds, contents, strict=True) if k == [TABS]]
    return max(counts)


def stop(process: subprocess.Popen) -> None:
    """End the viewer's process group (the Python wrapper and the rerun binary it runs)."""
    try:
        os.killpg(process.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    process.wait(timeout=10)


def still_screenshot(
    page: object, timeout: float, interval: float = 6.0, tabs: int | None = None
) -> bytes:
    """A screenshot once two taken ``interval`` seconds apart are identical.

    With ``tabs``, also only once the tab bar shows that many tabs: the
    viewer draws its own layout until the recording's blueprint arrives, and
    loading can pause for longer than ``interval`` on a loaded machine.
    """
    deadline = time.monotonic() + timeout
    previous = None
    while True:
        time.sleep(interval)
        image = page.screenshot(timeout=timeout * 1000)  # type: ignore[attr-defined]
        if time.monotonic() > deadline:
            return bytes(image)
        if image == previous:
            found = tab_centres(
                np.asarray(Image.open(io.BytesIO(image)).convert("RGB")).astype(int)
            )
            if tabs is None or len(found) == tabs:
                return bytes(image)
        previous = image


def pixels(image: np.ndarray, rgb: tuple[int, int, int]) -> int:
    """How many pixels of ``image`` (rows, cols, 3) are within :data:`TOLERANCE` of ``rgb``."""
    return int((np.abs(image - np.array(rgb)).max(axis=2) <= TOLERANCE).sum())


def tab_centres(image: np.ndarray) -> list[tuple[int, int]]:
    """The centres of the tab bar's labels: runs of dark pixels with gaps wider than 12 px."""
    top, bottom = TAB_BAR
    left, right = VIEWPORT_X
    dark = (image[top:bottom, left:right].mean(axis=2) < 160).any(axis=0)
    xs = np.flatnonzero(dark) + left
    if not len(xs):
        return []
    breaks = np.flatnonzero(np.diff(xs) > 12)
    starts = np.concatenate([[xs[0]], xs[breaks + 1]])
    ends = np.concatenate([xs[breaks], [xs[-1]]])
    return [(int(s + e) // 2, (top + bottom) // 2) for s, e in zip(starts, ends, strict=True)]


def check(recording: Path, out: Path, chromium: str, timeout: float) -> list[str]:
    """Screenshot every tab of ``recording`` into ``out``; the failed checks, if any."""
    from playwright.sync_api import sync_playwright

    out.mkdir(parents=True, exist_ok=True)
    server, http_port = serve_folder(recording.parent)
    viewer, web_port = start_viewer(timeout)
    data = urllib.parse.quote(f"http://127.0.0.1:{http_port}/{recording.name}", safe="")
    problems: list[str] = []
    tabs = expected_tabs(recording)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path=chromium, headless=True, args=[*CHROMIUM_FLAGS, "--no-sandbox"]
            )
            page = browser.new_page(viewport=VIEWPORT)  # type: ignore[arg-type]
            started = time.monotonic()
            page.goto(f"http://127.0.0.1:{web_port}/?url={data}")
            shots = [still_screenshot(page, timeout, tabs=tabs)]
            print(f"viewer-check: the recording is drawn after {time.monotonic() - started:.0f} s")
            first = np.asarray(Image.open(_save(out / "tab-0.png", shots[0])).convert("RGB"))
            centres = tab_centres(first.astype(int))
            if len(centres) != tabs:
                problems.append(f"the tab bar shows {len(centres)} tabs, the blueprint has {tabs}")
            for k, (x, y) in enumerate(centres[1:], start=1):
                page.mouse.click(x, y)
                shots.append(still_screenshot(page, timeout, interval=4.0))
                _save(out / f"tab-{k}.png", shots[-1])
            browser.close()
    finally:
        stop(viewer)
        server.shutdown()
    if problems or len(shots) < 3:
        return [*problems, f"screenshots of {len(shots)} tabs, expected at least 3 (see {out})"]
    for which, index in (("first", 0), ("second", 1), ("last", len(shots) - 1)):
        image = np.asarray(Image.open(out / f"tab-{index}.png").convert("RGB")).astype(int)
        for what, rgb, fewest in EXPECTED[which]:
            n = pixels(image, rgb)
            print(f"viewer-check: tab {index}: {what}: {n} px (at least {fewest})")
            if n < fewest:
                problems.append(f"tab {index} ({which}) shows no {what}: {n} px < {fewest}")
    for index in range(len(shots)):
        image = np.asarray(Image.open(out / f"tab-{index}.png").convert("RGB")).astype(int)
        if (n := pixels(image, BADGE)) > 60:  # a badge is ~120 px; anti-aliasing gave <= 17
            problems.append(f"tab {index} shows a warning badge ({n} px of {BADGE})")
    return problems


def _save(path: Path, png: bytes) -> Path:
    path.write_bytes(png)
    return path


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module's docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path, help="the .rrd file")
    parser.add_argument("out", type=Path, help="folder for the screenshots tab-<k>.png")
    parser.add_argument("--chromium", default=shutil.which("chromium") or "", help="browser")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds per wait")
    args = parser.parse_args(argv)
    if not args.chromium:
        print("viewer-check: no chromium on PATH (Debian: apt-get install chromium)")
        return 1
    if not args.recording.is_file():
        print(f"viewer-check: no recording {args.recording}")
        return 1
    started = time.monotonic()
    problems = check(args.recording.resolve(), args.out, args.chromium, args.timeout)
    for problem in problems:
        print(f"viewer-check: FAILED: {problem}")
    verdict = "failed" if problems else "passed"
    took = time.monotonic() - started
    print(f"viewer-check: {verdict} in {took:.0f} s; screenshots in {args.out}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
