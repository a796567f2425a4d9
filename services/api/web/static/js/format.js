// Formatting of durations, temperatures, dates and states for people.

export function duration(s) {
  if (s === null || s === undefined || !Number.isFinite(s)) return "—";
  s = Math.max(0, Math.round(s));
  const hh = Math.floor(s / 3600), mm = Math.floor((s % 3600) / 60), ss = s % 60;
  if (hh) return `${hh}h ${String(mm).padStart(2, "0")}m`;
  if (mm) return `${mm}m ${String(ss).padStart(2, "0")}s`;
  return `${ss}s`;
}

export function temp(t) {
  if (!t || t.actual === null || t.actual === undefined) return "—";
  const target = t.target ? ` / ${t.target.toFixed(0)}` : " / off";
  return `${t.actual.toFixed(1)}${target} °C`;
}

export function when(iso) {
  if (!iso) return "—";
  const d = new Date(iso);
  const age = (Date.now() - d.getTime()) / 1000;
  const clock = d.toLocaleTimeString([], { hour: "2-digit", minute: "2-digit", second: "2-digit" });
  if (age < 86400 && age > -60) return clock;
  return `${d.toLocaleDateString()} ${clock}`;
}

export function ago(iso) {
  if (!iso) return "never";
  const s = (Date.now() - new Date(iso).getTime()) / 1000;
  if (s < 5) return "just now";
  if (s < 90) return `${Math.round(s)} s ago`;
  if (s < 5400) return `${Math.round(s / 60)} min ago`;
  return `${Math.round(s / 3600)} h ago`;
}

export function num(v, digits = 1, unit = "") {
  if (v === null || v === undefined || !Number.isFinite(v)) return "—";
  return `${v.toFixed(digits)}${unit ? " " + unit : ""}`;
}

export function shortId(id) {
  return id ? id.slice(0, 8) : "";
}

export const JOB_GROUPS = [
  { key: "review", title: "Awaiting review (confirm or correct the marks)", states: ["review"] },
  { key: "ready", title: "Awaiting approval", states: ["ready"] },
  { key: "queued", title: "Queued", states: ["queued"] },
  { key: "printing", title: "Printing", states: ["printing", "paused"] },
  { key: "processing", title: "Processing", states: ["submitted", "reconstructing", "slicing"] },
  { key: "attention", title: "Needs attention (last 24 h)", states: ["failed", "interrupted"], recent: true },
  { key: "done", title: "Finished", states: ["completed", "failed", "cancelled", "interrupted"] },
];

export const TERMINAL = new Set(["completed", "failed", "cancelled", "interrupted"]);

export function stateLabel(s) {
  return s ? s.charAt(0).toUpperCase() + s.slice(1) : "Unknown";
}
