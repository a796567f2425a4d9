"""The dashboard's story in headless Chromium against a real ``keyprint serve``.

A submitter marks a synthetic photo by clicking (positions from its annotations, through the
page's canvas transform) and submits it; the job is reconstructed by the real worker; when the
photo does not confirm the marks well enough the job waits in review: the page says why, draws
the suggestion over the photo, the farm lists it under review, "Correct…" opens the annotator
pre-filled with the suggestion, and the submitter confirms it; the job is sliced;
an operator approves it on the farm view and watches the simulated printer's temperatures and
progress change live; the job completes; the 3D and G-code views draw. No page logs a console
error, and the submitter is never offered an operator's action. Screenshots of every page go to
``test-artifacts/dashboard/``.
"""

from __future__ import annotations

import json
import math
import os
import re
import time

import numpy as np
import pytest
from PIL import Image

from services.worker.synth.scene import synthesize
from shared.schemas.blank import BlankSpec
from tests.harness import REPO, Api, Children, free_port, wait_until
from tests.services.api.web.browser import ConsoleLog, canvas_ink, launch, screenshot, sign_in

pytestmark = [pytest.mark.browser, pytest.mark.slow]

BLANK = "TRK-A"
SIM_TIME_SCALE = "60"  # simulated motion 60× real time: a key prints in seconds, slowly enough to watch
SIM_BAUD = "250000"  # at 115200 the wire, not the motion, would set the print's length
MIN_GAP_PX = 14  # screen px between clicks, more than the annotator's hit radius (9 px)
VIEWPORT = {"width": 1440, "height": 900}


@pytest.fixture
def server(tmp_path):
    """``keyprint serve`` with one simulated printer, on SQLite and the embedded broker."""
    data = tmp_path / "data"
    env = {k: v for k, v in os.environ.items() if not k.startswith("KEYPRINT_")}
    env.update(KEYPRINT_DATA_DIR=str(data), PYTHONPATH=str(REPO))
    children = Children(tmp_path / "logs", env)
    port = free_port()
    tokens_file = tmp_path / "tokens.json"
    proc = children.start("serve", ["serve", "--host", "127.0.0.1", "--port", str(port), "--sim-printers", "1",
                                    "--sim-time-scale", SIM_TIME_SCALE, "--sim-baud", SIM_BAUD, "--tokens-file", str(tokens_file)])
    url = f"http://127.0.0.1:{port}"
    probe = Api(url, None)
    try:
        wait_until(lambda: (proc.alive() or pytest.fail(f"serve exited\n{proc.log_tail()}")) and probe.healthy(),
                   90, "keyprint serve's /healthz")
        tokens = json.loads(tokens_file.read_text())
        op = Api(url, tokens["operator"])
        printer = wait_until(lambda: next((p for p in op.http.get("/api/printers").json() if p["state"] == "operational"), None),
                             60, "the simulated printer to be operational")
        op.close()
        yield {"url": url, "tokens": tokens, "printer": printer["name"]}
    except BaseException:
        print(children.logs())
        raise
    finally:
        probe.close()
        children.stop_all()


@pytest.fixture
def photo(tmp_path):
    seed = json.loads((REPO / "shared" / "seed" / "blanks.json").read_text())
    blank = BlankSpec.model_validate(next(b for b in seed if b["name"] == BLANK))
    syn = synthesize(blank, 7, (1600, 1200))
    path = tmp_path / "photo.jpg"
    path.write_bytes(syn.jpeg)
    return path, syn.annotations


@pytest.fixture
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch(p)
        try:
            yield b
        finally:
            b.close()


def to_page(page, x: float, y: float) -> tuple[float, float]:
    return tuple(page.evaluate("([x, y]) => window.keyprintAnnotator.toPage(x, y)", [x, y]))


def clickable(page, points, avoid) -> list:
    """The points a person would click at this zoom: each far enough from the last and from the corners."""
    scale = page.evaluate("window.keyprintAnnotator.view.scale")
    kept = []
    for p in points:
        far = all(math.dist(p, q) * scale >= MIN_GAP_PX for q in avoid)
        if far and (not kept or math.dist(p, kept[-1]) * scale >= MIN_GAP_PX):
            kept.append(p)
    return kept


def text_of(page, selector: str) -> str:
    return (page.locator(selector).first.text_content() or "").strip()


