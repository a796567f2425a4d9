// Job and printer actions with their confirmations, shared by the farm and job pages.

import { api } from "./api.js";
import { confirmDialog, h, toast } from "./dom.js";
import { printers, putJob } from "./store.js";
import { shortId } from "./format.js";

export async function approveJob(job) {
  const options = [h("option", { value: "" }, "Any free printer")];
  for (const p of [...printers.values()].sort((a, b) => a.name.localeCompare(b.name))) {
    options.push(h("option", { value: p.name, selected: job.printer === p.name }, `${p.name} — ${p.state}`));
  }
  const body = h("div", { class: "field" },
    h("label", { for: "approve-printer" }, "Print on"),
    h("select", { id: "approve-printer", name: "printer" }, options),
    h("p", { class: "help" }, "Make sure the printer's bed is clear before it picks the job up."));
  const v = await confirmDialog({ title: `Approve job ${shortId(job.id)}`, body, confirm: "Approve" });
  if (!v) return;
  try {
    const j = await api(`/api/jobs/${job.id}/approve`, { method: "POST", json: v.printer ? { printer: v.printer } : {} });
    if (j && j.id) putJob(j);
    toast(`Job ${shortId(job.id)} approved${v.printer ? ` for ${v.printer}` : ""}`, "ok");
  } catch (e) {
    toast(`Approve failed: ${e.message}`, "error");
  }
}

export async function cancelJob(job) {
  const v = await confirmDialog({
    title: `Cancel job ${shortId(job.id)}?`,
    message: job.status === "printing" || job.status === "paused" ? "The print stops and the part stays on the bed." : "The job will not be printed.",
    confirm: "Cancel job", danger: true,
  });
  if (!v) return;
  try {
    const j = await api(`/api/jobs/${job.id}/cancel`, { method: "POST" });
    if (j && j.id) putJob(j);
    toast(`Job ${shortId(job.id)} cancelled`, "ok");
  } catch (e) {
    toast(`Cancel failed: ${e.message}`, "error");
  }
}

export async function retryJob(job) {
  try {
    const j = await api(`/api/jobs/${job.id}/retry`, { method: "POST" });
    if (j && j.id) putJob(j);
    toast(`Job ${shortId(job.id)} submitted again`, "ok");
  } catch (e) {
    toast(`Retry failed: ${e.message}`, "error");
  }
}

/** A job in review: the suggestion as it is (no body), or a person's corrected annotations. */
export async function confirmJob(job, annotations = null) {
  try {
    const j = await api(`/api/jobs/${job.id}/confirm`, { method: "POST", json: annotations ? { annotations } : {} });
    if (j && j.id) putJob(j);
    toast(annotations ? `Job ${shortId(job.id)} corrected: it runs again with your marks` : `Job ${shortId(job.id)} confirmed: slicing`, "ok");
    return j;
  } catch (e) {
    toast(`${annotations ? "Correction" : "Confirm"} refused: ${e.message}`, "error");
    throw e;
  }
}

const PRINTER_COMMANDS = {
  pause: { label: "Pause", done: "pause requested" },
  resume: { label: "Resume", done: "resume requested" },
  cancel: { label: "Cancel print", done: "cancel requested", confirm: "The print stops; heaters turn off. The part stays on the bed." },
  "emergency-stop": { label: "Emergency stop", done: "EMERGENCY STOP sent", danger: true,
    confirm: "M112: the firmware kills heaters and motors at once. The printer must be reset before it prints again, and the current job ends." },
};

export async function printerCommand(name, command) {
  const c = PRINTER_COMMANDS[command];
  if (c.confirm) {
    const v = await confirmDialog({ title: `${c.label} on ${name}?`, message: c.confirm, confirm: c.label, danger: true });
    if (!v) return;
  }
  try {
    await api(`/api/printers/${encodeURIComponent(name)}/${command}`, { method: "POST" });
    toast(`${name}: ${c.done}`, command === "emergency-stop" ? "error" : "ok");
  } catch (e) {
    toast(`${name}: ${c.label.toLowerCase()} refused — ${e.message}`, "error");
  }
}
