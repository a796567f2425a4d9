// The farm view: a card per printer (state, temperatures with a live chart, current job with
// its photo, progress, elapsed and ETA, controls) and the job queue grouped by state.

import { imageUrl } from "./api.js";
import { canControlPrinters, canOnJob } from "./auth.js";
import { approveJob, cancelJob, printerCommand, retryJob } from "./actions.js";
import { drawChart } from "./chart.js";
import { clear, h } from "./dom.js";
import { ago, duration, JOB_GROUPS, num, shortId, stateLabel, temp, when } from "./format.js";
import { jobs, on, printers, refreshAll, temps } from "./store.js";

function thumb(jobId, cls = "thumb") {
  const img = h("img", { class: cls, alt: `Photo of job ${shortId(jobId)}`, width: 96, height: 72, decoding: "async" });
  imageUrl(`/api/jobs/${jobId}/artifacts/photo`).then((u) => { img.src = u; }).catch(() => img.classList.add("thumb-missing"));
  return img;
}

class PrinterCard {
  constructor(name) {
    this.name = name;
    this.jobId = undefined;
    const id = `printer-${name.replace(/[^A-Za-z0-9_-]/g, "_")}`;
    this.el = h("article", { class: "card printer-card", "aria-labelledby": `${id}-title`, dataset: { printer: name } });
    this.state = h("span", { class: "badge", "data-role": "state" });
    this.meta = h("div", { class: "printer-meta" });
    this.tool = h("dd", { "data-role": "tool-temp" });
    this.bed = h("dd", { "data-role": "bed-temp" });
    this.chart = h("canvas", { class: "temp-chart", role: "img", "aria-label": `Nozzle and bed temperature of ${name}, last 5 minutes` });
    this.jobBox = h("div", { class: "printer-job" });
    this.bar = h("div", { class: "progress-fill" });
    this.progress = h("div", { class: "progress", role: "progressbar", "aria-valuemin": "0", "aria-valuemax": "100", "aria-label": `Print progress on ${name}` }, this.bar);
    this.pct = h("span", { class: "progress-pct", "data-role": "percent" });
    this.elapsed = h("dd", { "data-role": "elapsed" });
    this.eta = h("dd", { "data-role": "eta" });
    this.layer = h("dd", { "data-role": "layer" });
    this.error = h("p", { class: "printer-error", role: "alert" });
    this.controls = h("div", { class: "controls" });
    this.el.append(
      h("header", { class: "card-head" }, h("h3", { id: `${id}-title` }, name), this.state),
      this.meta,
      h("dl", { class: "temps" },
        h("div", {}, h("dt", {}, h("span", { class: "swatch swatch-tool", "aria-hidden": "true" }), "Nozzle"), this.tool),
        h("div", {}, h("dt", {}, h("span", { class: "swatch swatch-bed", "aria-hidden": "true" }), "Bed"), this.bed)),
      this.chart,
      this.error,
      this.jobBox,
      h("div", { class: "progress-row" }, this.progress, this.pct),
      h("dl", { class: "times" },
        h("div", {}, h("dt", {}, "Elapsed"), this.elapsed),
        h("div", {}, h("dt", {}, "Time left"), this.eta),
        h("div", {}, h("dt", {}, "Layer"), this.layer)),
      this.controls,
    );
  }

  update(p) {
    this.state.textContent = stateLabel(p.state);
    this.state.className = `badge state-${p.state}`;
    this.el.dataset.state = p.state;
    this.meta.textContent = [p.firmware, p.port, `seen ${ago(p.last_seen)}`].filter(Boolean).join(" · ");
    this.tool.textContent = temp(p.temperatures?.tool);
    this.bed.textContent = temp(p.temperatures?.bed);
    this.error.textContent = p.error || "";
    this.error.hidden = !p.error;
    const pr = p.progress;
    const pct = pr ? pr.percent : 0;
    this.bar.style.width = `${Math.max(0, Math.min(100, pct))}%`;
    this.progress.setAttribute("aria-valuenow", pct.toFixed(1));
    this.pct.textContent = pr && p.job_id ? `${pct.toFixed(1)} %` : "";
    this.elapsed.textContent = pr && p.job_id ? duration(pr.elapsed_s) : "—";
    this.eta.textContent = pr && p.job_id ? duration(pr.eta_s) : "—";
    this.layer.textContent = pr && pr.layer !== null && pr.layer !== undefined ? `${pr.layer}${pr.layers ? ` / ${pr.layers}` : ""}` : "—";
    if (p.job_id !== this.jobId) {
      this.jobId = p.job_id;
      clear(this.jobBox);
      if (p.job_id) {
        const j = jobs.get(p.job_id);
        this.jobKnown = !!j;
        this.jobBox.append(thumb(p.job_id),
          h("div", {}, h("a", { href: `/jobs/${p.job_id}`, class: "job-link" }, `Job ${shortId(p.job_id)}`),
            h("div", { class: "muted" }, j ? `${j.blank} · ${j.owner}` : "")));
      } else {
        this.jobBox.append(h("p", { class: "muted idle" }, p.state === "offline" ? "Daemon not reporting" : "No job — bed free for the next one"));
      }
    }
    this.renderControls(p);
    this.draw();
  }

