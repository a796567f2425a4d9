// Live state shared by the pages: printers and jobs by id, kept current from /api/events.
// Pages subscribe with on(fn) and get (kind, object) for each change.

import { api } from "./api.js";
import { EventStream } from "./events.js";
import { TempHistory } from "./chart.js";

export const printers = new Map(); // name → PrinterPublic
export const jobs = new Map(); // id → JobPublic
export const temps = new Map(); // printer name → TempHistory

const listeners = new Set();
let stream = null;
let streamState = "connecting";
const stateListeners = new Set();

export function on(fn) {
  listeners.add(fn);
  return () => listeners.delete(fn);
}

export function streamStatus() {
  return streamState;
}

export function onStreamState(fn) {
  stateListeners.add(fn);
  fn(streamState);
  return () => stateListeners.delete(fn);
}

function emit(kind, obj, old) {
  for (const fn of listeners) {
    try { fn(kind, obj, old); } catch (e) { console.error(e); }
  }
}

function newer(a, b, field) {
  if (!a || !a[field] || !b[field]) return true;
  return new Date(b[field]).getTime() >= new Date(a[field]).getTime();
}

export function putPrinter(p, sampleAt = Date.now()) {
  const old = printers.get(p.name);
  if (!newer(old, p, "last_seen")) return;
  printers.set(p.name, p);
  if (!temps.has(p.name)) temps.set(p.name, new TempHistory());
  if (p.state !== "offline") temps.get(p.name).add(sampleAt, p.temperatures);
  emit("printer", p);
}

export function putJob(j) {
  const old = jobs.get(j.id);
  if (!newer(old, j, "updated_at")) return;
  jobs.set(j.id, j);
  emit("job", j, old);
}

export function startLive() {
  if (stream) return;
  stream = new EventStream(
    (kind, data) => {
      if (kind === "printer") putPrinter(data);
      else if (kind === "job") putJob(data);
    },
    (s) => {
      const was = streamState;
      streamState = s;
      for (const fn of stateListeners) fn(s);
      // After a gap, refresh snapshots so nothing missed stays stale.
      if (s === "live" && was === "reconnecting") refreshAll().catch(() => {});
    },
  ).start();
}

export function stopLive() {
  if (stream) stream.stop();
  stream = null;
  printers.clear();
  jobs.clear();
}

export async function refreshPrinters() {
  const list = await api("/api/printers");
  for (const p of list) putPrinter(p);
  return list;
}

export async function refreshJobs(limit = 200) {
  const list = await api(`/api/jobs?limit=${Math.min(limit, 500)}`);
  for (const j of list.items) putJob(j);
  return list;
}

export async function refreshAll() {
  await Promise.all([refreshPrinters(), refreshJobs()]);
}

export async function loadJob(id) {
  const j = await api(`/api/jobs/${encodeURIComponent(id)}`);
  putJob(j);
  return jobs.get(id) || j;
}
