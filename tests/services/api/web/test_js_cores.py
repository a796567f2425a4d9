"""The dashboard's pure JavaScript cores, run in Chromium against the Python implementations.

The annotation page computes the blade homography and the rectified warp in the browser; they
must agree with the reconstruction's (``services.worker.reconstruct.homography``), or the person
clicking would see a different blade from the one that gets printed.
"""

from __future__ import annotations

import io
import json

import cv2
import numpy as np
import pytest
from PIL import Image

from services.worker.reconstruct.homography import apply_homography, blade_rectangle, fit_homography

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def js(page, module: str, body: str, *args):
    """Run ``body`` (an async function body with the module bound as ``m``) in the page."""
    return page.evaluate(
        f"async (args) => {{ const m = await import('/static/js/{module}'); {body} }}", list(args)
    )


@pytest.mark.parametrize("seed", range(6))
def test_blade_homography_matches_the_reconstruction(page, seed):
    rng = np.random.default_rng(seed)
    L, W = rng.uniform(20, 40), rng.uniform(6, 12)
    # a perspective view of the blade: a random projectivity applied to the rectangle
    T = np.array([[rng.uniform(20, 60), rng.uniform(-15, 15), rng.uniform(200, 2000)],
                  [rng.uniform(-15, 15), rng.uniform(20, 60), rng.uniform(200, 1500)],
                  [rng.uniform(-3e-3, 3e-3), rng.uniform(-3e-3, 3e-3), 1.0]])
    rect = blade_rectangle(L, W)
    corners = apply_homography(T, rect)
    probe = np.column_stack([rng.uniform(0, L, 20), rng.uniform(0, W, 20)])
    got = js(page, "homography.js", """
        const [c, L, W, probe] = args;
        const H = m.bladeHomography({O: c[0], P: c[1], R: c[2], Q: c[3]}, L, W);
        const Hi = m.invert(H);
        return {fwd: probe.map(([x, y]) => m.apply(H, x, y)),
                back: m.toBlade(Hi, probe.map(([x, y]) => m.apply(H, x, y)))};
    """, corners.tolist(), L, W, probe.tolist())
    # the pipeline's T maps photo px → blade mm; its inverse is the page's H
    t_photo_to_blade = fit_homography(corners, rect)
    expected = apply_homography(np.linalg.inv(t_photo_to_blade), probe)
    np.testing.assert_allclose(np.array(got["fwd"]), expected, atol=1e-6)
    np.testing.assert_allclose(np.array(got["back"]), probe, atol=1e-7)


def test_degenerate_corners_give_no_homography(page):
    got = js(page, "homography.js", """
        const bow = {O: [0, 0], P: [100, 0], R: [0, 50], Q: [100, 50]};   // self-intersecting
        const line = {O: [0, 0], P: [50, 0], R: [100, 0], Q: [10, 30]};   // three in a line
        const fine = {O: [0, 0], P: [100, 5], R: [98, 40], Q: [2, 35]};
        return [m.bladeHomography(bow, 30, 9), m.bladeHomography(line, 30, 9), !!m.bladeHomography(fine, 30, 9)];
    """)
    assert got == [None, None, True]