def review_story(sub, base: str, job: dict) -> None:
    """The submitter reads why the job waits, sees the suggestion, opens it pre-filled, confirms."""
    job_id, suggested = job["id"], job["suggested_annotations"]
    sub.wait_for_selector("#review-card:not([hidden])")
    why = text_of(sub, "#review-why")
    assert "confidence" in why and "mm" in why and "from your clicks" in why, why
    marks = sub.eval_on_selector_all("#review-table tbody tr", "rows => rows.map(r => r.dataset.mark)")
    assert marks == ["corner-O", "corner-P", "corner-R", "corner-Q", "curve-lower", "curve-upper"], marks
    shown = text_of(sub, "#review-table tr[data-mark='corner-O'] td.num")
    assert shown == f"{math.floor(job['review']['corners']['O'] * 100 + 0.5)} %", shown  # as Math.round
    sub.wait_for_selector("#suggestion-canvas[data-drawn='true']", timeout=30_000)
    assert canvas_ink(sub, "#suggestion-canvas") > 0.2, "the suggestion over the photo was not drawn"
    assert sub.locator("#confirm-review").is_enabled()
    screenshot(sub, "03a-job-review")

    # the farm lists it under review, with a way to it
    sub.click("a.nav-link[href='/']")
    sub.wait_for_selector(f".group-review tr[data-job='{job_id}'] a:has-text('Review')")
    assert sub.locator(".group-review .count").first.text_content() == "1"
    sub.click(f".group-review tr[data-job='{job_id}'] a:has-text('Review')")
    sub.wait_for_selector("#correct-review")

    # "Correct…" opens the annotator with the suggestion in it, ready to fix
    sub.click("#correct-review")
    sub.wait_for_url(re.compile(rf"/new\?from={job_id}&correct=1$"))
    sub.wait_for_function("window.keyprintAnnotator && window.keyprintAnnotator.W === 1600 && "
                          "Object.keys(window.keyprintAnnotator.corners).length === 4", timeout=30_000)
    assert text_of(sub, "#newjob-title") == f"Correct job {job_id[:8]}"
    assert text_of(sub, "#submit-job") == "Submit correction"
    held = sub.evaluate(f"window.keyprintAnnotator.annotations('{job['blank']}')")
    for n in "OPRQ":
        np.testing.assert_allclose(held["corners"][n], suggested["corners"][n], atol=0.006)
    for curve in ("lower", "upper"):
        assert len(held["curves"][curve]) == len(suggested["curves"][curve])
        np.testing.assert_allclose(held["curves"][curve], suggested["curves"][curve], atol=0.006)
    screenshot(sub, "03b-correct-prefilled")

    # the suggestion looks right: back to the job, and confirm it as it is
    sub.goto(f"{base}/jobs/{job_id}")
    sub.wait_for_selector("#confirm-review")
    sub.click("#confirm-review")
    sub.wait_for_function("document.querySelector('#job-status') && !['Review'].includes(document.querySelector('#job-status')?.textContent)", timeout=30_000)