  renderControls(p) {
    if (!canControlPrinters()) { clear(this.controls); this.controls.hidden = true; return; }
    const key = p.state;
    if (this.controls.dataset.key === key) return;
    this.controls.dataset.key = key;
    clear(this.controls);
    const btn = (cmd, label, cls, enabled) => h("button", {
      type: "button", class: `btn btn-small ${cls}`, disabled: !enabled, "data-command": cmd,
      "aria-label": `${label} ${this.name}`, onclick: () => printerCommand(this.name, cmd),
    }, label);
    const s = p.state;
    this.controls.append(
      s === "paused" ? btn("resume", "Resume", "", true) : btn("pause", "Pause", "", s === "printing"),
      btn("cancel", "Cancel", "", s === "printing" || s === "paused"),
      btn("emergency-stop", "E-stop", "btn-danger", s !== "offline"),
    );
  }

  draw() {
    const hist = temps.get(this.name);
    if (hist) drawChart(this.chart, hist);
  }
}

function jobRow(j) {
  const actions = h("td", { class: "row-actions" });
  if (j.status === "review" && canOnJob("confirm", j)) {
    actions.append(h("a", { class: "btn btn-small btn-primary", href: `/jobs/${j.id}`, "aria-label": `Review job ${shortId(j.id)}` }, "Review…"));
  }
  if (j.status === "ready" && canOnJob("approve", j)) {
    actions.append(h("button", { type: "button", class: "btn btn-small btn-primary", onclick: () => approveJob(j), "aria-label": `Approve job ${shortId(j.id)}` }, "Approve"));
  }
  if (!["completed", "failed", "cancelled", "interrupted"].includes(j.status) && canOnJob("cancel", j)) {
    actions.append(h("button", { type: "button", class: "btn btn-small", onclick: () => cancelJob(j), "aria-label": `Cancel job ${shortId(j.id)}` }, "Cancel"));
  }
  if (["failed", "cancelled", "interrupted"].includes(j.status) && canOnJob("retry", j)) {
    actions.append(h("button", { type: "button", class: "btn btn-small", onclick: () => retryJob(j), "aria-label": `Retry job ${shortId(j.id)}` }, "Retry"));
  }
  const m = j.metrics || {};
  return h("tr", { dataset: { job: j.id, status: j.status } },
    h("td", {}, h("a", { href: `/jobs/${j.id}`, class: "mono" }, shortId(j.id))),
    h("td", {}, h("span", { class: `badge job-${j.status}` }, stateLabel(j.status)),
      j.error ? h("div", { class: "row-error", title: j.error }, j.error) : null),
    h("td", {}, j.blank),
    h("td", {}, j.owner),
    h("td", {}, j.printer || "—"),
    h("td", { class: "num" }, m.print_time_s ? duration(m.print_time_s) : "—"),
    h("td", { class: "num" }, m.filament_g ? num(m.filament_g, 1, "g") : "—"),
    h("td", { class: "num" }, when(j.created_at)),
    actions,
  );
}

