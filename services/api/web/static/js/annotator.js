// The photo annotator: the four blade corners and the cut curves, clicked on a canvas.
// Coordinates are kept in full-resolution photo pixels; the canvas shows a downscaled working
// copy (a 12 MP photo stays smooth) and the loupe reads the full-resolution bitmap.
//
// Mouse: click to place (corners in order O, P, R, Q; then curve points), drag a point to move
// it, right-click (or select + Delete) to remove it, wheel to zoom, drag empty space with the
// middle button or Space held to pan. Keys: 1/2/3 or C/U/L modes, Ctrl+Z undo,
// Ctrl+Shift+Z / Ctrl+Y redo, Delete, arrows nudge (Shift ×10), F fit, +/− zoom, Esc deselect.

import { asStored } from "./exif.js";
import { apply, bladeHomography, invert } from "./homography.js";

export const CORNERS = ["O", "P", "R", "Q"];
export const CORNER_HINT = {
  O: "O — shoulder, lower edge",
  P: "P — tip, lower edge",
  R: "R — tip, upper edge",
  Q: "Q — shoulder, upper edge",
};
const COLOURS = { corner: "#facc15", upper: "#22d3ee", lower: "#e879f9", quad: "rgba(250,204,21,0.85)" };
const WORKING_MAX = 2048; // long side of the working copy, px
const HIT = 9; // px on screen

export class Annotator {
  constructor(container, { onChange } = {}) {
    this.container = container;
    this.onChange = onChange || (() => {});
    this.canvas = document.createElement("canvas");
    this.canvas.className = "annot-canvas";
    this.canvas.tabIndex = 0;
    this.canvas.setAttribute("role", "application");
    this.canvas.setAttribute("aria-label", "Photo: click the blade's corners, then points along each curve");
    this.loupe = document.createElement("canvas");
    this.loupe.className = "loupe";
    this.loupe.width = this.loupe.height = 168;
    this.loupe.setAttribute("aria-hidden", "true");
    this.loupe.hidden = true;
    container.append(this.canvas, this.loupe);
    this.full = null; // ImageBitmap, full resolution
    this.work = null; // ImageBitmap, downscaled
    this.workData = null; // ImageData of the working copy (for the rectified warp)
    this.k = 1; // working px per photo px
    this.W = 0; this.H = 0; // photo size, px
    this.view = { scale: 1, ox: 0, oy: 0 };
    this.corners = {};
    this.curves = { upper: [], lower: [] };
    this.curveNames = ["upper", "lower"];
    this.mode = "corners";
    this.selected = null; // {kind: "corner", name} | {kind: "curve", curve, index}
    this.undoStack = [];
    this.redoStack = [];
    this.blade = null; // {L, W} mm
    this.drag = null;
    this.space = false;
    this.pointer = null;
    this.raf = 0;
    this.bind();
    this.resizeObserver = new ResizeObserver(() => this.resize());
    this.resizeObserver.observe(container);
  }

  destroy() {
    this.resizeObserver.disconnect();
    window.removeEventListener("keyup", this._keyup);
    this.full?.close?.();
    this.work?.close?.();
  }

  /** Decode the photo as stored (see exif.js); returns the EXIF orientation it carried, if any. */
  async load(blob) {
    const { bytes, orientation } = asStored(await blob.arrayBuffer());
    const full = await createImageBitmap(new Blob([bytes], { type: blob.type }));
    const s = Math.min(1, WORKING_MAX / Math.max(full.width, full.height));
    const work = s < 1
      ? await createImageBitmap(full, { resizeWidth: Math.round(full.width * s), resizeHeight: Math.round(full.height * s), resizeQuality: "high" })
      : full;
    const oc = new OffscreenCanvas(work.width, work.height);
    const octx = oc.getContext("2d", { willReadFrequently: true });
    octx.drawImage(work, 0, 0);
    this.full?.close?.();
    if (this.work !== this.full) this.work?.close?.();
    this.full = full;
    this.work = work;
    this.workData = octx.getImageData(0, 0, work.width, work.height);
    this.W = full.width;
    this.H = full.height;
    this.k = work.width / full.width;
    this.corners = {};
    this.curves = { upper: [], lower: [] };
    this.undoStack = [];
    this.redoStack = [];
    this.selected = null;
    this.mode = "corners";
    this.fit();
    this.changed();
    return orientation;
  }

