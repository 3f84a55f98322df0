"""How ``docs/viewer.png`` was made: rerun's own web viewer (bundled in rerun-sdk, no network) showing a
recording, screenshotted by headless Chromium with software WebGL (SwiftShader).

Usage::

    .venv/bin/python -m mdjax.reproduce.recordings --run runs/quick --task c000_chair_0 --rrd runs/quick/c000.rrd
    .venv/bin/python docs/viewer_screenshot.py runs/quick/c000.rrd docs/viewer.png

``rerun --serve-web FILE.rrd`` hosts the web viewer (HTTP) and the recording (gRPC); a harness page holds
the viewer in an iframe and one image whose server answers only after ``--wait`` seconds, so Chromium's
``--screenshot`` (taken at the page's load event) waits for the viewer to load its wasm and the data. The
picture is quantised to 128 colours to stay small. Measured here (2 shared cores): the viewer was drawn
within 150 s.
"""

from __future__ import annotations

import argparse
import http.server
import shutil
import subprocess
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

WEB, GRPC, HARNESS = 9190, 9877, 9191


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd")
    ap.add_argument("png")
    ap.add_argument("--wait", type=float, default=150.0, help="seconds before the screenshot")
    ap.add_argument("--size", default="1400,900", help="window size W,H")
    args = ap.parse_args(argv)
    rerun = shutil.which("rerun") or str(Path(__file__).resolve().parents[1] / ".venv" / "bin" / "rerun")
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    viewer = subprocess.Popen([rerun, "--serve-web", "--web-viewer-port", str(WEB), "--port", str(GRPC),
                               "--renderer", "webgl", args.rrd], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    w, h = (int(v) for v in args.size.split(","))
    url = f"http://127.0.0.1:{WEB}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{GRPC}%2Fproxy&renderer=webgl"
    page = (f"<!doctype html><html><body style='margin:0'><iframe src='{url}' style='border:0;width:{w}px;"
            f"height:{h}px'></iframe><img src='/slow' style='display:none'></body></html>").encode()

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            if self.path == "/slow":
                time.sleep(args.wait)
                self.send_response(404)
                self.end_headers()
                return
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(page)

        def log_message(self, *a):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", HARNESS), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        for _ in range(60):   # the web viewer is up
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{WEB}/", timeout=2)
                break
            except OSError:
                time.sleep(1)
        with tempfile.TemporaryDirectory() as profile:
            raw = Path(profile) / "shot.png"
            subprocess.run([chromium, "--headless=new", "--no-sandbox", "--no-first-run",
                            "--disable-background-networking", "--disable-component-update", "--disable-sync",
                            f"--user-data-dir={profile}", "--use-gl=angle", "--use-angle=swiftshader",
                            "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", f"--window-size={w},{h}",
                            f"--screenshot={raw}", f"http://127.0.0.1:{HARNESS}/"],
                           check=True, capture_output=True, timeout=args.wait + 120)
            from PIL import Image

            from mdjax.io import atomic_path

            with atomic_path(args.png) as tmp:
                Image.open(raw).convert("RGB").quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(
                    tmp, format="PNG", optimize=True)
    finally:
        server.shutdown()
        viewer.terminate()
        viewer.wait(timeout=30)
    print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