def test_dashboard_story(server, photo, browser):
    base, tokens = server["url"], server["tokens"]
    photo_path, ann = photo
    log = ConsoleLog()

    # --- the submitter marks the photo and submits it ------------------------------------------
    sub_ctx = browser.new_context(viewport=VIEWPORT)
    sub = sub_ctx.new_page()
    log.watch(sub)
    sub.goto(f"{base}/signin")
    screenshot(sub, "01-signin")
    sign_in(sub, base, tokens["submitter"])
    assert text_of(sub, ".role") == "submitter"

    sub.click("a.nav-link[href='/new']")
    sub.set_input_files("#photo-input", str(photo_path))
    sub.wait_for_function("window.keyprintAnnotator && window.keyprintAnnotator.W === 1600 && window.keyprintAnnotator.H === 1200")
    sub.select_option("#blank-select", BLANK)
    sub.wait_for_selector("#blank-info .schematic")
    corners = [ann["corners"][n] for n in "OPRQ"]
    for n, (x, y) in zip("OPRQ", corners, strict=True):
        assert f"corner {n}" in text_of(sub, "#annot-status")
        sub.mouse.click(*to_page(sub, x, y))
    sub.wait_for_function("document.querySelector('#rect-note').hidden")
    clicked = {}
    for curve in ("lower", "upper"):
        sub.click(f".seg[data-mode='{curve}']")
        clicked[curve] = clickable(sub, ann["curves"][curve], corners)
        assert len(clicked[curve]) >= 8, f"too few clickable {curve} points: {len(clicked[curve])}"
        for x, y in clicked[curve]:
            sub.mouse.click(*to_page(sub, x, y))

    # the annotator holds what was clicked, in full-resolution photo pixels
    held = sub.evaluate(f"window.keyprintAnnotator.annotations('{BLANK}')")
    tol = 1.0 / sub.evaluate("window.keyprintAnnotator.view.scale")  # one screen px
    for n, want in zip("OPRQ", corners, strict=True):
        np.testing.assert_allclose(held["corners"][n], want, atol=tol)
    for curve in ("lower", "upper"):
        want = clicked[curve]
        assert len(held["curves"][curve]) == len(want)
        np.testing.assert_allclose(sorted(held["curves"][curve]), sorted(want), atol=tol)
    assert canvas_ink(sub, "#rectified") > 0.2, "the rectified blade was not drawn"
    assert "✓" in text_of(sub, "#checklist")
    # undo and redo from the keyboard
    sub.focus(".annot-canvas")
    sub.keyboard.press("Control+z")
    assert sub.evaluate("window.keyprintAnnotator.curves.upper.length") == len(clicked["upper"]) - 1
    sub.keyboard.press("Control+Shift+z")
    assert sub.evaluate("window.keyprintAnnotator.curves.upper.length") == len(clicked["upper"])
    sub.mouse.move(*to_page(sub, *clicked["upper"][len(clicked["upper"]) // 2]))  # the loupe, for the screenshot
    screenshot(sub, "02-new-job")

    sub.click("#submit-job")
    sub.wait_for_url(re.compile(r"/jobs/[0-9a-zA-Z_-]+$"), timeout=30_000)
    job_id = sub.url.rsplit("/", 1)[1]
    sub.wait_for_selector("#job-status", timeout=30_000)
    sub.wait_for_function("['Review', 'Ready', 'Failed', 'Cancelled'].includes(document.querySelector('#job-status')?.textContent)",
                          timeout=240_000)
    status = text_of(sub, "#job-status")
    client = Api(base, tokens["submitter"])
    job = client.job(job_id)
    client.close()
    assert (status == "Review") == (job["status"] == "review"), (status, job["status"])
    if status == "Review":  # the photo did not confirm every click: a person looks
        review_story(sub, base, job)
        sub.wait_for_function("['Ready', 'Failed', 'Cancelled'].includes(document.querySelector('#job-status')?.textContent)",
                              timeout=240_000)
        status = text_of(sub, "#job-status")
    assert status == "Ready", f"the job ended {status}: {text_of(sub, '.job-error')}"
    sub.wait_for_selector("#stl-view[data-ready='true']", timeout=30_000)
    sub.wait_for_selector("#gcode-view[data-ready='true']", timeout=30_000)
    sub.wait_for_timeout(300)
    assert canvas_ink(sub, "#stl-view canvas") > 0.03, "the 3D view is blank"
    assert canvas_ink(sub, "#gcode-canvas") > 0.01, "the G-code view is blank"
    layers = int(sub.get_attribute("#gcode-view", "data-layers"))
    assert layers > 5
    sub.fill("#layer-slider", "0")
    sub.dispatch_event("#layer-slider", "input")
    assert text_of(sub, "#layer-label").startswith(f"1 / {layers}")
    assert sub.locator("text=Approve…").count() == 0, "a submitter was offered approval"
    screenshot(sub, "03-job-ready-submitter")

    # the submitter's farm view offers no operator action
    sub.click("a.nav-link[href='/']")
    sub.wait_for_selector(f"tr[data-job='{job_id}']")
    sub.wait_for_selector(".printer-card")
    assert sub.locator("button:has-text('Approve')").count() == 0
    assert sub.locator(".printer-card [data-command]").count() == 0
    assert sub.locator(f"tr[data-job='{job_id}'] button:has-text('Cancel')").count() == 1  # their own job
    screenshot(sub, "04-farm-submitter")
    sub.click("a.nav-link[href='/blanks']")
    sub.wait_for_selector(".blank-card")
    assert sub.locator("form.add-blank").count() == 0
    screenshot(sub, "05-blanks-submitter")

    # --- the operator approves it and watches it print ---------------------------------------------
    op_ctx = browser.new_context(viewport=VIEWPORT)
    op = op_ctx.new_page()
    log.watch(op)
    sign_in(op, base, tokens["operator"])
    card = f".printer-card[data-printer='{server['printer']}']"
    op.wait_for_selector(card)
    op.wait_for_selector(f"tr[data-job='{job_id}'] button:has-text('Approve')")
    screenshot(op, "06-farm-operator-ready")
    op.click(f"tr[data-job='{job_id}'] button:has-text('Approve')")
    op.select_option("#approve-printer", server["printer"])
    screenshot(op, "07-approve-dialog")
    op.click("dialog .btn-primary")

    temps, percents = [], []
    paused_once = False
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        state = op.get_attribute(card, "data-state")
        t = text_of(op, f"{card} [data-role='tool-temp']")
        pct = text_of(op, f"{card} [data-role='percent']")
        if not temps or temps[-1] != t:
            temps.append(t)
        if pct and (not percents or percents[-1] != pct):
            percents.append(pct)
        if len(percents) == 3 and not paused_once:
            paused_once = True
            screenshot(op, "08-farm-printing")
            # emergency stop asks first; cancelling the question changes nothing
            op.click(f"{card} [data-command='emergency-stop']")
            assert "M112" in text_of(op, "dialog.dialog")
            op.click("dialog.dialog button:has-text('Cancel')")
            op.wait_for_selector("dialog.dialog", state="detached", timeout=5_000)
            assert op.get_attribute(card, "data-state") == "printing"
            # pause and resume from the card; the card follows the daemon's reports
            op.click(f"{card} [data-command='pause']")
            op.wait_for_selector(f"{card}[data-state='paused']", timeout=30_000)
            assert op.locator(f"{card} [data-command='resume']").is_enabled()
            op.click(f"{card} [data-command='resume']")
            op.wait_for_selector(f"{card}[data-state='printing']", timeout=30_000)
        if state == "operational" and percents:
            break
        op.wait_for_timeout(200)
    assert len(set(temps)) >= 3, f"the nozzle temperature did not change live: {temps}"
    values = [float(p.split()[0]) for p in percents]
    assert len(values) >= 3 and values[-1] > values[0], f"the progress did not advance live: {percents}"
    assert canvas_ink(op, f"{card} canvas.temp-chart") > 0.02, "the temperature chart is empty"
    op.click(f"{card} a.job-link") if op.locator(f"{card} a.job-link").count() else op.goto(f"{base}/jobs/{job_id}")
    op.wait_for_url(re.compile(f"/jobs/{job_id}$"))
    op.wait_for_function("document.querySelector('#job-status') && document.querySelector('#job-status').textContent === 'Completed'",
                         timeout=120_000)
    op.wait_for_selector("#stl-view[data-ready='true']")
    op.wait_for_selector("#gcode-view[data-ready='true']")
    op.wait_for_timeout(300)
    assert canvas_ink(op, "#stl-view canvas") > 0.03
    assert canvas_ink(op, "#gcode-canvas") > 0.01
    assert text_of(op, "[data-figure='actual_print']") != "—"
    audit = text_of(op, ".audit").lower()
    assert "approve" in audit and "pause" in audit, audit
    if "review" in audit:
        assert "confirm" in audit and "suggestion confirmed" in audit, audit
    screenshot(op, "09-job-completed-operator")
    op.click("a.nav-link[href='/blanks']")
    op.wait_for_selector("form.add-blank")
    # an operator adds a blank; its card (with the reference image drawn from its dimensions) appears
    for field, value in {"name": "TRK-UI", "length": "31", "width": "8.4", "thickness": "2.3",
                         "rib_thickness": "1.1", "handle_length": "22", "handle_width": "20"}.items():
        op.fill(f"#nb-{field}", value)
    # a reference photograph of the new blank, 321 px wide
    ref = photo_path.parent / "trk-ui.png"
    Image.new("RGB", (321, 160), (200, 190, 170)).save(ref)
    op.set_input_files("#nb-reference_image", str(ref))
    op.click("form.add-blank button[type=submit]")
    img = ".blank-card[data-blank='TRK-UI'] img.ref-img[src^='blob:']"
    op.wait_for_selector(img)
    op.wait_for_function(f"document.querySelector(\"{img}\").naturalWidth > 0")
    assert op.evaluate(f"document.querySelector(\"{img}\").naturalWidth") == 321
    screenshot(op, "10-blanks-operator")

    # the submitter's open job page followed along without a reload
    sub.goto(f"{base}/jobs/{job_id}")
    sub.wait_for_function("document.querySelector('#job-status') && document.querySelector('#job-status').textContent === 'Completed'")
    log.assert_clean()
    sub_ctx.close()
    op_ctx.close()


def test_a_submitter_leaves_the_marks_to_keyprint_where_the_blank_allows_it(server, browser, tmp_path):
    """A KW1 photo with no marks at all is accepted once the person asks Keyprint to find them; a
    blank too narrow to search is refused with the API's message, shown on the page."""
    from tests.harness import NARROW_TRACK

    operator = Api(server["url"], server["tokens"]["operator"])
    if not any(b["name"] == NARROW_TRACK["name"] for b in operator.http.get("/api/blanks").json()):
        operator.add_blank(NARROW_TRACK)
    operator.close()
    seed = json.loads((REPO / "shared" / "seed" / "blanks.json").read_text())
    kw1 = BlankSpec.model_validate(next(b for b in seed if b["name"] == "KW1"))
    path = tmp_path / "kw1.jpg"
    path.write_bytes(synthesize(kw1, 3, (1600, 1200)).jpeg)
    log = ConsoleLog()

    def new_job_page(role: str):  # noqa: ANN202
        """A browser signed in as ``role`` on the new-job page, the photo loaded."""
        ctx = browser.new_context(viewport=VIEWPORT)
        page = ctx.new_page()
        log.watch(page)
        sign_in(page, server["url"], server["tokens"][role])
        page.click("a.nav-link[href='/new']")
        page.set_input_files("#photo-input", str(path))
        page.wait_for_function("window.keyprintAnnotator && window.keyprintAnnotator.W === 1600")
        return ctx, page

    ctx, page = new_job_page("submitter")

    # a blade too narrow to search: the curves cannot be found automatically, and the API says so
    page.select_option("#blank-select", NARROW_TRACK["name"])
    assert page.locator("#submit-job").is_disabled()  # without the option, the marks are needed
    page.check("#auto-marks")
    assert "Keyprint will find them" in text_of(page, "#checklist")
    page.click("#submit-job")
    page.wait_for_function("document.querySelector('#submit-error').textContent.includes('too narrow to search')")
    assert NARROW_TRACK["name"] in text_of(page, "#submit-error")
    refused = [e for e in log.errors if "status of 422" in e]
    assert len(refused) == 1  # the browser logs the refused request itself: expected, once
    log.errors.remove(refused[0])

    # a coded edge blank: submitted with only the blank, it becomes a job
    page.select_option("#blank-select", "KW1")
    page.wait_for_function("!document.querySelector('#submit-job').disabled")
    screenshot(page, "11-new-job-automatic")
    page.click("#submit-job")
    page.wait_for_url(re.compile(r"/jobs/[0-9a-f]+$"), timeout=30_000)
    job_id = page.url.rsplit("/", 1)[1]
    client = Api(server["url"], server["tokens"]["submitter"])
    try:
        assert client.job(job_id)["blank"] == "KW1"
        r = client.http.get(f"/api/jobs/{job_id}/audit")
        assert r.json()[0]["detail"] == "blank KW1"

        # Keyprint's own corners are not sure enough today: the job waits; the person corrects it
        # (here: submits the pre-filled suggestion as their correction) and it runs again
        page.wait_for_function("['Review', 'Ready', 'Failed'].includes(document.querySelector('#job-status')?.textContent)",
                               timeout=180_000)
        if text_of(page, "#job-status") == "Review":
            assert "found without clicks: corners and curves" in text_of(page, "#review-why")
            page.click("#correct-review")
            page.wait_for_function("window.keyprintAnnotator && Object.keys(window.keyprintAnnotator.corners).length === 4"
                                   " && window.keyprintAnnotator.curves.upper.length >= 10", timeout=30_000)
            page.click("#submit-job")
            page.wait_for_url(re.compile(rf"/jobs/{job_id}$"), timeout=30_000)
            client.wait_status(job_id, "ready", timeout_s=180)
            job = client.job(job_id)
            assert job["confirmed"] is True and job["attempts"] == 2 and job["review"]["auto"] == []
            actions = [a["action"] for a in client.audit(job_id)]
            held = actions.index("status:reconstructing->review")
            assert actions[held + 1:held + 4] == ["correct", "status:submitted->reconstructing",
                                                  "status:reconstructing->slicing"], actions
            page.wait_for_function("document.querySelector('#job-status')?.textContent === 'Ready'", timeout=30_000)
    finally:
        client.close()
    assert page.locator("#confirmed-marks").count() == 0  # a submitter cannot skip the review
    log.assert_clean()
    ctx.close()

    # an operator vouches for a job at submission: however unsure Keyprint is, it is not held
    ctx, page = new_job_page("operator")
    page.select_option("#blank-select", "KW1")
    page.check("#auto-marks")
    page.check("#confirmed-marks")
    page.wait_for_function("!document.querySelector('#submit-job').disabled")
    page.click("#submit-job")
    page.wait_for_url(re.compile(r"/jobs/[0-9a-f]+$"), timeout=30_000)
    job_id = page.url.rsplit("/", 1)[1]
    op = Api(server["url"], server["tokens"]["operator"])
    try:
        op.wait_status(job_id, "ready", timeout_s=180)
        job = op.job(job_id)
        assert job["confirmed"] is True and "review" not in job["stages"] and job["review"]["auto"] == ["corners", "curves"]
        assert op.audit(job_id)[0]["detail"] == "blank KW1, confirmed at submission"
    finally:
        op.close()
    log.assert_clean()
    ctx.close()