  setBlade(L, W, curveNames) {
    this.blade = L && W ? { L, W } : null;
    this.curveNames = curveNames || ["upper", "lower"];
    if (this.mode !== "corners" && !this.curveNames.includes(this.mode)) this.mode = this.curveNames[0];
    this.resortCurves();
    this.changed();
  }

  /** Load annotations (e.g. automatic suggestions) as the starting point; undoable. */
  prefill(ann) {
    this.snapshot();
    if (ann.corners) for (const n of CORNERS) if (ann.corners[n]) this.corners[n] = [...ann.corners[n]];
    if (ann.curves) for (const c of ["upper", "lower"]) if (ann.curves[c]) this.curves[c] = ann.curves[c].map((p) => [...p]);
    this.changed();
  }

  // ---- state ------------------------------------------------------------------------------

  homography() {
    return this.blade ? bladeHomography(this.corners, this.blade.L, this.blade.W) : null;
  }

  nextCorner() {
    return CORNERS.find((n) => !this.corners[n]) || null;
  }

  annotations(blank) {
    const out = { blank };
    if (CORNERS.some((n) => this.corners[n])) {
      out.corners = Object.fromEntries(CORNERS.filter((n) => this.corners[n]).map((n) => [n, this.corners[n].map((v) => +v.toFixed(2))]));
    }
    const curves = {};
    for (const c of this.curveNames) if (this.curves[c].length) curves[c] = this.curves[c].map((p) => p.map((v) => +v.toFixed(2)));
    if (Object.keys(curves).length) out.curves = curves;
    return out;
  }

  snapshot() {
    this.undoStack.push(JSON.stringify({ corners: this.corners, curves: this.curves }));
    if (this.undoStack.length > 500) this.undoStack.shift();
    this.redoStack = [];
  }

  restore(json) {
    const s = JSON.parse(json);
    this.corners = s.corners;
    this.curves = s.curves;
    this.selected = null;
    this.changed();
  }

  undo() {
    if (!this.undoStack.length) return;
    this.redoStack.push(JSON.stringify({ corners: this.corners, curves: this.curves }));
    this.restore(this.undoStack.pop());
  }

  redo() {
    if (!this.redoStack.length) return;
    this.undoStack.push(JSON.stringify({ corners: this.corners, curves: this.curves }));
    this.restore(this.redoStack.pop());
  }

  setMode(mode) {
    if (mode !== "corners" && !this.curveNames.includes(mode)) return;
    this.mode = mode;
    this.selected = null;
    this.changed();
  }

  /** Keep each curve ordered from shoulder to tip (blade x), once the corners allow it. */
  resortCurves() {
    const H = this.homography();
    const Hi = H && invert(H);
    if (!Hi) return;
    for (const c of ["upper", "lower"]) this.curves[c].sort((a, b) => apply(Hi, ...a)[0] - apply(Hi, ...b)[0]);
  }

  addCurvePoint(curve, p) {
    const pts = this.curves[curve];
    const H = this.homography();
    const Hi = H && invert(H);
    let at = pts.length;
    if (Hi) {
      const u = apply(Hi, ...p)[0];
      at = pts.findIndex((q) => apply(Hi, ...q)[0] > u);
      if (at < 0) at = pts.length;
    }
    pts.splice(at, 0, p);
    return at;
  }

  deleteSelected() {
    const s = this.selected;
    if (!s) return;
    this.snapshot();
    if (s.kind === "corner") delete this.corners[s.name];
    else this.curves[s.curve].splice(s.index, 1);
    this.selected = null;
    this.changed();
  }

  changed() {
    this.requestDraw();
    this.onChange(this);
  }

