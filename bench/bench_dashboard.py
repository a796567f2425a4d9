"""The annotation page with a 12-megapixel photo: is marking smooth? (headless Chromium)

Measures, in the browser, the annotator's photo load (decode + 2048 px working copy + pixels for
the warp), a full canvas redraw with the loupe, the rectified-blade warp the page redraws on every
click, and — as the baseline measured in the same run — the same redraw from the full-resolution
bitmap, which is what a page without a working copy would do. Medians; 60 fps leaves 16.7 ms.
"""

from __future__ import annotations

import statistics
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import uvicorn
from fastapi import FastAPI, Response

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.api.web import mount  # noqa: E402
from tests.harness import free_port  # noqa: E402
from tests.services.api.web.browser import launch  # noqa: E402

W, H = 4000, 3000

PAGE_JS = """
async ([url, reps]) => {
  const {Annotator} = await import('/static/js/annotator.js');
  const {warpBlade} = await import('/static/js/homography.js');
  const box = document.createElement('div');
  box.style.cssText = 'position:fixed;left:0;top:0;width:1000px;height:700px';
  document.body.append(box);
  const a = new Annotator(box);
  a.resize();
  const blob = await (await fetch(url)).blob();
  const med = (xs) => xs.sort((p, q) => p - q)[Math.floor(xs.length / 2)];
  const load = [];
  for (let i = 0; i < 3; i++) { const t = performance.now(); await a.load(blob); load.push(performance.now() - t); }
  a.setBlade(30, 8.6, ['lower', 'upper']);
  Object.assign(a.corners, {O: [1200, 1900], P: [2900, 1700], R: [2860, 1180], Q: [1180, 1400]});
  for (let i = 0; i < 40; i++) a.curves.upper.push([1300 + i * 38, 1350 - (i % 5) * 12]);
  a.pointer = [500, 350];
  const Hm = a.homography();
  const flush = () => a.canvas.getContext('2d').getImageData(0, 0, 1, 1);
  const time = (f) => { const xs = []; for (let i = 0; i < reps; i++) { const t = performance.now(); f(i); flush(); xs.push(performance.now() - t); } return med(xs); };
  a.draw();
  const redraw = time(() => a.draw());                                              // a click: marks change
  const view = time((i) => { a.view.ox += i % 2 ? 0.5 : -0.5; a.draw(); });           // a pan or zoom step
  const loupe = time(() => a.drawLoupe());
  a.smoothing = 'high';
  const viewHigh = time((i) => { a.view.ox += i % 2 ? 0.5 : -0.5; a.draw(); });
  a.smoothing = undefined;                                          // a pointer move
  const work = a.work;
  a.work = a.full;  // the baseline: every redraw scales the 12 MP bitmap
  const naive = time((i) => { a.layerKey = null; a.view.ox += i % 2 ? 0.5 : -0.5; a.draw(); });
  a.work = work;
  const sc = 560 / 32, ow = Math.round(32 * sc), oh = Math.round(10.6 * sc);
  const out = new Uint8ClampedArray(ow * oh * 4);
  const warp = [];
  for (let i = 0; i < reps; i++) { const t = performance.now(); warpBlade(a.workData, a.k, Hm, -1, 9.6, sc, ow, oh, out); warp.push(performance.now() - t); }
  return {load: med(load), redraw, view, viewHigh, loupe, naive, warp: med(warp), work: [a.work.width, a.work.height], out: [ow, oh]};
}
"""


def photo() -> bytes:
    rng = np.random.default_rng(1)
    small = rng.integers(0, 255, (H // 8, W // 8, 3), np.uint8)
    img = cv2.resize(small, (W, H), interpolation=cv2.INTER_CUBIC)
    img = cv2.GaussianBlur(img, (0, 0), 2) + rng.integers(0, 12, (H, W, 3), np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buf.tobytes()


def main() -> None:
    from playwright.sync_api import sync_playwright

    data = photo()
    app = FastAPI()

    @app.get("/bench-photo.jpg")
    def bench_photo() -> Response:
        return Response(data, media_type="image/jpeg")

    mount(app)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    t = threading.Thread(target=server.run, daemon=True)
    t.start()
    while not server.started:
        time.sleep(0.05)
    runs = []
    try:
        with sync_playwright() as p:
            b = launch(p)
            for _ in range(3):
                page = b.new_page(viewport={"width": 1200, "height": 800})
                page.goto(f"http://127.0.0.1:{port}/signin")
                page.wait_for_selector("#token")
                runs.append(page.evaluate(PAGE_JS, ["/bench-photo.jpg", 15]))
                page.close()
            b.close()
    finally:
        server.should_exit = True
        t.join(10)
    m = {k: statistics.median(r[k] for r in runs) for k in ("load", "redraw", "view", "viewHigh", "loupe", "naive", "warp")}
    work, out = runs[0]["work"], runs[0]["out"]
    print("## Dashboard: marking a 12 MP photo\n")
    print(f"Headless Chromium (SwiftShader, no GPU), a {W}×{H} JPEG ({len(data) / 1e6:.1f} MB); "
          f"working copy {work[0]}×{work[1]}; rectified blade {out[0]}×{out[1]} px. "
          f"Medians of 3 page loads × 15 repetitions.\n")
    print("| step | median | note |")
    print("| --- | ---: | --- |")
    print(f"| load photo (decode, working copy, pixels for the warp) | {m['load']:.0f} ms | once per photo |")
    print(f"| click or drag: blit the photo layer, redraw marks and loupe | {m['redraw']:.1f} ms | every click |")
    print(f"| pan or zoom: render the photo layer from the working copy | {m['view']:.1f} ms | every view change |")
    print(f"| pan or zoom with 'high' smoothing quality (not used) | {m['viewHigh']:.1f} ms | for comparison |")
    print(f"| pointer move: the loupe alone (from the 12 MP bitmap) | {m['loupe']:.1f} ms | every hover |")
    print(f"| baseline: pan or zoom scaling the full 12 MP bitmap | {m['naive']:.1f} ms | what the working copy avoids |")
    print(f"| rectified blade warp | {m['warp']:.1f} ms | every click or drag |")
    print(f"\nPan/zoom speed-up of the working copy over the baseline: **{m['naive'] / m['view']:.1f}×**; "
          f"a click costs redraw + warp = {m['redraw'] + m['warp']:.1f} ms (a 60 fps frame is 16.7 ms).")

if __name__ == "__main__":
    main()
