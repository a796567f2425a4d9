// Tiny DOM helpers: h() builds elements, toast() reports, confirmDialog() asks.

export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "class") el.className = v;
    else if (k === "dataset") Object.assign(el.dataset, v);
    else if (k.startsWith("on") && typeof v === "function") el.addEventListener(k.slice(2), v);
    else if (k === "text") el.textContent = v;
    else if (v === true) el.setAttribute(k, "");
    else el.setAttribute(k, v);
  }
  for (const c of children.flat(Infinity)) {
    if (c === null || c === undefined || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return el;
}

export function clear(el) {
  while (el.firstChild) el.firstChild.remove();
  return el;
}

export function toast(message, kind = "info") {
  const box = document.getElementById("toasts");
  const t = h("div", { class: `toast toast-${kind}`, role: kind === "error" ? "alert" : "status" }, message);
  box.append(t);
  setTimeout(() => t.classList.add("toast-out"), 4200);
  setTimeout(() => t.remove(), 4800);
}

/**
 * A modal question with the native <dialog>: resolves to the form's values on confirm,
 * null on cancel/Escape. body: extra nodes (e.g. a <select name="printer">).
 */
export function confirmDialog({ title, message, confirm = "Confirm", danger = false, body = null }) {
  return new Promise((resolve) => {
    const form = h("form", { method: "dialog", class: "dialog-form" },
      h("h2", { id: "dlg-title" }, title),
      message ? h("p", {}, message) : null,
      body,
      h("div", { class: "dialog-actions" },
        h("button", { type: "button", class: "btn", value: "cancel", onclick: () => dlg.close("cancel") }, "Cancel"),
        h("button", { type: "submit", class: `btn ${danger ? "btn-danger" : "btn-primary"}`, value: "ok" }, confirm),
      ),
    );
    const dlg = h("dialog", { class: "dialog", "aria-labelledby": "dlg-title" }, form);
    document.body.append(dlg);
    dlg.addEventListener("close", () => {
      const ok = dlg.returnValue === "ok";
      const values = ok ? Object.fromEntries(new FormData(form).entries()) : null;
      dlg.remove();
      resolve(values);
    });
    dlg.showModal();
    const first = form.querySelector("select, input") || form.querySelector(".dialog-actions .btn");
    first?.focus();
  });
}
