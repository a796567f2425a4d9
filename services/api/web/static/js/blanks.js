// Blanks: every blank with its reference image, schematic and dimensions; operators add one
// (its JSON fields, and optionally a reference photograph).

import { api } from "./api.js";
import { canAddBlanks } from "./auth.js";
import { dimensions, referenceImage, schematic } from "./blankview.js";
import { clear, h, toast } from "./dom.js";

function blankCard(b) {
  return h("article", { class: "card blank-card", dataset: { blank: b.name }, "aria-labelledby": `blank-${b.name}` },
    h("header", { class: "card-head" }, h("h3", { id: `blank-${b.name}` }, b.name), h("span", { class: `badge cut-${b.cut}` }, b.cut.replace("_", " "))),
    h("div", { class: "ref-pair" }, referenceImage(b), schematic(b)),
    dimensions(b),
    b.notes ? h("p", { class: "muted" }, b.notes) : null,
    h("a", { class: "btn btn-small", href: `/new?blank=${encodeURIComponent(b.name)}` }, "New job with this blank"));
}

function field(label, name, attrs = {}) {
  const id = `nb-${name}`;
  return h("div", { class: "field" }, h("label", { for: id }, label), h("input", { id, name, ...attrs }));
}

function addForm(onAdded) {
  const err = h("p", { class: "form-error", role: "alert" });
  const cut = h("select", { id: "nb-cut", name: "cut" },
    h("option", { value: "track" }, "track — groove milled in the face"),
    h("option", { value: "edge" }, "edge — pin tumbler"),
    h("option", { value: "double_edge" }, "double edge"));
  const num = { type: "number", step: "0.01", min: "0" };
  const extra = h("textarea", { id: "nb-extra", name: "extra", rows: "4", spellcheck: "false", placeholder: '{"bitting": {...}, "profile": [[0,0],[8.5,0],...]}' });
  const form = h("form", { class: "card add-blank", "aria-labelledby": "add-blank-title" },
    h("h2", { id: "add-blank-title" }, "Add a blank"),
    h("div", { class: "form-grid" },
      field("Name", "name", { required: true, pattern: "[A-Za-z0-9][A-Za-z0-9._\\-]{0,63}", placeholder: "e.g. TRK-D" }),
      h("div", { class: "field" }, h("label", { for: "nb-cut" }, "Cut"), cut),
      field("Blade length (mm, shoulder to tip)", "length", { ...num, required: true }),
      field("Blade width (mm)", "width", { ...num, required: true }),
      field("Thickness (mm)", "thickness", { ...num, required: true }),
      field("Rib thickness under the track (mm)", "rib_thickness", num),
      field("Handle length (mm)", "handle_length", { ...num, required: true }),
      field("Handle width (mm)", "handle_width", { ...num, required: true }),
      field("Division (mm, track only)", "division", num),
      field("Manufacturer", "manufacturer", {}),
      field("Notes", "notes", {}),
      field("Reference image (optional; drawn from the dimensions otherwise)", "reference_image", { type: "file", accept: "image/png,image/jpeg" })),
    h("div", { class: "field" }, h("label", { for: "nb-extra" }, "More fields as JSON (bitting, profile, estimates) — optional"), extra),
    err,
    h("button", { type: "submit", class: "btn btn-primary" }, "Add blank"));
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    err.textContent = "";
    const f = new FormData(form);
    const n = (k) => (f.get(k) === "" || f.get(k) === null ? undefined : Number(f.get(k)));
    const spec = {
      name: f.get("name").trim(), cut: f.get("cut"), length: n("length"), width: n("width"), thickness: n("thickness"),
      rib_thickness: n("rib_thickness"), handle: { length: n("handle_length"), width: n("handle_width") },
      division: n("division"), manufacturer: f.get("manufacturer") || undefined, notes: f.get("notes") || undefined,
    };
    if (extra.value.trim()) {
      try { Object.assign(spec, JSON.parse(extra.value)); } catch (e) { err.textContent = `The extra JSON is not valid: ${e.message}`; return; }
    }
    const body = new FormData();
    body.append("blank", JSON.stringify(spec));
    const image = f.get("reference_image");
    if (image && image.size) body.append("reference_image", image, image.name);
    try {
      const b = await api("/api/blanks", { method: "POST", form: body });
      toast(`Blank ${spec.name} added`, "ok");
      form.reset();
      onAdded(b && b.name ? b : spec);
    } catch (e) {
      err.textContent = `Not added: ${e.message}`;
    }
  });
  return form;
}

export async function render(main) {
  const grid = h("div", { class: "blank-grid", id: "blank-list" });
  main.append(h("div", { class: "page-head" }, h("h1", {}, "Blanks"), h("p", { class: "muted" }, "Dimensions the photo cannot give: the reconstruction takes them from here.")));
  const load = async () => {
    try {
      const list = await api("/api/blanks");
      const items = Array.isArray(list) ? list : list.items || [];
      clear(grid).append(...items.map(blankCard));
    } catch (e) {
      clear(grid).append(h("p", { class: "form-error", role: "alert" }, `Could not load the blanks: ${e.message}`));
    }
  };
  main.append(grid);
  if (canAddBlanks()) main.append(addForm(() => load()));
  await load();
}
