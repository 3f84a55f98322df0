"""reproduce's index.html in a real browser: headless Chromium loads it and every table, figure and 3D
recording it links.

The page is written by the real writer (:func:`mdjax.reproduce.html.write_index`) over a fixture run folder
(CSV/Markdown/LaTeX tables, PNG figures, ``recordings/*.rrd`` with their ``recordings.json`` manifest), served over HTTP on 127.0.0.1 and opened by a small harness page
in the same folder that loads ``index.html`` in an iframe, waits for every image and fetches every link, then
writes what it saw into its DOM, which ``--dump-dom`` prints.
"""

from __future__ import annotations

import functools
import http.server
import json
import re
import shutil
import struct
import subprocess
import threading
import zlib

import pytest

from mdjax.reproduce.html import write_index

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian package chromium not installed (scripts/setup.sh)")

HARNESS = """<!doctype html><html><body><pre id="out">pending</pre>
<iframe id="f" src="index.html" style="width:1000px;height:800px"></iframe>
<script>
document.getElementById("f").addEventListener("load", async () => {
  const d = document.getElementById("f").contentDocument;
  const res = {title: d.title, tables: d.querySelectorAll("table").length, images: [], links: []};
  for (const img of d.images) {
    if (!img.complete) await new Promise(r => { img.onload = r; img.onerror = r; });
    res.images.push([img.getAttribute("src"), img.naturalWidth, img.naturalHeight]);
  }
  for (const a of d.querySelectorAll("a[href]")) {
    const r = await fetch(a.href);
    const body = await r.arrayBuffer();
    res.links.push([a.getAttribute("href"), r.status, body.byteLength]);
  }
  document.getElementById("out").textContent = JSON.stringify(res);
});
</script></body></html>"""


def _png(width: int, height: int) -> bytes:
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    raw = b"".join(b"\0" + bytes([40, 120, 200]) * width for _ in range(height))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def _fixture(out):
    (out / "tables").mkdir(parents=True)
    (out / "figures").mkdir()
    tables = []
    for name in ("gen_table", "plan_table"):
        csv_ = out / "tables" / f"{name}.csv"
        csv_.write_text("method,p_det,mOPR@1m\nroom_prior,0.61,0.42\ngt_oracle,1.0,\n")
        (out / "tables" / f"{name}.md").write_text(f"| {name} |\n")
        (out / "tables" / f"{name}.tex").write_text(f"% {name}\n\\begin{{tabular}}{{l}}\\end{{tabular}}\n")
        tables += [csv_, csv_.with_suffix(".md"), csv_.with_suffix(".tex")]
    figures = []
    for name, (w, h) in {"curves": (7, 5), "gate_sweep": (11, 3)}.items():
        f = out / "figures" / f"{name}.png"
        f.write_bytes(_png(w, h))
        figures.append(f)
    recordings = []
    (out / "recordings").mkdir()
    for i, tid in enumerate(("c000_chair_0", "c001_bed_0")):
        f = out / "recordings" / f"{tid}.rrd"
        f.write_bytes(bytes(range(256)) * (3 + i))   # the links are what is checked, not the format
        recordings.append({"task_id": tid, "file": f"recordings/{tid}.rrd", "bytes": f.stat().st_size,
                           "in_plan_figure": i == 0, "contains": "visible cloud (10 points)",
                           "command": f"rerun recordings/{tid}.rrd"})
    (out / "recordings" / "recordings.json").write_text(json.dumps(
        {"max_points_per_cloud": 20000, "max_worlds": 8, "source": "room_prior", "recordings": recordings}))
    summary = {"config": {"contexts": 2, "quick": True}, "runtime": {"total_s": 1.0},
               "checks": [{"check": "p_det(room_prior) > p_det(uniform)", "holds": True, "detail": {"a": 1}}]}
    write_index(out, summary, tables, figures)
    (out / "harness.html").write_text(HARNESS)
    return tables, figures, [out / r["file"] for r in recordings]


def _render(folder) -> dict:
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(folder))
    handler.log_message = lambda *a, **k: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    profile = folder.parent / f"chromium-profile-{folder.name}"
    profile.mkdir()
    try:
        cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               f"--user-data-dir={profile}", "--virtual-time-budget=15000", "--dump-dom",
               f"http://127.0.0.1:{server.server_address[1]}/harness.html"]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    finally:
        server.shutdown()
        server.server_close()
    m = re.search(r'<pre id="out">(.*?)</pre>', res.stdout, flags=re.S)
    assert m is not None, f"no harness output; chromium rc {res.returncode}: {res.stderr[-2000:]}"
    assert m.group(1) != "pending", f"the harness did not finish: {res.stderr[-2000:]}"
    import html

    return json.loads(html.unescape(m.group(1)))


@pytest.mark.slow
def test_index_html_loads_every_table_figure_and_recording(tmp_path):
    out = tmp_path / "run"
    tables, figures, recordings = _fixture(out)
    seen = _render(out)
    assert seen["title"] == "mdjax reproduce"
    assert seen["tables"] == 3  # each CSV rendered as an HTML table, and the recordings table
    images = {src: (w, h) for src, w, h in seen["images"]}
    assert images == {"figures/curves.png": (7, 5), "figures/gate_sweep.png": (11, 3)}
    links = {href: (status, size) for href, status, size in seen["links"]}
    assert set(links) == {str(p.relative_to(out)) for p in tables + recordings}
    for href, (status, size) in links.items():
        assert status == 200 and size == (out / href).stat().st_size


@pytest.mark.slow
def test_a_missing_figure_is_seen_as_broken(tmp_path):
    out = tmp_path / "run"
    _fixture(out)
    (out / "figures" / "curves.png").unlink()
    (out / "tables" / "plan_table.tex").unlink()
    (out / "recordings" / "c001_bed_0.rrd").unlink()
    seen = _render(out)
    images = {src: w for src, w, _ in seen["images"]}
    assert images["figures/curves.png"] == 0 and images["figures/gate_sweep.png"] == 11
    links = {href: status for href, status, _ in seen["links"]}
    assert links["tables/plan_table.tex"] == 404
    assert links["recordings/c001_bed_0.rrd"] == 404 and links["recordings/c000_chair_0.rrd"] == 200
