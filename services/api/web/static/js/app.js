// The single-page app: sign-in gate, top bar, and a router over history.pushState.
// Pages are modules exporting render(main, params) → optional cleanup function.

import { identify, session, signOut, atLeast, canOnJob } from "./auth.js";
import { getToken } from "./api.js";
import { h, clear, toast } from "./dom.js";
import { on, onStreamState, startLive, stopLive, streamStatus } from "./store.js";

const ROUTES = [
  { re: /^\/$/, page: () => import("./farm.js"), title: "Farm", nav: "/" },
  { re: /^\/jobs\/([^/]+)$/, page: () => import("./job.js"), title: "Job", nav: "/" },
  { re: /^\/new$/, page: () => import("./newjob.js"), title: "New job", nav: "/new" },
  { re: /^\/blanks$/, page: () => import("./blanks.js"), title: "Blanks", nav: "/blanks" },
  { re: /^\/signin$/, page: () => import("./signin.js"), title: "Sign in", nav: null, open: true },
];

let cleanup = null;
let renderSeq = 0;
let dotBound = false;

export function navigate(path, { replace = false } = {}) {
  if (replace) history.replaceState({}, "", path);
  else history.pushState({}, "", path);
  route();
}

function renderTopbar() {
  const bar = document.getElementById("topbar");
  clear(bar);
  const here = location.pathname;
  const link = (href, label, cond = true) =>
    cond ? h("a", { href, class: "nav-link", "aria-current": (href === "/" ? here === "/" || here.startsWith("/jobs/") : here === href) ? "page" : null }, label) : null;
  const dot = h("span", { class: "live-dot", id: "live-dot", title: "Live updates", "aria-label": `Live updates: ${streamStatus()}`, role: "img", dataset: { state: streamStatus() } });
  bar.append(
    h("a", { href: "/", class: "brand", "aria-label": "Keyprint home" },
      h("span", { class: "brand-mark", "aria-hidden": "true" }, "⚿"), "Keyprint"),
    session.role ? h("nav", { class: "nav", "aria-label": "Main" },
      link("/", "Farm"),
      link("/new", "New job", atLeast("submitter")),
      link("/blanks", "Blanks")) : h("span"),
    session.role
      ? h("div", { class: "who" }, dot,
          h("span", { class: "who-name" }, session.name),
          h("span", { class: `role role-${session.role}` }, session.role),
          h("button", { class: "btn btn-small", type: "button", onclick: () => { signOut(); stopLive(); navigate("/signin"); } }, "Sign out"))
      : h("span"),
  );
  if (session.role && !dotBound) {
    dotBound = true;
    onStreamState((s) => {
      const d = document.getElementById("live-dot");
      if (!d) return;
      d.dataset.state = s;
      d.setAttribute("aria-label", `Live updates: ${s}`);
      d.title = s === "live" ? "Live updates connected" : "Reconnecting to live updates…";
    });
  }
}

async function route() {
  const seq = ++renderSeq;
  if (cleanup) { try { cleanup(); } catch (e) { console.error(e); } cleanup = null; }
  const path = location.pathname;
  const r = ROUTES.find((x) => x.re.test(path));
  const main = document.getElementById("main");
  if (!r) {
    clear(main).append(h("section", { class: "empty" }, h("h1", {}, "Not found"), h("p", {}, h("a", { href: "/" }, "Back to the farm"))));
    return;
  }
  if (!r.open && !session.role) {
    if (getToken()) {
      try { await identify(); } catch (_) { /* falls through to sign-in */ }
    }
    if (!session.role) {
      navigate(`/signin?next=${encodeURIComponent(path + location.search)}`, { replace: true });
      return;
    }
  }
  if (session.role) startLive();
  renderTopbar();
  const mod = await r.page();
  if (seq !== renderSeq) return;
  document.title = `${r.title} · Keyprint`;
  clear(main);
  const m = path.match(r.re);
  cleanup = (await mod.render(main, m.slice(1), new URLSearchParams(location.search))) || null;
  main.focus({ preventScroll: true });
}

document.addEventListener("click", (ev) => {
  const a = ev.target.closest("a[href]");
  if (!a || a.target || a.hasAttribute("download") || ev.ctrlKey || ev.metaKey || ev.shiftKey || ev.button !== 0) return;
  const url = new URL(a.href, location.href);
  if (url.origin !== location.origin || url.pathname.startsWith("/api/") || url.pathname.startsWith("/static/")) return;
  ev.preventDefault();
  navigate(url.pathname + url.search);
});
window.addEventListener("popstate", route);
window.addEventListener("keyprint:unauthorized", () => {
  if (location.pathname !== "/signin") { signOut(); stopLive(); navigate("/signin", { replace: true }); }
});

// A toast when a job the page knew about finishes or needs a person, whatever page is open.
const ENDINGS = { completed: "ok", failed: "error", interrupted: "error", ready: "info", review: "info" };
on((kind, job, old) => {
  if (kind !== "job" || !old || old.status === job.status || !ENDINGS[job.status]) return;
  if (job.status === "ready" && !atLeast("operator")) return;
  if (job.status === "review" && !canOnJob("confirm", job)) return;
  const what = job.status === "ready" ? "is ready for approval"
    : job.status === "review" ? "waits for you to confirm or correct its marks"
    : `${job.status}${job.printer ? ` on ${job.printer}` : ""}`;
  toast(h("span", {}, h("a", { href: `/jobs/${job.id}` }, `Job ${job.id.slice(0, 8)}`), ` ${what}${job.error ? `: ${job.error}` : ""}`), ENDINGS[job.status]);
});

route();
