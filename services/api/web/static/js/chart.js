// A small live temperature chart on a canvas: nozzle and bed, actual (solid) and target
// (dashed), over the last few minutes. Samples come from printer events (~2 Hz).

export const WINDOW_S = 300;

export class TempHistory {
  constructor(windowS = WINDOW_S) {
    this.windowS = windowS;
    this.samples = []; // {t (ms), tool, toolT, bed, bedT}
  }

  add(t, temps) {
    const s = {
      t,
      tool: temps?.tool?.actual ?? null,
      toolT: temps?.tool?.target ?? null,
      bed: temps?.bed?.actual ?? null,
      bedT: temps?.bed?.target ?? null,
    };
    const last = this.samples[this.samples.length - 1];
    if (last && t - last.t < 250) this.samples[this.samples.length - 1] = s; // coalesce bursts
    else this.samples.push(s);
    const cut = t - this.windowS * 1000;
    while (this.samples.length && this.samples[0].t < cut) this.samples.shift();
  }
}

const TOOL = "#f97316";
const BED = "#38bdf8";

export function drawChart(canvas, history, now = Date.now()) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth || 300, hgt = canvas.clientHeight || 110;
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(hgt * dpr)) {
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(hgt * dpr);
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, hgt);
  const left = 30, right = 6, top = 6, bottom = 16;
  const pw = w - left - right, ph = hgt - top - bottom;
  const S = history.samples;
  let maxV = 50;
  for (const s of S) maxV = Math.max(maxV, s.tool ?? 0, s.toolT ?? 0, s.bed ?? 0, s.bedT ?? 0);
  maxV = Math.ceil((maxV + 10) / 50) * 50;
  // Show the last 1–5 minutes: as much as there is data for, so a freshly opened page is readable.
  const span = S.length ? (now - S[0].t) / 1000 : 0;
  const windowS = Math.min(history.windowS, Math.max(60, Math.ceil(span / 60) * 60));
  const t0 = now - windowS * 1000;
  const X = (t) => left + ((t - t0) / (windowS * 1000)) * pw;
  const Y = (v) => top + ph - (v / maxV) * ph;
  ctx.font = "10px system-ui, sans-serif";
  ctx.fillStyle = "#8b98ab";
  ctx.strokeStyle = "#263041";
  ctx.lineWidth = 1;
  ctx.textAlign = "right";
  ctx.textBaseline = "middle";
  for (let v = 0; v <= maxV; v += maxV > 200 ? 100 : 50) {
    ctx.beginPath(); ctx.moveTo(left, Y(v) + 0.5); ctx.lineTo(left + pw, Y(v) + 0.5); ctx.stroke();
    ctx.fillText(String(v), left - 4, Y(v));
  }
  ctx.textAlign = "center";
  ctx.textBaseline = "top";
  const step = windowS <= 60 ? 15 : 60; // s between time labels
  for (let k = 0; k * step <= windowS; k++) {
    const x = X(now - k * step * 1000);
    const label = k === 0 ? "now" : step < 60 ? `-${k * step}s` : `-${(k * step) / 60}m`;
    ctx.fillText(label, Math.max(left + 8, Math.min(x, left + pw - 10)), top + ph + 3);
  }
  const series = (key, colour, dashed) => {
    ctx.beginPath();
    ctx.strokeStyle = colour;
    ctx.lineWidth = dashed ? 1 : 2;
    ctx.setLineDash(dashed ? [4, 3] : []);
    let pen = false;
    let last = null;
    for (const s of S) {
      const v = s[key];
      if (v === null || v === undefined) { pen = false; last = null; continue; }
      if (pen) ctx.lineTo(X(s.t), Y(v)); else ctx.moveTo(X(s.t), Y(v));
      pen = true;
      last = v;
    }
    // The API sends a printer event when something changed: the last value holds until now.
    if (pen && last !== null) ctx.lineTo(X(now), Y(last));
    ctx.stroke();
    ctx.setLineDash([]);
  };
  series("toolT", TOOL, true);
  series("bedT", BED, true);
  series("tool", TOOL, false);
  series("bed", BED, false);
}