  // ---- view -------------------------------------------------------------------------------

  resize() {
    const r = this.container.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    this.cssW = Math.max(50, r.width);
    this.cssH = Math.max(50, r.height);
    this.canvas.width = Math.round(this.cssW * dpr);
    this.canvas.height = Math.round(this.cssH * dpr);
    this.canvas.style.width = `${this.cssW}px`;
    this.canvas.style.height = `${this.cssH}px`;
    if (!this.fitted && this.W) this.fit();
    this.requestDraw();
  }

  fit() {
    if (!this.W || !this.cssW) return;
    const s = Math.min(this.cssW / this.W, this.cssH / this.H) * 0.96;
    this.view = { scale: s, ox: (this.cssW - this.W * s) / 2, oy: (this.cssH - this.H * s) / 2 };
    this.fitted = true;
    this.requestDraw();
  }

  zoomAt(sx, sy, factor) {
    const v = this.view;
    const fitS = Math.min(this.cssW / this.W, this.cssH / this.H) * 0.96;
    const ns = Math.max(fitS * 0.5, Math.min(v.scale * factor, 16));
    const f = ns / v.scale;
    v.ox = sx - (sx - v.ox) * f;
    v.oy = sy - (sy - v.oy) * f;
    v.scale = ns;
    this.requestDraw();
  }

  // Photo coordinates follow the pipeline (OpenCV): the centre of the top-left pixel is (0, 0),
  // so pixel i spans [i - ½, i + ½] and the image is drawn from -½.
  toScreen(x, y) {
    return [(x + 0.5) * this.view.scale + this.view.ox, (y + 0.5) * this.view.scale + this.view.oy];
  }

  toPhoto(sx, sy) {
    return [(sx - this.view.ox) / this.view.scale - 0.5, (sy - this.view.oy) / this.view.scale - 0.5];
  }

  /** Page (viewport) coordinates of a photo pixel: what a test or a script clicks. */
  toPage(x, y) {
    const r = this.canvas.getBoundingClientRect();
    const [sx, sy] = this.toScreen(x, y);
    return [r.left + sx, r.top + sy];
  }

  hitTest(sx, sy) {
    let best = null, bestD = HIT;
    const consider = (p, sel, bias) => {
      const [px, py] = this.toScreen(...p);
      const d = Math.hypot(px - sx, py - sy) - bias;
      if (d < bestD) { bestD = d; best = sel; }
    };
    for (const n of CORNERS) if (this.corners[n]) consider(this.corners[n], { kind: "corner", name: n }, this.mode === "corners" ? 2 : 0);
    for (const c of this.curveNames) this.curves[c].forEach((p, i) => consider(p, { kind: "curve", curve: c, index: i }, this.mode === c ? 2 : 0));
    return best;
  }

  pointOf(sel) {
    return sel.kind === "corner" ? this.corners[sel.name] : this.curves[sel.curve][sel.index];
  }

  // ---- input ------------------------------------------------------------------------------