export async function render(main) {
  const cards = new Map();
  const grid = h("div", { class: "printer-grid", id: "printers" });
  const summary = h("div", { class: "summary", "aria-live": "polite" });
  const groups = h("div", { class: "queue" });
  const filter = h("select", { id: "queue-filter", "aria-label": "Show jobs" },
    h("option", { value: "active" }, "Active jobs"),
    h("option", { value: "all" }, "All jobs, including finished"));
  main.append(
    h("div", { class: "page-head" }, h("h1", {}, "Farm"), summary),
    h("section", { "aria-labelledby": "printers-title" },
      h("h2", { id: "printers-title", class: "section-title" }, "Printers"), grid),
    h("section", { "aria-labelledby": "queue-title" },
      h("div", { class: "section-head" }, h("h2", { id: "queue-title", class: "section-title" }, "Queue"), filter),
      groups),
  );

  function renderSummary() {
    const ps = [...printers.values()];
    const js = [...jobs.values()];
    const count = (arr, f) => arr.filter(f).length;
    clear(summary).append(
      h("span", { class: "pill" }, h("b", {}, count(ps, (p) => p.state === "printing")), " printing"),
      h("span", { class: "pill" }, h("b", {}, count(ps, (p) => p.state === "operational")), " idle"),
      h("span", { class: "pill" }, h("b", {}, count(ps, (p) => p.state === "offline" || p.state === "error")), " offline/error"),
      h("span", { class: "pill pill-accent" }, h("b", {}, count(js, (j) => j.status === "review")), " awaiting review"),
      h("span", { class: "pill pill-accent" }, h("b", {}, count(js, (j) => j.status === "ready")), " awaiting approval"),
      h("span", { class: "pill" }, h("b", {}, count(js, (j) => j.status === "queued")), " queued"),
      (() => {
        const day = Date.now() - 86_400_000;
        const done = js.filter((j) => j.status === "completed" && new Date(j.updated_at).getTime() > day);
        const hours = done.reduce((t, j) => t + (j.metrics?.actual_print_s || 0), 0) / 3600;
        return h("span", { class: "pill", title: "Completed in the last 24 hours, and their printing time" },
          h("b", {}, done.length), ` printed today · ${hours.toFixed(hours < 10 ? 1 : 0)} h`);
      })(),
    );
  }

  function renderPrinters() {
    if (!printers.size) {
      clear(grid).append(h("p", { class: "empty-note" }, "No printer has registered yet. Start a daemon: ", h("code", {}, "keyprint printer-daemon --api URL --printer D300-1 --port /dev/ttyUSB0")));
      return;
    }
    grid.querySelector(".empty-note")?.remove();
    for (const p of [...printers.values()].sort((a, b) => a.name.localeCompare(b.name))) {
      if (!cards.has(p.name)) {
        const c = new PrinterCard(p.name);
        cards.set(p.name, c);
        grid.append(c.el);
      }
      cards.get(p.name).update(p);
    }
  }

  // A group is rebuilt only when what its rows show changed, so the 2 Hz progress events of a
  // printing job do not replace the buttons under the operator's pointer.
  const groupSigs = new Map();
  const rowSig = (j) => JSON.stringify([j.id, j.status, j.error, j.printer, j.metrics?.print_time_s, j.metrics?.filament_g,
    canOnJob("approve", j), canOnJob("cancel", j), canOnJob("retry", j), canOnJob("confirm", j)]);

  function renderQueue() {
    const showAll = filter.value === "all";
    const all = [...jobs.values()].sort((a, b) => new Date(b.created_at) - new Date(a.created_at));
    const dayAgo = Date.now() - 86_400_000;
    const wanted = JOB_GROUPS.filter((g) => !(g.key === "done" && !showAll) && !(g.key === "attention" && showAll));
    if ([...groups.children].map((el) => el.dataset.group).join() !== wanted.map((g) => g.key).join()) {
      clear(groups);
      groupSigs.clear();
    }
    wanted.forEach((g, gi) => {
      const list = all.filter((j) => g.states.includes(j.status) && (!g.recent || new Date(j.updated_at).getTime() > dayAgo))
        .slice(0, g.key === "done" ? 50 : 200);
      const sig = list.map(rowSig).join("|");
      if (groupSigs.get(g.key) === sig && groups.children[gi]) return;
      groupSigs.set(g.key, sig);
      const id = `group-${g.key}`;
      const body = list.length
        ? h("table", { class: "jobs", "aria-labelledby": id },
            h("thead", {}, h("tr", {}, ["Job", "Status", "Blank", "Owner", "Printer", "Est. time", "Filament", "Submitted", h("span", { class: "sr-only" }, "Actions")].map((c) => h("th", { scope: "col" }, c)))),
            h("tbody", {}, list.map(jobRow)))
        : h("p", { class: "muted empty-group" }, "None");
      const section = h("section", { class: `group group-${g.key}`, dataset: { group: g.key } },
        h("h3", { id }, g.title, h("span", { class: "count" }, String(list.length))), body);
      if (groups.children[gi]) groups.children[gi].replaceWith(section);
      else groups.append(section);
    });
  }

  let queueTimer = null;
  const scheduleQueue = () => {
    if (queueTimer) return;
    queueTimer = setTimeout(() => { queueTimer = null; renderQueue(); renderSummary(); }, 150);
  };
  filter.addEventListener("change", renderQueue);

  const off = on((kind, obj) => {
    if (kind === "printer") {
      renderPrinters();
      renderSummary();
    } else {
      scheduleQueue();
      // a card that showed a job before the job itself arrived fills in its blank and owner
      for (const c of cards.values()) if (c.jobId === obj.id && !c.jobKnown) { c.jobId = undefined; c.update(printers.get(c.name)); }
    }
  });
  const tick = setInterval(() => { for (const c of cards.values()) c.draw(); }, 1000);
  renderPrinters(); renderQueue(); renderSummary();
  try {
    await refreshAll();
  } catch (e) {
    groups.prepend(h("p", { class: "form-error", role: "alert" }, `Could not load the farm: ${e.message}`));
  }
  renderPrinters(); renderQueue(); renderSummary();
  return () => { off(); clearInterval(tick); clearTimeout(queueTimer); };
}
