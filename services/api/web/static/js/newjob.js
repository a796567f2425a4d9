// New job: upload a photo, pick the blank, click the corners and curve points, watch the
// rectified blade and the curves (mm) update, submit. The curves, or the corners and the curves,
// may be left to Keyprint (blanks that allow it: the API says which). With ?from=<id>&correct=1
// the page corrects a job waiting in review: pre-filled with its suggestion, it posts the marks
// to /api/jobs/<id>/confirm instead of making a new job.

import { api, fetchBlob } from "./api.js";
import { Annotator, CORNER_HINT, CORNERS } from "./annotator.js";
import { dimensions, referenceImage, schematic } from "./blankview.js";
import { clear, h, toast } from "./dom.js";
import { confirmJob } from "./actions.js";
import { apply, invert, warpBlade } from "./homography.js";
import { navigate } from "./app.js";
import { atLeast } from "./auth.js";

const CURVES_OF = { track: ["lower", "upper"], edge: ["upper"], double_edge: ["lower", "upper"] };
const MARGIN_MM = 1.0;

export async function render(main, _params, query) {
  let blanks = [];
  let blank = null;
  let file = null;

  const fileInput = h("input", { type: "file", id: "photo-input", accept: "image/jpeg,image/png,image/webp,image/tiff", class: "sr-only" });
  const drop = h("label", { for: "photo-input", class: "dropzone", id: "dropzone" },
    h("strong", {}, "Choose a photo of the key"), h("span", {}, " or drop it here — JPEG or PNG, up to 12 MP and more"));
  const stage = h("div", { class: "annot-stage", id: "annot-stage" });
  const status = h("p", { class: "annot-status", id: "annot-status", "aria-live": "polite" });
  const modeButtons = h("div", { class: "segmented", role: "radiogroup", "aria-label": "What a click places" });
  const toolbar = h("div", { class: "toolbar" }, modeButtons,
    h("div", { class: "toolbar-right" },
      h("button", { type: "button", class: "btn btn-small", id: "undo", title: "Undo (Ctrl+Z)", onclick: () => ann.undo() }, "Undo"),
      h("button", { type: "button", class: "btn btn-small", id: "redo", title: "Redo (Ctrl+Shift+Z)", onclick: () => ann.redo() }, "Redo"),
      h("button", { type: "button", class: "btn btn-small", title: "Fit the photo (F)", onclick: () => ann.fit() }, "Fit"),
      h("button", { type: "button", class: "btn btn-small", id: "clear-mode", title: "Remove the points of the current mode", onclick: () => clearMode() }, "Clear")));
  const help = h("details", { class: "shortcuts" }, h("summary", {}, "Mouse and keyboard"),
    h("ul", {},
      h("li", {}, h("kbd", {}, "click"), " place the next corner (O, P, R, Q) or add a curve point"),
      h("li", {}, h("kbd", {}, "drag"), " move a point · ", h("kbd", {}, "right-click"), " or ", h("kbd", {}, "Del"), " delete it"),
      h("li", {}, h("kbd", {}, "wheel"), " zoom · ", h("kbd", {}, "Space"), "+drag or middle button: pan · ", h("kbd", {}, "F"), " fit"),
      h("li", {}, h("kbd", {}, "1"), h("kbd", {}, "2"), h("kbd", {}, "3"), " corners / upper / lower curve · ", h("kbd", {}, "Ctrl+Z"), " undo · ", h("kbd", {}, "Ctrl+Shift+Z"), " redo"),
      h("li", {}, h("kbd", {}, "←↑→↓"), " nudge the selected point (Shift: ×10)")));

  const blankSelect = h("select", { id: "blank-select", name: "blank", required: true });
  const blankInfo = h("div", { class: "blank-info", id: "blank-info" });
  const rect = h("canvas", { class: "rectified", id: "rectified", role: "img", "aria-label": "The blade rectified from your corners, with the curves in millimetres" });
  const rectNote = h("p", { class: "muted", id: "rect-note" }, "Click the four corners to see the rectified blade.");
  const checklist = h("ul", { class: "checklist", id: "checklist" });
  const submitErr = h("p", { class: "form-error", role: "alert", id: "submit-error" });
  const submit = h("button", { type: "submit", class: "btn btn-primary btn-block", id: "submit-job", disabled: true }, "Submit job");
  const correcting = query.get("correct") === "1" ? query.get("from") : null; // a job in review
  const autoMarks = h("input", { type: "checkbox", id: "auto-marks" });
  const refineClicks = h("input", { type: "checkbox", id: "refine-clicks", checked: true });
  // Operators may vouch for a job at submission: it then goes on to slicing without waiting in review.
  const confirmedMarks = atLeast("operator") ? h("input", { type: "checkbox", id: "confirmed-marks" }) : null;
  const autoOptions = h("div", { class: "auto-options" },
    h("label", { class: "check" }, autoMarks, " Let Keyprint find what I leave unmarked: the curves, or the corners and the curves, where the blank allows it"),
    h("label", { class: "check" }, refineClicks, " Snap my clicks to the photo's edges (off: use them as clicked)"),
    confirmedMarks ? h("label", { class: "check" }, confirmedMarks, " Print without review: I vouch for the marks, however unsure Keyprint is (operators)") : null);
  autoMarks.addEventListener("change", () => update());

  const form = h("form", { class: "newjob", "aria-labelledby": "newjob-title" },
    h("div", { class: "page-head" }, h("h1", { id: "newjob-title" }, correcting ? `Correct job ${correcting.slice(0, 8)}` : "New job")),
    h("div", { class: "newjob-grid" },
      h("section", { class: "card annot-card", "aria-labelledby": "step-photo" },
        h("h2", { id: "step-photo", class: "step" }, h("span", { class: "step-n" }, "1"), "Photo and marks"),
        fileInput, drop, toolbar, stage, status, help),
      h("div", { class: "side" },
        h("section", { class: "card", "aria-labelledby": "step-blank" },
          h("h2", { id: "step-blank", class: "step" }, h("span", { class: "step-n" }, "2"), "Blank"),
          h("label", { for: "blank-select", class: "sr-only" }, "Blank"), blankSelect, blankInfo),
        h("section", { class: "card", "aria-labelledby": "step-check" },
          h("h2", { id: "step-check", class: "step" }, h("span", { class: "step-n" }, "3"), "Rectified blade"),
          h("div", { class: "rect-wrap" }, rect), rectNote, checklist, correcting ? null : autoOptions, submitErr, submit))));
  if (correcting) submit.textContent = "Submit correction";
  main.append(form);

  const ann = new Annotator(stage, { onChange: () => update() });
  window.keyprintAnnotator = ann; // for scripts and the browser tests: ann.toPage(x, y)

  function clearMode() {
    ann.snapshot();
    if (ann.mode === "corners") ann.corners = {};
    else ann.curves[ann.mode] = [];
    ann.changed();
  }

  function renderModes() {
    clear(modeButtons);
    const modes = [["corners", "Corners", "1"], ...ann.curveNames.map((c) => [c, c === "upper" ? "Upper curve" : "Lower curve", c === "upper" ? "2" : "3"])];
    for (const [m, label, key] of modes) {
      const count = m === "corners" ? CORNERS.filter((n) => ann.corners[n]).length + "/4" : String(ann.curves[m].length);
      modeButtons.append(h("button", {
        type: "button", role: "radio", "aria-checked": String(ann.mode === m), class: `seg seg-${m}`, dataset: { mode: m },
        title: `${label} (${key})`, onclick: () => { ann.setMode(m); ann.canvas.focus(); },
      }, label, h("span", { class: "seg-count" }, count)));
    }
  }

  function statusText() {
    if (!ann.W) return "Choose a photo to start.";
    if (!blank) return "Pick the blank on the right.";
    const n = ann.nextCorner();
    if (ann.mode === "corners") return n ? `Click corner ${CORNER_HINT[n]}.` : "All four corners placed — drag to adjust, or press 2 to trace the curve.";
    const c = ann.mode === "upper" ? "upper" : "lower";
    return `Click points along the ${c} curve, shoulder to tip (${ann.curves[c].length} so far). Points are kept in order along the blade.`;
  }

  let rectRaf = 0;
  function update() {
    renderModes();
    status.textContent = statusText();
    document.getElementById("undo").disabled = !ann.undoStack.length;
    document.getElementById("redo").disabled = !ann.redoStack.length;
    if (!rectRaf) rectRaf = requestAnimationFrame(() => { rectRaf = 0; drawRectified(); });
    renderChecklist();
  }

  function drawRectified() {
    const ctx = rect.getContext("2d");
    const Hm = ann.homography();
    if (!blank || !Hm || !ann.workData) {
      rect.width = 560; rect.height = 160;
      ctx.fillStyle = "#0d1117"; ctx.fillRect(0, 0, rect.width, rect.height);
      rectNote.hidden = false;
      return;
    }
    rectNote.hidden = true;
    const L = blank.length, W = blank.width;
    const cssW = Math.max(200, Math.min(rect.parentElement.clientWidth, 640));
    const sc = cssW / (L + 2 * MARGIN_MM); // canvas px per mm
    const outW = Math.round((L + 2 * MARGIN_MM) * sc), outH = Math.round((W + 2 * MARGIN_MM) * sc);
    const dpr = window.devicePixelRatio || 1;
    const s = sc * Math.min(dpr, 2);
    const pw = Math.round(outW * Math.min(dpr, 2)), ph = Math.round(outH * Math.min(dpr, 2));
    rect.width = pw; rect.height = ph;
    rect.style.width = `${outW}px`; rect.style.height = `${outH}px`;
    const img = new ImageData(pw, ph);
    warpBlade(ann.workData, ann.k, Hm, -MARGIN_MM, W + MARGIN_MM, s, pw, ph, img.data);
    ctx.putImageData(img, 0, 0);
    const X = (x) => (x + MARGIN_MM) * s, Y = (y) => (W + MARGIN_MM - y) * s;
    ctx.strokeStyle = "rgba(250,204,21,0.8)"; ctx.setLineDash([5, 4]); ctx.lineWidth = 1;
    ctx.strokeRect(X(0), Y(W), L * s, W * s); ctx.setLineDash([]);
    // mm ticks along the lower edge
    ctx.fillStyle = "rgba(250,204,21,0.9)"; ctx.font = `${10 * Math.min(dpr, 2)}px system-ui`;
    for (let x = 0; x <= L + 1e-9; x += 1) {
      const big = x % 5 === 0;
      ctx.fillRect(X(x), Y(0), 1, big ? 6 : 3);
      if (big && x > 0) ctx.fillText(`${x}`, X(x) + 2, Y(0) + 12 * Math.min(dpr, 2));
    }
    const Hi = invert(Hm);
    const colours = { upper: "#22d3ee", lower: "#e879f9" };
    for (const c of ann.curveNames) {
      const pts = ann.curves[c].map((p) => apply(Hi, ...p));
      if (!pts.length) continue;
      ctx.strokeStyle = colours[c]; ctx.fillStyle = colours[c]; ctx.lineWidth = 2;
      ctx.beginPath();
      pts.forEach(([x, y], i) => (i ? ctx.lineTo(X(x), Y(y)) : ctx.moveTo(X(x), Y(y))));
      ctx.stroke();
      for (const [x, y] of pts) { ctx.beginPath(); ctx.arc(X(x), Y(y), 3, 0, Math.PI * 2); ctx.fill(); }
    }
  }

  function problems() {
    const out = [];
    const Hm = ann.homography();
    if (!file) out.push("a photo");
    if (!blank) out.push("the blank");
    const nc = CORNERS.filter((n) => ann.corners[n]).length;
    const clicked = ann.curveNames.some((c) => ann.curves[c].length);
    const auto = autoMarks.checked && !correcting;
    if (auto && nc === 0 && clicked) out.push("the four corners the curve points are measured in (or no curve points)");
    else if (nc < 4 && !(auto && nc === 0)) out.push(`${4 - nc} more corner${nc === 3 ? "" : "s"}`);
    else if (nc === 4 && blank && !Hm) out.push("corners that form a convex quadrilateral in the order O, P, R, Q");
    if (!(auto && !clicked)) for (const c of ann.curveNames) if (ann.curves[c].length < 2) out.push(`at least 2 points on the ${c} curve`);
    return out;
  }

  function renderChecklist() {
    const Hm = ann.homography();
    const Hi = Hm && invert(Hm);
    const item = (ok, text) => h("li", { class: ok ? "ok" : "todo" }, h("span", { class: "tick", "aria-hidden": "true" }, ok ? "✓" : "•"), text);
    const nc = CORNERS.filter((n) => ann.corners[n]).length;
    const auto = autoMarks.checked && !correcting;
    const clicked = ann.curveNames.some((c) => ann.curves[c].length);
    const rows = [item(!!file, file ? `Photo ${ann.W}×${ann.H} px` : "Photo"), item(!!blank, blank ? `Blank ${blank.name}` : "Blank"),
      auto && nc === 0 && !clicked ? item(true, "Corners and curves: Keyprint will find them") : item(nc === 4 && !!Hm, `Corners ${nc}/4`)];
    if (auto && nc === 4 && !clicked) rows.push(item(true, "Curves: Keyprint will find them"));
    if (Hm && blank) {
      const w = Math.hypot(ann.corners.P[0] - ann.corners.O[0], ann.corners.P[1] - ann.corners.O[1]);
      const ppm = w / blank.length;
      rows.push(h("li", { class: ppm < 12 ? "warn" : "info" }, h("span", { class: "tick", "aria-hidden": "true" }, ppm < 12 ? "!" : "≈"),
        `${ppm.toFixed(1)} px/mm along the lower edge${ppm < 12 ? " — low: a closer photo traces the cut more precisely" : ""}`));
    }
    for (const c of ann.curveNames) {
      const pts = ann.curves[c];
      if (auto && !clicked) break; // left to Keyprint
      let extra = "";
      if (Hi && pts.length) {
        const xs = pts.map((p) => apply(Hi, ...p)[0]);
        const mm = (v) => (Math.abs(v) < 0.05 ? 0 : v).toFixed(1);
        extra = `, ${mm(Math.min(...xs))}–${mm(Math.max(...xs))} mm`;
      }
      rows.push(item(pts.length >= 2, `${c === "upper" ? "Upper" : "Lower"} curve: ${pts.length} point${pts.length === 1 ? "" : "s"}${extra}`));
      if (Hi && pts.length) {
        // points off the blade usually mean corners clicked in the wrong order or a slipped click
        const off = pts.map((p) => apply(Hi, ...p)).filter(([x, y]) => x < -0.5 || x > blank.length + 0.5 || y < -0.3 || y > blank.width + 0.3).length;
        if (off) rows.push(h("li", { class: "warn" }, h("span", { class: "tick", "aria-hidden": "true" }, "!"), `${off} ${c} point${off === 1 ? " lies" : "s lie"} outside the blade — check the corners' order (O, P, R, Q)`));
      }
    }
    clear(checklist).append(...rows);
    submit.disabled = problems().length > 0;
  }

  function chooseBlank(name) {
    blank = blanks.find((b) => b.name === name) || null;
    submitErr.textContent = ""; // a refusal was about the previous choice
    clear(blankInfo);
    if (blank) {
      blankInfo.append(h("div", { class: "ref-pair ref-pair-compact" }, referenceImage(blank), schematic(blank)),
        h("details", { class: "dims-details", open: true }, h("summary", {}, "Dimensions"), dimensions(blank)));
      ann.setBlade(blank.length, blank.width, CURVES_OF[blank.cut] || ["lower", "upper"]);
    } else {
      ann.setBlade(null, null);
    }
    update();
  }

  async function usePhoto(blob, name = "photo.jpg") {
    file = blob instanceof File ? blob : new File([blob], name, { type: blob.type || "image/jpeg" });
    drop.classList.add("dropzone-small");
    drop.querySelector("strong").textContent = `${file.name} — choose another`;
    try {
      const orientation = await ann.load(file);
      if (orientation && orientation !== 1) toast("This photo's EXIF says to rotate it; Keyprint marks and reads the pixels as stored, so it may look sideways here. That is expected.", "info");
    } catch (e) {
      file = null;
      toast(`That file is not an image the browser can read: ${e.message}`, "error");
    }
    update();
    ann.canvas.focus({ preventScroll: true });
  }

  fileInput.addEventListener("change", () => { if (fileInput.files[0]) usePhoto(fileInput.files[0]); });
  for (const el of [drop, stage]) {
    el.addEventListener("dragover", (ev) => { ev.preventDefault(); drop.classList.add("dropzone-over"); });
    el.addEventListener("dragleave", () => drop.classList.remove("dropzone-over"));
    el.addEventListener("drop", (ev) => {
      ev.preventDefault();
      drop.classList.remove("dropzone-over");
      const f = ev.dataTransfer.files[0];
      if (f) usePhoto(f);
    });
  }
  blankSelect.addEventListener("change", () => chooseBlank(blankSelect.value));

  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    submitErr.textContent = "";
    const missing = problems();
    if (missing.length) { submitErr.textContent = `Still needed: ${missing.join(", ")}.`; return; }
    submit.disabled = true;
    submit.textContent = "Submitting…";
    if (correcting) {
      try {
        await confirmJob({ id: correcting }, ann.annotations(blank.name));
        navigate(`/jobs/${correcting}`);
      } catch (e) {
        submitErr.textContent = `The server refused the correction: ${e.message}`;
        submit.disabled = false;
        submit.textContent = "Submit correction";
      }
      return;
    }
    const fd = new FormData();
    fd.append("photo", file, file.name);
    fd.append("annotations", JSON.stringify(ann.annotations(blank.name)));
    if (!refineClicks.checked) fd.append("refine", "false");
    if (confirmedMarks && confirmedMarks.checked) fd.append("confirmed", "true");
    try {
      const job = await api("/api/jobs", { method: "POST", form: fd });
      toast(`Job ${job.id.slice(0, 8)} submitted`, "ok");
      navigate(`/jobs/${job.id}`);
    } catch (e) {
      submitErr.textContent = `The server refused the job: ${e.message}`;
      submit.disabled = false;
      submit.textContent = "Submit job";
    }
  });

  // Blanks, then (optionally) a job to start from: ?from=<job id> pre-fills its photo and its
  // annotations (the automatic suggestions of a low-confidence job, for a person to confirm).
  try {
    const list = await api("/api/blanks");
    blanks = Array.isArray(list) ? list : list.items || [];
  } catch (e) {
    submitErr.textContent = `Could not load the blanks: ${e.message}`;
  }
  blankSelect.append(h("option", { value: "" }, "Choose a blank…"),
    ...blanks.map((b) => h("option", { value: b.name }, `${b.name} — ${b.cut.replace("_", " ")}, ${b.length} × ${b.width} mm`)));
  const from = query.get("from");
  const wanted = query.get("blank");
  if (wanted && blanks.some((b) => b.name === wanted)) { blankSelect.value = wanted; chooseBlank(wanted); }
  update();
  if (from) {
    try {
      // The job's marks, or the automatic suggestions waiting for a person's confirmation, when
      // the API carries them on the job (issue 7); otherwise only the photo is reused.
      const [photo, src] = await Promise.all([
        fetchBlob(`/api/jobs/${encodeURIComponent(from)}/artifacts/photo`),
        api(`/api/jobs/${encodeURIComponent(from)}`),
      ]);
      const suggestion = src.suggested_annotations || src.annotations || null;
      if (!suggestion && src.blank && blanks.some((b) => b.name === src.blank)) { blankSelect.value = src.blank; chooseBlank(src.blank); }
      await usePhoto(photo, `job-${from.slice(0, 8)}.jpg`);
      if (suggestion) {
        if (suggestion.blank && blanks.some((b) => b.name === suggestion.blank)) { blankSelect.value = suggestion.blank; chooseBlank(suggestion.blank); }
        ann.prefill(suggestion);
        toast(correcting ? "Pre-filled with Keyprint's suggestion — fix what is wrong, then submit the correction"
          : "Pre-filled with the job's marks — check each one before submitting", "info");
      }
    } catch (e) {
      toast(`Could not start from job ${from.slice(0, 8)}: ${e.message}`, "error");
    }
  }
  return () => { ann.destroy(); if (window.keyprintAnnotator === ann) delete window.keyprintAnnotator; };
}