  bind() {
    const c = this.canvas;
    const local = (ev) => {
      const r = c.getBoundingClientRect();
      return [ev.clientX - r.left, ev.clientY - r.top];
    };
    c.addEventListener("pointerdown", (ev) => {
      if (!this.W) return;
      c.focus({ preventScroll: true });
      const [sx, sy] = local(ev);
      if (ev.button === 1 || (ev.button === 0 && this.space)) {
        this.drag = { kind: "pan", sx, sy, ox: this.view.ox, oy: this.view.oy };
        c.setPointerCapture(ev.pointerId);
        ev.preventDefault();
        return;
      }
      if (ev.button !== 0) return;
      const hit = this.hitTest(sx, sy);
      if (hit) {
        this.selected = hit;
        this.drag = { kind: "point", sel: hit, moved: false, start: [sx, sy], before: JSON.stringify({ corners: this.corners, curves: this.curves }) };
        c.setPointerCapture(ev.pointerId);
        this.requestDraw();
        return;
      }
      const p = this.toPhoto(sx, sy);
      if (p[0] < -0.5 || p[1] < -0.5 || p[0] > this.W - 0.5 || p[1] > this.H - 0.5) return;
      if (this.mode === "corners") {
        const n = this.nextCorner();
        if (!n) { this.selected = null; this.requestDraw(); return; }
        this.snapshot();
        this.corners[n] = p;
        this.selected = { kind: "corner", name: n };
        this.resortCurves();
        if (!this.nextCorner() && !this.curves[this.curveNames[0]].length) this.mode = this.curveNames[0];
      } else {
        this.snapshot();
        const i = this.addCurvePoint(this.mode, p);
        this.selected = { kind: "curve", curve: this.mode, index: i };
      }
      this.changed();
    });
    c.addEventListener("pointermove", (ev) => {
      const [sx, sy] = local(ev);
      this.pointer = [sx, sy];
      const d = this.drag;
      if (d && d.kind === "pan") {
        this.view.ox = d.ox + sx - d.sx;
        this.view.oy = d.oy + sy - d.sy;
        this.requestDraw();
      } else if (d && d.kind === "point") {
        if (!d.moved && Math.hypot(sx - d.start[0], sy - d.start[1]) < 2) return;
        d.moved = true;
        const p = this.toPhoto(sx, sy);
        p[0] = Math.max(0, Math.min(this.W, p[0]));
        p[1] = Math.max(0, Math.min(this.H, p[1]));
        if (d.sel.kind === "corner") this.corners[d.sel.name] = p;
        else this.curves[d.sel.curve][d.sel.index] = p;
        this.changed();
      } else {
        this.requestLoupe(); // hovering changes only the loupe, not the photo canvas
      }
    });
    const end = (ev) => {
      const d = this.drag;
      this.drag = null;
      if (c.hasPointerCapture?.(ev.pointerId)) c.releasePointerCapture(ev.pointerId);
      if (d && d.kind === "point" && d.moved) {
        this.undoStack.push(d.before);
        this.redoStack = [];
        const moved = this.pointOf(d.sel);
        this.resortCurves();
        if (d.sel.kind === "curve") this.selected = { ...d.sel, index: this.curves[d.sel.curve].indexOf(moved) };
        this.changed();
      }
    };
    c.addEventListener("pointerup", end);
    c.addEventListener("pointercancel", end);
    c.addEventListener("pointerleave", () => { this.pointer = null; this.requestLoupe(); });
    c.addEventListener("contextmenu", (ev) => {
      ev.preventDefault();
      const [sx, sy] = local(ev);
      const hit = this.hitTest(sx, sy);
      if (hit) { this.selected = hit; this.deleteSelected(); }
    });
    c.addEventListener("wheel", (ev) => {
      if (!this.W) return;
      ev.preventDefault();
      const [sx, sy] = local(ev);
      this.zoomAt(sx, sy, Math.exp(-ev.deltaY * (ev.deltaMode === 1 ? 0.05 : 0.0015)));
    }, { passive: false });
    c.addEventListener("keydown", (ev) => this.key(ev));
    this._keyup = (ev) => { if (ev.key === " ") this.space = false; };
    window.addEventListener("keyup", this._keyup);
  }