def test_rectified_warp_matches_opencv(page):
    """warpBlade (working copy at half size) against cv2.warpPerspective on the full photo."""
    h, w = 600, 800
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack([(xx * 0.3) % 255, (yy * 0.4) % 255, ((xx + yy) * 0.2) % 255], -1)
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 3).astype(np.uint8)
    L, W, s = 30.0, 9.0, 10.0  # mm, mm, output px per mm
    corners = np.array([[180, 420], [650, 380], [640, 250], [200, 300]], float)
    work = cv2.resize(img, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    out = js(page, "homography.js", """
        const [c, L, W, s, data, ww, wh] = args;
        const H = m.bladeHomography({O: c[0], P: c[1], R: c[2], Q: c[3]}, L, W);
        const src = {data: Uint8ClampedArray.from(data), width: ww, height: wh};
        const ow = Math.round(L * s), oh = Math.round(W * s);
        return Array.from(m.warpBlade(src, 0.5, H, 0, W, s, ow, oh));
    """, corners.tolist(), L, W, s,
        np.dstack([work, np.full(work.shape[:2], 255, np.uint8)]).ravel().tolist(), w // 2, h // 2)
    got = np.array(out, np.uint8).reshape(int(W * s), int(L * s), 4)[..., :3].astype(float)
    # OpenCV: output pixel (i, j) centre ↔ blade ((i + ½)/s, W − (j + ½)/s)
    dst = np.array([[0, W * s], [L * s, W * s], [L * s, 0], [0, 0]], float) - 0.5
    M = cv2.getPerspectiveTransform(corners.astype(np.float32), dst.astype(np.float32))
    ref = cv2.warpPerspective(img, M, (int(L * s), int(W * s)), flags=cv2.INTER_LINEAR).astype(float)
    err = np.abs(got - ref)[5:-5, 5:-5]
    assert np.median(err) < 3 and np.percentile(err, 99) < 20, (np.median(err), np.percentile(err, 99))


def test_sse_parser_handles_split_chunks_and_keepalives(page):
    got = js(page, "events.js", """
        const p = new m.SseParser();
        const out = [];
        for (const chunk of [": keep-alive\\n\\n", "id: 7\\nevent: job\\nda", "ta: {\\"id\\": \\"a\\"}\\n", "\\nid: 8\\r\\nevent: printer\\r\\ndata: {}\\r\\n\\r\\n"]) {
          out.push(...p.feed(chunk));
        }
        return {out, last: p.lastId};
    """)
    assert got["out"] == [{"event": "job", "id": "7", "data": '{"id": "a"}'}, {"event": "printer", "id": "8", "data": "{}"}]
    assert got["last"] == "8"


GCODE = """; generated for the test
G90
M82
G28
G1 Z0.2 F600
;LAYER:0
;TYPE:External perimeter
G1 X10 Y10 F3000
G1 X20 Y10 E1.0
G1 X20 Y15 E1.5
;TYPE:Solid infill
G1 X10 Y15 E2.5
G1 X15 Y12
;LAYER:1
G1 Z0.4
G1 X10 Y10
G1 X20 Y10 E3.5
G92 E0
G1 X20 Y15 E0.5
G1 Z5 F600
G1 X0 Y0
"""


def test_gcode_layers_moves_and_bounds(page):
    got = js(page, "gcode.js", """
        const r = m.parseGcode(args[0]);
        return {z: r.layers.map((L) => L.z), moves: r.layers.map((L) => Array.from(L.moves)), bounds: r.bounds};
    """, GCODE)
    assert got["z"] == pytest.approx([0.2, 0.4])
    first = np.array(got["moves"][0]).reshape(-1, 5)
    assert first[:, 4].tolist() == [0, 2, 2, 3, 0]  # travel, perimeter ×2, infill, travel
    second = np.array(got["moves"][1]).reshape(-1, 5)
    assert (second[:, 4] > 0).sum() == 2  # the move after G92 E0 still extrudes
    assert got["bounds"] == {"minX": 10, "minY": 10, "maxX": 20, "maxY": 15}


def _jpeg_with_orientation(orientation: int) -> bytes:
    im = Image.new("RGB", (40, 20), (200, 30, 30))
    exif = Image.Exif()
    exif[0x0112] = orientation
    buf = io.BytesIO()
    im.save(buf, "JPEG", exif=exif.tobytes())
    return buf.getvalue()


def test_photos_are_decoded_as_stored_like_the_pipeline(page):
    """A rotated-EXIF photo keeps its stored size (40×20), as the pipeline reads it."""
    data = _jpeg_with_orientation(6)  # "rotate 90° CW to view"
    got = js(page, "exif.js", """
        const bytes = Uint8Array.from(args[0]).buffer;
        const plain = await createImageBitmap(new Blob([bytes], {type: 'image/jpeg'}));
        const {bytes: fixed, orientation} = m.asStored(bytes);
        const stored = await createImageBitmap(new Blob([fixed], {type: 'image/jpeg'}));
        return {orientation, viewer: [plain.width, plain.height], stored: [stored.width, stored.height],
                again: m.findOrientation(fixed).orientation};
    """, list(data))
    assert got["orientation"] == 6
    assert got["viewer"] == [20, 40]  # what the browser would do on its own
    assert got["stored"] == [40, 20]
    assert got["again"] == 1


def test_temperature_history_keeps_the_window(page):
    got = js(page, "chart.js", """
        const h = new m.TempHistory(60);
        const t0 = 1_000_000;
        for (let i = 0; i <= 240; i++) h.add(t0 + i * 500, {tool: {actual: 20 + i, target: 210}, bed: {actual: 20, target: 60}});
        h.add(t0 + 240 * 500 + 100, {tool: {actual: 999, target: 210}, bed: {actual: 20, target: 60}});  // a burst: coalesced
        return {n: h.samples.length, first: h.samples[0].t - t0, last: h.samples.at(-1).tool};
    """)
    # the newest sample is at 120.1 s, so the window keeps 60.5 s .. 120 s (the last one replaced)
    assert got["n"] == 120
    assert got["first"] == 60_500
    assert got["last"] == 999


def test_annotator_places_corners_in_order_and_undoes(page):
    """The canvas transform round-trips, clicks place O, P, R, Q in order, curve points stay sorted."""
    buf = io.BytesIO()
    Image.new("RGB", (1200, 900), (90, 90, 90)).save(buf, "PNG")
    got = page.evaluate("""async (bytes) => {
        const {Annotator} = await import('/static/js/annotator.js');
        const box = document.createElement('div');
        box.style.cssText = 'position:fixed;left:0;top:0;width:800px;height:600px';
        document.body.append(box);
        const a = new Annotator(box);
        a.resize();
        await a.load(new Blob([Uint8Array.from(bytes)], {type: 'image/png'}));
        a.setBlade(30, 9, ['lower', 'upper']);
        const click = async ([x, y]) => {
          const [px, py] = a.toPage(x, y);
          for (const type of ['pointerdown', 'pointerup']) {
            a.canvas.dispatchEvent(new PointerEvent(type, {clientX: px, clientY: py, button: 0, bubbles: true, pointerId: 1}));
          }
        };
        const corners = [[100, 700], [1100, 650], [1090, 350], [110, 380]];
        for (const c of corners) await click(c);
        const mode = a.mode;
        for (const p of [[900, 520], [300, 540], [600, 530]]) await click(p);
        const lower = a.curves.lower.map((p) => p.map(Math.round));
        a.undo();
        const afterUndo = a.curves.lower.length;
        a.redo();
        return {corners: a.corners, mode, lower, afterUndo, again: a.curves.lower.length, round: a.toPhoto(...a.toScreen(123.25, 456.5))};
    }""", list(buf.getvalue()))
    for name, want in zip("OPRQ", [[100, 700], [1100, 650], [1090, 350], [110, 380]], strict=True):
        np.testing.assert_allclose(got["corners"][name], want, atol=1.0)
    assert got["mode"] == "lower"  # after the fourth corner the first curve is next
    assert got["lower"] == [[300, 540], [600, 530], [900, 520]]  # sorted shoulder → tip
    assert (got["afterUndo"], got["again"]) == (2, 3)
    np.testing.assert_allclose(got["round"], [123.25, 456.5], atol=1e-9)
    json.dumps(got)


def test_annotator_drag_and_right_click_delete(page):
    """Dragging a corner moves it (one undo step); a right-click removes a curve point."""
    buf = io.BytesIO()
    Image.new("RGB", (1200, 900), (90, 90, 90)).save(buf, "PNG")
    got = page.evaluate("""async (bytes) => {
        const {Annotator} = await import('/static/js/annotator.js');
        const box = document.createElement('div');
        box.style.cssText = 'position:fixed;left:0;top:0;width:800px;height:600px';
        document.body.append(box);
        const a = new Annotator(box);
        a.resize();
        await a.load(new Blob([Uint8Array.from(bytes)], {type: 'image/png'}));
        a.setBlade(30, 9, ['upper']);
        const fire = (type, [x, y], extra = {}) => {
          const [px, py] = a.toPage(x, y);
          a.canvas.dispatchEvent(new PointerEvent(type, {clientX: px, clientY: py, button: 0, bubbles: true, pointerId: 1, ...extra}));
        };
        for (const c of [[100, 700], [1100, 650], [1090, 350], [110, 380]]) { fire('pointerdown', c); fire('pointerup', c); }
        const mode = a.mode;
        for (const p of [[300, 400], [600, 390], [900, 380]]) { fire('pointerdown', p); fire('pointerup', p); }
        fire('pointerdown', [1100, 650]); fire('pointermove', [1050, 640]); fire('pointermove', [1000, 630]); fire('pointerup', [1000, 630]);
        const moved = a.corners.P.map(Math.round);
        const [px, py] = a.toPage(600, 390);
        a.canvas.dispatchEvent(new MouseEvent('contextmenu', {clientX: px, clientY: py, bubbles: true, cancelable: true}));
        const afterDelete = a.curves.upper.map((p) => p.map(Math.round));
        a.undo();
        const undoDelete = a.curves.upper.length;
        a.undo();
        const undoDrag = a.corners.P.map(Math.round);
        return {mode, moved, afterDelete, undoDelete, undoDrag, json: a.annotations('KW1')};
    }""", list(buf.getvalue()))
    assert got["mode"] == "upper"  # an edge blank has only the upper curve
    assert got["moved"] == [1000, 630]
    assert got["afterDelete"] == [[300, 400], [900, 380]]
    assert got["undoDelete"] == 3
    assert got["undoDrag"] == [1100, 650]
    assert set(got["json"]) == {"blank", "corners", "curves"} and set(got["json"]["curves"]) == {"upper"}


def test_actions_offered_follow_the_role(page):
    got = js(page, "auth.js", """
        const job = {owner: 'sam', status: 'ready'};
        const other = {owner: 'kim', status: 'ready'};
        const out = {};
        for (const [name, role] of [['sam', 'submitter'], ['olga', 'operator'], ['ada', 'admin'], ['d300', 'printer']]) {
          m.session.name = name; m.session.role = role;
          out[role] = [m.canOnJob('approve', job), m.canOnJob('cancel', job), m.canOnJob('cancel', other),
                       m.canControlPrinters(), m.canAddBlanks(), m.canSubmit()];
        }
        return out;
    """)
    assert got == {
        "submitter": [False, True, False, False, False, True],
        "operator": [True, True, True, True, True, True],
        "admin": [True, True, True, True, True, True],
        "printer": [False, False, False, False, False, False],
    }
