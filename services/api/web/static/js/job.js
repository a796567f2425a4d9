// The job view: status and actions, stage timeline, the photo with its marks, the rectified
// blade beside the blank's reference image, the 3D key, the G-code layer by layer, figures,
// audit trail and downloads. Updates live from the job's events. A job in review shows why it
// waits (confidence per corner and curve, the predicted deviation, what was found without
// clicks), draws the suggested marks over the photo, and offers Confirm and Correct.

import { api, download, fetchArrayBuffer, fetchText, imageUrl } from "./api.js";
import { canOnJob, canSubmit } from "./auth.js";
import { approveJob, cancelJob, confirmJob, retryJob } from "./actions.js";
import { referenceImage } from "./blankview.js";
import { clear, h } from "./dom.js";
import { duration, num, shortId, stateLabel, TERMINAL, when } from "./format.js";
import { drawLayer, parseGcode } from "./gcode.js";
import { jobs, loadJob, on } from "./store.js";

const FLOW = ["submitted", "reconstructing", "slicing", "ready", "queued", "printing", "completed"];
const CORNER_NAMES = ["O", "P", "R", "Q"];
const MARK_COLOURS = { corners: "#facc15", upper: "#22d3ee", lower: "#e879f9" };
const ARTIFACT_INFO = {
  photo: "the uploaded photo",
  "key.stl": "3D model (STL, mm)",
  "key.gcode": "G-code for the printer",
  "rectified.png": "rectified blade",
  "overlay.png": "photo with the marks",
  "curves.json": "cut curves (mm)",
  "points.ply": "point cloud",
  "report.json": "reconstruction report",
  "suggested.json": "the annotations Keyprint used (refined or found in the photo)",
};

const pct = (v) => (v === null || v === undefined ? "—" : `${Math.round(v * 100)} %`);

/** The suggested corners and curves drawn over the photo, cropped to them (with a margin). */
function drawSuggestion(canvas, image, ann) {
  const pts = [...CORNER_NAMES.map((n) => ann.corners?.[n]).filter(Boolean),
    ...Object.values(ann.curves || {}).flat()];
  const W = image.naturalWidth, H = image.naturalHeight;
  let [x0, y0, x1, y1] = [0, 0, W, H];
  if (pts.length >= 2) {
    const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
    const pad = 0.25 * Math.max(Math.max(...xs) - Math.min(...xs), Math.max(...ys) - Math.min(...ys)) + 20;
    x0 = Math.max(0, Math.min(...xs) - pad); x1 = Math.min(W, Math.max(...xs) + pad);
    y0 = Math.max(0, Math.min(...ys) - pad); y1 = Math.min(H, Math.max(...ys) + pad);
  }
  const cssW = Math.max(240, Math.min(canvas.parentElement?.clientWidth || 640, 720));
  const k = cssW / (x1 - x0);
  const dpr = Math.min(window.devicePixelRatio || 1, 2);
  canvas.style.width = `${cssW}px`; canvas.style.height = `${Math.round((y1 - y0) * k)}px`;
  canvas.width = Math.round(cssW * dpr); canvas.height = Math.round((y1 - y0) * k * dpr);
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.drawImage(image, x0, y0, x1 - x0, y1 - y0, 0, 0, cssW, (y1 - y0) * k);
  const P = ([x, y]) => [(x + 0.5 - x0) * k, (y + 0.5 - y0) * k]; // pixel centres, as the pipeline
  for (const [name, line] of Object.entries(ann.curves || {})) {
    if (!line?.length) continue;
    ctx.strokeStyle = MARK_COLOURS[name] || "#fff"; ctx.lineWidth = 2;
    ctx.beginPath();
    line.forEach((p, i) => (i ? ctx.lineTo(...P(p)) : ctx.moveTo(...P(p))));
    ctx.stroke();
  }
  const c = CORNER_NAMES.map((n) => ann.corners?.[n]);
  if (c.every(Boolean)) {
    ctx.strokeStyle = "rgba(250,204,21,0.7)"; ctx.setLineDash([6, 4]); ctx.lineWidth = 1.5;
    ctx.beginPath();
    c.forEach((p, i) => (i ? ctx.lineTo(...P(p)) : ctx.moveTo(...P(p))));
    ctx.closePath(); ctx.stroke(); ctx.setLineDash([]);
  }
  ctx.font = "bold 13px system-ui"; ctx.lineWidth = 3;
  CORNER_NAMES.forEach((n, i) => {
    if (!c[i]) return;
    const [x, y] = P(c[i]);
    ctx.fillStyle = MARK_COLOURS.corners;
    ctx.beginPath(); ctx.arc(x, y, 4, 0, Math.PI * 2); ctx.fill();
    ctx.strokeStyle = "#0d1117"; ctx.strokeText(n, x + 6, y - 6); ctx.fillText(n, x + 6, y - 6);
  });
  canvas.dataset.drawn = "true";
}