  key(ev) {
    const k = ev.key;
    const mod = ev.ctrlKey || ev.metaKey;
    if (mod && (k === "z" || k === "Z")) { ev.shiftKey ? this.redo() : this.undo(); ev.preventDefault(); return; }
    if (mod && (k === "y" || k === "Y")) { this.redo(); ev.preventDefault(); return; }
    if (mod) return;
    const modes = { 1: "corners", c: "corners", 2: "upper", u: "upper", 3: "lower", l: "lower" };
    if (modes[k.toLowerCase()]) { this.setMode(modes[k.toLowerCase()]); ev.preventDefault(); return; }
    if (k === "Delete" || k === "Backspace") { this.deleteSelected(); ev.preventDefault(); return; }
    if (k === "Escape") { this.selected = null; this.requestDraw(); return; }
    if (k === " ") { this.space = true; ev.preventDefault(); return; }
    if (k === "f" || k === "F" || k === "0") { this.fit(); ev.preventDefault(); return; }
    if (k === "+" || k === "=") { this.zoomAt(this.cssW / 2, this.cssH / 2, 1.25); ev.preventDefault(); return; }
    if (k === "-" || k === "_") { this.zoomAt(this.cssW / 2, this.cssH / 2, 0.8); ev.preventDefault(); return; }
    const arrows = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, -1], ArrowDown: [0, 1] };
    if (arrows[k] && this.selected) {
      const step = (ev.shiftKey ? 10 : 1) / this.view.scale; // one screen px
      this.snapshot();
      const p = this.pointOf(this.selected);
      p[0] += arrows[k][0] * step;
      p[1] += arrows[k][1] * step;
      this.changed();
      ev.preventDefault();
    }
  }

  // ---- drawing ----------------------------------------------------------------------------

  requestDraw() {
    if (this.raf) return;
    this.raf = requestAnimationFrame(() => { this.raf = 0; this.draw(); });
  }

  requestLoupe() {
    if (this.raf || this.rafLoupe) return;
    this.rafLoupe = requestAnimationFrame(() => { this.rafLoupe = 0; this.drawLoupe(); });
  }

  /**
   * The photo as the view shows it, rendered once per view (zoom, pan, resize) into an offscreen
   * layer; a click or a drag only blits it and redraws the marks.
   */
  photoLayer() {
    const v = this.view;
    const key = `${v.scale}|${v.ox}|${v.oy}|${this.canvas.width}|${this.canvas.height}|${this.W}`;
    if (this.layerKey === key && this.layer) return this.layer;
    const dpr = window.devicePixelRatio || 1;
    if (!this.layer || this.layer.width !== this.canvas.width || this.layer.height !== this.canvas.height) {
      this.layer = new OffscreenCanvas(this.canvas.width, this.canvas.height);
    }
    const ctx = this.layer.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.fillStyle = "#0d1117";
    ctx.fillRect(0, 0, this.cssW, this.cssH);
    ctx.imageSmoothingEnabled = v.scale < 2;
    ctx.imageSmoothingQuality = this.smoothing || "low";
    // zoomed in past the working copy's resolution, draw from the full-resolution photo
    const src = v.scale * dpr > this.k * 1.25 ? this.full : this.work;
    ctx.drawImage(src, v.ox, v.oy, this.W * v.scale, this.H * v.scale);
    this.layerKey = key;
    return this.layer;
  }

  draw() {
    const dpr = window.devicePixelRatio || 1;
    const ctx = this.canvas.getContext("2d");
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    if (!this.work) {
      ctx.fillStyle = "#0d1117";
      ctx.fillRect(0, 0, this.canvas.width, this.canvas.height);
      ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
      ctx.fillStyle = "#8b98ab";
      ctx.font = "15px system-ui, sans-serif";
      ctx.textAlign = "center";
      ctx.fillText("Choose a photo of the key above, or drop it here.", this.cssW / 2, this.cssH / 2);
      ctx.textAlign = "start";
      return;
    }
    ctx.drawImage(this.photoLayer(), 0, 0);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    this.drawMarks(ctx, (x, y) => this.toScreen(x, y), 1);
    this.drawLoupe();
  }

  drawMarks(ctx, T, scale) {
    const have = CORNERS.filter((n) => this.corners[n]);
    if (have.length >= 2) {
      ctx.beginPath();
      ctx.strokeStyle = COLOURS.quad;
      ctx.lineWidth = 1.5 * scale;
      ctx.setLineDash([6 * scale, 4 * scale]);
      have.forEach((n, i) => { const [x, y] = T(...this.corners[n]); i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
      if (have.length === 4) ctx.closePath();
      ctx.stroke();
      ctx.setLineDash([]);
    }
    for (const c of this.curveNames) {
      const pts = this.curves[c];
      if (!pts.length) continue;
      ctx.beginPath();
      ctx.strokeStyle = COLOURS[c];
      ctx.lineWidth = (this.mode === c ? 2 : 1.5) * scale;
      pts.forEach((p, i) => { const [x, y] = T(...p); i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
      ctx.stroke();
      pts.forEach((p, i) => {
        const [x, y] = T(...p);
        const sel = this.selected && this.selected.kind === "curve" && this.selected.curve === c && this.selected.index === i;
        ctx.beginPath();
        ctx.arc(x, y, (sel ? 5 : 3.5) * scale, 0, Math.PI * 2);
        ctx.fillStyle = sel ? "#ffffff" : COLOURS[c];
        ctx.fill();
        ctx.lineWidth = 1 * scale;
        ctx.strokeStyle = "#0d1117";
        ctx.stroke();
      });
    }
    ctx.font = `bold ${13 * scale}px system-ui, sans-serif`;
    for (const n of have) {
      const [x, y] = T(...this.corners[n]);
      const sel = this.selected && this.selected.kind === "corner" && this.selected.name === n;
      ctx.strokeStyle = sel ? "#ffffff" : COLOURS.corner;
      ctx.lineWidth = 2 * scale;
      const r = 8 * scale;
      ctx.beginPath();
      ctx.moveTo(x - r, y); ctx.lineTo(x - 3 * scale, y); ctx.moveTo(x + 3 * scale, y); ctx.lineTo(x + r, y);
      ctx.moveTo(x, y - r); ctx.lineTo(x, y - 3 * scale); ctx.moveTo(x, y + 3 * scale); ctx.lineTo(x, y + r);
      ctx.stroke();
      ctx.fillStyle = "rgba(13,17,23,0.75)";
      ctx.fillRect(x + 7 * scale, y - 20 * scale, 16 * scale, 17 * scale);
      ctx.fillStyle = sel ? "#ffffff" : COLOURS.corner;
      ctx.fillText(n, x + 10 * scale, y - 7 * scale);
    }
  }

  drawLoupe() {
    const L = this.loupe;
    if (!this.pointer || !this.full || (this.drag && this.drag.kind === "pan")) { L.hidden = true; return; }
    const [sx, sy] = this.pointer;
    const [px, py] = this.toPhoto(sx, sy);
    if (px < -0.5 || py < -0.5 || px > this.W - 0.5 || py > this.H - 0.5) { L.hidden = true; return; }
    L.hidden = false;
    const size = L.width;
    const zoom = Math.max(this.view.scale * 4, 2); // screen px per photo px inside the loupe
    const half = size / 2 / zoom;
    const ctx = L.getContext("2d");
    ctx.imageSmoothingEnabled = zoom < 3;
    ctx.fillStyle = "#0d1117";
    ctx.fillRect(0, 0, size, size);
    ctx.drawImage(this.full, px + 0.5 - half, py + 0.5 - half, half * 2, half * 2, 0, 0, size, size);
    const T = (x, y) => [(x - px) * zoom + size / 2, (y - py) * zoom + size / 2];
    this.drawMarks(ctx, T, 1);
    ctx.strokeStyle = "rgba(255,255,255,0.9)";
    ctx.lineWidth = 1;
    ctx.beginPath();
    ctx.moveTo(size / 2, 0); ctx.lineTo(size / 2, size / 2 - 6); ctx.moveTo(size / 2, size / 2 + 6); ctx.lineTo(size / 2, size);
    ctx.moveTo(0, size / 2); ctx.lineTo(size / 2 - 6, size / 2); ctx.moveTo(size / 2 + 6, size / 2); ctx.lineTo(size, size / 2);
    ctx.stroke();
    // Keep the loupe beside the cursor, flipped away from the edges.
    const off = 24;
    let lx = sx + off, ly = sy + off;
    if (lx + size > this.cssW) lx = sx - off - size;
    if (ly + size > this.cssH) ly = sy - off - size;
    L.style.left = `${Math.max(0, lx)}px`;
    L.style.top = `${Math.max(0, ly)}px`;
  }
}