function figure(label, value, id) {
  return h("div", { class: "figure" }, h("dt", {}, label), h("dd", { "data-figure": id }, value));
}

export async function render(main, [id]) {
  let job;
  try {
    job = await loadJob(id);
  } catch (e) {
    main.append(h("section", { class: "empty" }, h("h1", {}, "Job not found"), h("p", {}, e.message), h("a", { href: "/" }, "Back to the farm")));
    return;
  }
  const head = h("div", { class: "page-head job-head" });
  const timeline = h("ol", { class: "timeline", "aria-label": "Job stages" });
  const errorBox = h("div", { role: "alert", class: "job-error" });
  const progressBox = h("div", { class: "job-progress" });
  const reviewBox = h("section", { class: "card review-card", id: "review-card", "aria-labelledby": "h-review", hidden: true });
  const figures = h("dl", { class: "figures", id: "figures" });
  const photoBox = h("div", { class: "media-box", id: "photo-box" });
  const rectBox = h("div", { class: "media-box", id: "rectified-box" });
  const refBox = h("div", { class: "media-box", id: "reference-box" });
  const stlBox = h("div", { class: "viewer-box", id: "stl-view" }, h("p", { class: "muted placeholder" }, "The 3D model appears when reconstruction finishes."));
  const gcodeCanvas = h("canvas", { class: "gcode-canvas", id: "gcode-canvas", role: "img", "aria-label": "G-code layer view: wheel to zoom, drag to pan, double-click to fit" });
  const layerSlider = h("input", { type: "range", id: "layer-slider", min: "0", max: "0", value: "0", "aria-label": "Layer", disabled: true });
  const layerLabel = h("output", { for: "layer-slider", id: "layer-label" }, "—");
  const travel = h("input", { type: "checkbox", id: "show-travel", checked: true });
  const gcodeBox = h("div", { class: "gcode-box", id: "gcode-view" }, gcodeCanvas,
    h("div", { class: "layer-controls" }, h("label", { for: "layer-slider" }, "Layer"), layerSlider, layerLabel,
      h("label", { class: "check" }, travel, " travel moves")));
  const gview = { a: 1, bx: 0, by: 0 }; // the G-code view's zoom and pan
  const downloads = h("ul", { class: "downloads", id: "downloads" });
  const audit = h("tbody", {});

  main.append(
    head, timeline, errorBox, progressBox, reviewBox,
    h("div", { class: "job-grid" },
      h("section", { class: "card", "aria-labelledby": "h-photo" }, h("h2", { id: "h-photo" }, "Photo and marks"), photoBox),
      h("section", { class: "card", "aria-labelledby": "h-3d" }, h("h2", { id: "h-3d" }, "3D model"), stlBox),
      h("section", { class: "card wide", "aria-labelledby": "h-rect" }, h("h2", { id: "h-rect" }, "Rectified blade and reference"),
        h("div", { class: "pair" }, h("figure", {}, rectBox, h("figcaption", {}, "Rectified from the photo by the corners' homography")), h("figure", {}, refBox, h("figcaption", {}, `Blank ${job.blank}`)))),
      h("section", { class: "card", "aria-labelledby": "h-gcode" }, h("h2", { id: "h-gcode" }, "G-code"), gcodeBox),
      h("div", { class: "stack" },
        h("section", { class: "card", "aria-labelledby": "h-fig" }, h("h2", { id: "h-fig" }, "Figures"), figures),
        h("section", { class: "card", "aria-labelledby": "h-dl" }, h("h2", { id: "h-dl" }, "Downloads"), downloads)),
      h("section", { class: "card wide", "aria-labelledby": "h-audit" }, h("h2", { id: "h-audit" }, "Audit trail"),
        h("table", { class: "audit", "aria-labelledby": "h-audit" },
          h("thead", {}, h("tr", {}, ["When", "Who", "Action", "Detail"].map((c) => h("th", { scope: "col" }, c)))), audit))),
  );

  const shown = new Set();
  let parsed = null;
  let viewer = null;
  let report = null;
  let suggestion = job.suggested_annotations || null; // only the single-job answer carries it
  let suggestionPhoto = null;

  function renderHead() {
    const actions = h("div", { class: "head-actions" });
    if (job.status === "ready" && canOnJob("approve", job)) actions.append(h("button", { type: "button", class: "btn btn-primary", onclick: () => approveJob(job) }, "Approve…"));
    if (!TERMINAL.has(job.status) && canOnJob("cancel", job)) actions.append(h("button", { type: "button", class: "btn", onclick: () => cancelJob(job) }, "Cancel job"));
    if (["failed", "cancelled", "interrupted"].includes(job.status) && canOnJob("retry", job)) actions.append(h("button", { type: "button", class: "btn", onclick: () => retryJob(job) }, "Retry"));
    if (canSubmit() && (job.status === "failed" || (job.metrics?.confidence ?? 1) < 0.5)) actions.append(h("a", { class: "btn", href: `/new?from=${job.id}` }, "Mark again…"));
    clear(head).append(
      h("div", {},
        h("h1", {}, "Job ", h("span", { class: "mono" }, shortId(job.id)), " ", h("span", { class: `badge job-${job.status}`, id: "job-status" }, stateLabel(job.status))),
        h("p", { class: "muted" }, `${job.blank} · by ${job.owner} · created ${when(job.created_at)}${job.printer ? ` · printer ${job.printer}` : ""}${job.attempts > 1 ? ` · attempt ${job.attempts}` : ""}`)),
      actions);
  }

  function renderTimeline() {
    clear(timeline);
    const reached = new Set(Object.keys(job.stages || {}));
    const stages = [...FLOW];
    if (job.status === "review" || reached.has("review")) stages.splice(stages.indexOf("slicing"), 0, "review");
    if (TERMINAL.has(job.status) && job.status !== "completed") stages[stages.length - 1] = job.status;
    if (job.status === "paused" || reached.has("paused")) stages.splice(stages.indexOf("printing") + 1, 0, "paused");
    for (const s of stages) {
      const st = job.stages?.[s];
      const cls = s === job.status ? "current" : st ? "done" : "";
      const dur = st && st.started_at && st.finished_at ? duration((new Date(st.finished_at) - new Date(st.started_at)) / 1000) : "";
      timeline.append(h("li", { class: `stage ${cls} stage-${s}`, "aria-current": s === job.status ? "step" : null },
        h("span", { class: "stage-name" }, stateLabel(s)), h("span", { class: "stage-time" }, st ? `${when(st.started_at)}${dur ? ` · ${dur}` : ""}` : "")));
    }
    errorBox.hidden = !job.error;
    clear(errorBox);
    if (job.error) errorBox.append(h("strong", {}, stateLabel(job.status), ": "), job.error);
  }

  function renderProgress() {
    const p = job.progress;
    clear(progressBox);
    if (!p || !["printing", "paused"].includes(job.status)) { progressBox.hidden = true; return; }
    progressBox.hidden = false;
    progressBox.append(
      h("div", { class: "progress", role: "progressbar", "aria-valuemin": "0", "aria-valuemax": "100", "aria-valuenow": p.percent.toFixed(1), "aria-label": "Print progress" },
        h("div", { class: "progress-fill", style: `width:${p.percent}%` })),
      h("p", {}, `${p.percent.toFixed(1)} % · layer ${p.layer ?? "—"}${p.layers ? ` / ${p.layers}` : ""} · elapsed ${duration(p.elapsed_s)} · left ${duration(p.eta_s)}${p.resends ? ` · ${p.resends} resends` : ""}`));
  }

  function renderFigures() {
    const m = job.metrics || {};
    const r = report || {};
    clear(figures).append(...[
      figure("Scale", m.px_per_mm ? num(m.px_per_mm, 1, "px/mm") : "—", "px_per_mm"),
      figure("Volume", m.volume_mm3 ? num(m.volume_mm3, 1, "mm³") : "—", "volume"),
      figure("Print time (estimate)", m.print_time_s ? duration(m.print_time_s) : "—", "print_time"),
      figure("Filament", m.filament_mm ? `${num(m.filament_mm / 1000, 2, "m")}${m.filament_g ? ` · ${num(m.filament_g, 2, "g")}` : ""}` : "—", "filament"),
      figure("Layers", m.layers ?? "—", "layers"),
      figure("Actual print time", m.actual_print_s ? duration(m.actual_print_s) : "—", "actual_print"),
      m.confidence !== null && m.confidence !== undefined ? figure("Lowest confidence", `${(m.confidence * 100).toFixed(0)} %`, "confidence") : null,
      job.review?.code ? figure("Decoded bitting", job.review.code, "bitting")
        : r.bitting?.code ? figure("Decoded bitting", String(r.bitting.code), "bitting") : null,
      job.review?.predicted_max_deviation_mm ? figure("Predicted max deviation", num(job.review.predicted_max_deviation_mm, 3, "mm"), "predicted_dev") : null,
    ].filter(Boolean));
  }

  function renderDownloads() {
    const names = ["photo", ...(job.artifacts || [])];
    clear(downloads).append(...names.map((n) => h("li", {},
      h("button", { type: "button", class: "link-button", "data-artifact": n, onclick: () => download(`/api/jobs/${job.id}/artifacts/${n}`, n === "photo" ? `job-${shortId(job.id)}-photo.jpg` : `job-${shortId(job.id)}-${n}`) }, n),
      h("span", { class: "muted" }, ` ${ARTIFACT_INFO[n] || ""}`))));
  }

  async function renderAudit() {
    try {
      const rows = await api(`/api/jobs/${job.id}/audit`);
      clear(audit).append(...rows.map((r) => h("tr", {},
        h("td", { class: "num" }, when(r.at)), h("td", {}, r.actor || "—"), h("td", {}, r.action),
        h("td", { class: "muted" }, typeof r.detail === "string" ? r.detail : r.detail ? JSON.stringify(r.detail) : ""))));
    } catch (e) {
      clear(audit).append(h("tr", {}, h("td", { colspan: "4" }, `Could not load the audit trail: ${e.message}`)));
    }
  }

  function img(path, alt, box, cls = "media") {
    const el = h("img", { class: cls, alt, decoding: "async" });
    imageUrl(path).then((u) => { el.src = u; }).catch(() => el.replaceWith(h("p", { class: "muted" }, `${alt}: not available`)));
    clear(box).append(el);
  }

  async function renderMedia() {
    const a = new Set(job.artifacts || []);
    if (!shown.has("photo")) {
      shown.add("photo");
      if (!a.has("overlay.png")) img(`/api/jobs/${job.id}/artifacts/photo`, "The uploaded photo", photoBox);
    }
    if (a.has("overlay.png") && !shown.has("overlay")) {
      shown.add("overlay");
      img(`/api/jobs/${job.id}/artifacts/overlay.png`, "The photo with the clicked corners and curves drawn", photoBox);
    }
    if (!shown.has("reference")) {
      shown.add("reference");
      api(`/api/blanks/${encodeURIComponent(job.blank)}`).then((b) => clear(refBox).append(referenceImage(b, "media"))).catch(() => clear(refBox).append(h("p", { class: "muted" }, "Blank not found")));
    }
    if (a.has("rectified.png") && !shown.has("rectified")) {
      shown.add("rectified");
      img(`/api/jobs/${job.id}/artifacts/rectified.png`, "The blade rectified by the homography", rectBox);
    } else if (!a.has("rectified.png") && !shown.has("rectified")) {
      clear(rectBox).append(h("p", { class: "muted placeholder" }, "Appears after reconstruction."));
    }
    if (a.has("report.json") && !shown.has("report")) {
      shown.add("report");
      fetchText(`/api/jobs/${job.id}/artifacts/report.json`).then((t) => { report = JSON.parse(t); renderFigures(); }).catch(() => {});
    }
    if (a.has("key.stl") && !shown.has("stl")) {
      shown.add("stl");
      try {
        const buf = await fetchArrayBuffer(`/api/jobs/${job.id}/artifacts/key.stl`);
        const { stlViewer } = await import("./stlview.js");
        clear(stlBox);
        viewer = stlViewer(stlBox, buf);
        stlBox.dataset.triangles = String(viewer.triangles);
        stlBox.append(h("p", { class: "viewer-note muted" }, `${viewer.triangles.toLocaleString()} triangles · ${viewer.size.x.toFixed(1)} × ${viewer.size.y.toFixed(1)} × ${viewer.size.z.toFixed(1)} mm · drag to rotate, wheel to zoom`));
        stlBox.dataset.ready = "true";
      } catch (e) {
        clear(stlBox).append(h("p", { class: "form-error" }, `Could not show the model: ${e.message}`));
      }
    }
    if (a.has("key.gcode") && !shown.has("gcode")) {
      shown.add("gcode");
      try {
        parsed = parseGcode(await fetchText(`/api/jobs/${job.id}/artifacts/key.gcode`));
        layerSlider.max = String(Math.max(0, parsed.layers.length - 1));
        layerSlider.value = layerSlider.max;
        layerSlider.disabled = parsed.layers.length === 0;
        drawGcode();
        gcodeBox.dataset.ready = "true";
        gcodeBox.dataset.layers = String(parsed.layers.length);
      } catch (e) {
        gcodeBox.prepend(h("p", { class: "form-error" }, `Could not read the G-code: ${e.message}`));
      }
    } else if (!a.has("key.gcode") && !parsed) {
      drawGcode();
    }
  }

  function drawGcode() {
    const dpr = window.devicePixelRatio || 1;
    const w = gcodeCanvas.clientWidth || 480, hh = gcodeCanvas.clientHeight || 320;
    gcodeCanvas.width = Math.round(w * dpr); gcodeCanvas.height = Math.round(hh * dpr);
    const ctx = gcodeCanvas.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    if (!parsed) {
      ctx.fillStyle = "#11151c"; ctx.fillRect(0, 0, w, hh);
      ctx.fillStyle = "#8b98ab"; ctx.font = "13px system-ui"; ctx.fillText("The G-code appears when slicing finishes.", 16, 28);
      return;
    }
    const i = Number(layerSlider.value);
    drawLayer(ctx, w, hh, parsed, i, { showTravel: travel.checked, view: gview });
    const L = parsed.layers[i];
    layerLabel.textContent = L ? `${i + 1} / ${parsed.layers.length} · z ${L.z.toFixed(2)} mm` : "—";
  }
  // While the job prints, the layer view follows the printer until the person moves the slider.
  let followPrint = true;
  layerSlider.addEventListener("input", () => { followPrint = false; drawGcode(); });
  function followLayer() {
    const layer = job.progress?.layer;
    if (!followPrint || !parsed || !["printing", "paused"].includes(job.status) || !layer) return;
    const i = Math.max(0, Math.min(parsed.layers.length - 1, layer - 1));
    if (Number(layerSlider.value) !== i) { layerSlider.value = String(i); drawGcode(); }
  }
  travel.addEventListener("change", drawGcode);
  // wheel zooms at the cursor, drag pans, double-click fits again
  gcodeCanvas.addEventListener("wheel", (ev) => {
    if (!parsed) return;
    ev.preventDefault();
    const r = gcodeCanvas.getBoundingClientRect();
    const mx = ev.clientX - r.left, my = ev.clientY - r.top;
    const f = Math.exp(-ev.deltaY * (ev.deltaMode === 1 ? 0.05 : 0.0015));
    const na = Math.max(0.5, Math.min(gview.a * f, 40));
    const k = na / gview.a;
    gview.bx = mx - k * (mx - gview.bx);
    gview.by = my - k * (my - gview.by);
    gview.a = na;
    drawGcode();
  }, { passive: false });
  let gdrag = null;
  gcodeCanvas.addEventListener("pointerdown", (ev) => { gdrag = { x: ev.clientX, y: ev.clientY, bx: gview.bx, by: gview.by }; gcodeCanvas.setPointerCapture(ev.pointerId); });
  gcodeCanvas.addEventListener("pointermove", (ev) => {
    if (!gdrag) return;
    gview.bx = gdrag.bx + ev.clientX - gdrag.x;
    gview.by = gdrag.by + ev.clientY - gdrag.y;
    drawGcode();
  });
  gcodeCanvas.addEventListener("pointerup", () => { gdrag = null; });
  gcodeCanvas.addEventListener("dblclick", () => { Object.assign(gview, { a: 1, bx: 0, by: 0 }); drawGcode(); });
  const ro = new ResizeObserver(() => drawGcode());
  ro.observe(gcodeCanvas);

  // Why a job waits for a person, what Keyprint suggests, and the two ways on.
  function renderReview() {
    const rv = job.review;
    reviewBox.hidden = !rv;
    if (!rv) return;
    const inReview = job.status === "review";
    const rows = [
      ...CORNER_NAMES.filter((n) => rv.corners?.[n] !== undefined).map((n) => ["corner", n, rv.corners[n]]),
      ...Object.entries(rv.curves || {}).map(([n, v]) => ["curve", n, v]),
    ];
    const lowest = rows.length ? Math.min(...rows.map((r) => r[2])) : null;
    const auto = rv.auto?.length ? `found without clicks: ${rv.auto.join(" and ")}` : "from your clicks";
    const why = [];
    if (rv.confidence !== null && rv.confidence !== undefined) why.push(`lowest confidence ${pct(rv.confidence)}`);
    if (rv.predicted_max_deviation_mm) why.push(`the photo's scale allows about ${num(rv.predicted_max_deviation_mm, 3, "mm")} at worst`);
    const actions = h("div", { class: "review-actions" });
    if (inReview && canOnJob("confirm", job)) {
      actions.append(
        h("button", { type: "button", class: "btn btn-primary", id: "confirm-review", onclick: async (ev) => {
          const button = ev.currentTarget;
          button.disabled = true;
          try { await confirmJob(job); } catch (_) { button.disabled = false; }
        } }, "Confirm"),
        h("a", { class: "btn", id: "correct-review", href: `/new?from=${job.id}&correct=1` }, "Correct…"),
        h("span", { class: "muted" }, " Confirm prints what Keyprint found; Correct opens the marks for you to fix."));
    }
    const canvas = h("canvas", { class: "suggestion", id: "suggestion-canvas", role: "img", "aria-label": "The photo with the suggested corners and curves" });
    clear(reviewBox).append(
      h("h2", { id: "h-review" }, inReview ? "Waiting for you: Keyprint is not sure enough of its marks" : "How sure the photo made the marks"),
      h("p", { id: "review-why" }, `${rv.needs_review ? "Needs a person's look" : "Confident"} — ${why.join("; ") || "no figures"}; ${auto}${rv.code ? `; bitting code ${rv.code}` : ""}${job.confirmed ? "; confirmed by a person" : ""}.`),
      h("div", { class: "review-grid" },
        h("table", { class: "confidence", id: "review-table" },
          h("thead", {}, h("tr", {}, ["Mark", "Confidence"].map((c) => h("th", { scope: "col" }, c)))),
          h("tbody", {}, rows.map(([kind, n, v]) => h("tr", { class: v === lowest ? "lowest" : "", dataset: { mark: `${kind}-${n}` } },
            h("td", {}, kind === "corner" ? `Corner ${n}` : `${n[0].toUpperCase()}${n.slice(1)} curve`),
            h("td", { class: "num" }, h("span", { class: "bar", style: `--v:${Math.max(0, Math.min(1, v))}` }), ` ${pct(v)}`))))),
        suggestion ? h("figure", { class: "suggestion-fig" }, canvas, h("figcaption", {}, "Suggested corners (O, P, R, Q) and curves on the photo")) : null),
      actions);
    if (suggestion) {
      const paint = (im) => drawSuggestion(canvas, im, suggestion);
      if (suggestionPhoto) paint(suggestionPhoto);
      else imageUrl(`/api/jobs/${job.id}/artifacts/photo`).then((u) => {
        const im = new Image();
        im.onload = () => { suggestionPhoto = im; paint(im); };
        im.src = u;
      }).catch(() => {});
    }
  }

  async function refreshSuggestion() {
    try {
      const full = await api(`/api/jobs/${job.id}`);
      suggestion = full.suggested_annotations || null;
    } catch (_) { /* keep what we had */ }
    renderReview();
  }

  function renderAll() {
    renderHead(); renderReview(); renderTimeline(); renderProgress(); renderFigures(); renderDownloads(); renderMedia();
  }
  renderAll();
  renderAudit();

  let lastStatus = job.status;
  const off = on((kind, obj) => {
    if (kind !== "job" || obj.id !== job.id) return;
    job = jobs.get(job.id) || obj;
    renderHead(); renderTimeline(); renderProgress(); renderFigures(); renderMedia(); followLayer();
    if (downloads.children.length !== (job.artifacts || []).length + 1) renderDownloads();
    if (job.status !== lastStatus) {
      lastStatus = job.status;
      renderAudit();
      if (job.status === "review") refreshSuggestion(); else renderReview();
    }
  });
  return () => { off(); ro.disconnect(); viewer?.dispose(); };
}
