// A blank's picture for people: the reference image, and a schematic of the blade with the
// corners O, P, R, Q where they must be clicked and the dimensions (mm) written on it.

import { imageUrl } from "./api.js";
import { h } from "./dom.js";

const SVG = "http://www.w3.org/2000/svg";

function s(tag, attrs = {}, text) {
  const el = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
  if (text !== undefined) el.textContent = text;
  return el;
}

export function schematic(b) {
  const hl = b.handle?.length ?? b.length * 0.6;
  const hw = b.handle?.width ?? b.width * 2;
  const m = 6; // mm margin
  const totalW = hl + b.length + 2 * m + 4;
  const totalH = Math.max(hw, b.width) + 2 * m + 6;
  const cy = m + Math.max(hw, b.width) / 2;
  const X = (x) => m + hl + x;
  const Y = (y) => cy + b.width / 2 - y; // blade y up
  const svg = s("svg", { viewBox: `0 0 ${totalW} ${totalH}`, class: "schematic", role: "img", "aria-label": `Blank ${b.name}: blade ${b.length} by ${b.width} mm, corners O, P, R, Q` });
  svg.append(
    s("rect", { x: m, y: cy - hw / 2, width: hl, height: hw, rx: 2, class: "sch-handle" }),
    s("rect", { x: X(0), y: Y(b.width), width: b.length, height: b.width, class: "sch-blade" }),
  );
  if (b.cut === "track") {
    svg.append(s("path", { d: `M${X(0)} ${Y(b.width * 0.35)} C ${X(b.length * 0.3)} ${Y(b.width * 0.2)}, ${X(b.length * 0.6)} ${Y(b.width * 0.45)}, ${X(b.length)} ${Y(b.width * 0.3)}`, class: "sch-curve sch-lower" }));
    svg.append(s("path", { d: `M${X(0)} ${Y(b.width * 0.7)} C ${X(b.length * 0.3)} ${Y(b.width * 0.8)}, ${X(b.length * 0.6)} ${Y(b.width * 0.55)}, ${X(b.length)} ${Y(b.width * 0.72)}`, class: "sch-curve sch-upper" }));
  } else {
    const n = b.bitting?.cuts ?? 5;
    let d = `M${X(0)} ${Y(b.width)}`;
    for (let i = 0; i < n; i++) {
      const cx = b.length * (0.15 + 0.7 * (i / Math.max(1, n - 1)));
      d += ` L${X(cx - 1.2)} ${Y(b.width)} L${X(cx)} ${Y(b.width * (0.62 + 0.12 * ((i * 7) % 3)))} L${X(cx + 1.2)} ${Y(b.width)}`;
    }
    svg.append(s("path", { d: `${d} L${X(b.length)} ${Y(b.width)}`, class: "sch-curve sch-upper" }));
    if (b.cut === "double_edge") svg.append(s("path", { d: `M${X(0)} ${Y(0)} L${X(b.length * 0.4)} ${Y(b.width * 0.25)} L${X(b.length * 0.8)} ${Y(0)}`, class: "sch-curve sch-lower" }));
  }
  const corner = (label, x, y, dx, dy) => {
    svg.append(s("circle", { cx: X(x), cy: Y(y), r: 0.9, class: "sch-corner" }));
    svg.append(s("text", { x: X(x) + dx, y: Y(y) + dy, class: "sch-label" }, label));
  };
  corner("O", 0, 0, -3.2, 3.6);
  corner("P", b.length, 0, 1.2, 3.6);
  corner("R", b.length, b.width, 1.2, -1.2);
  corner("Q", 0, b.width, -3.2, -1.2);
  const yDim = Y(0) + 4.2;
  svg.append(
    s("line", { x1: X(0), y1: yDim, x2: X(b.length), y2: yDim, class: "sch-dim" }),
    s("text", { x: X(b.length / 2), y: yDim + 2.6, class: "sch-dimtext", "text-anchor": "middle" }, `${b.length} mm`),
    s("line", { x1: X(b.length) + 5, y1: Y(0), x2: X(b.length) + 5, y2: Y(b.width), class: "sch-dim" }),
    s("text", { x: X(b.length) + 6, y: Y(b.width / 2) + 1, class: "sch-dimtext" }, `${b.width}`),
  );
  return svg;
}

export function referenceImage(b, cls = "ref-img") {
  const img = h("img", { class: cls, alt: `Reference image of blank ${b.name}, with the corners O, P, R, Q marked`, decoding: "async" });
  imageUrl(`/api/blanks/${encodeURIComponent(b.name)}/reference-image`).then((u) => { img.src = u; }).catch(() => {
    img.replaceWith(h("p", { class: "muted" }, "No reference image"));
  });
  return img;
}

export function dimensions(b) {
  const rows = [
    ["Cut", { track: "track (milled groove)", edge: "edge (pin tumbler)", double_edge: "double edge" }[b.cut] || b.cut],
    ["Blade length", `${b.length} mm`],
    ["Blade width", `${b.width} mm`],
    ["Thickness", `${b.thickness} mm`],
  ];
  if (b.rib_thickness) rows.push(["Rib under track", `${b.rib_thickness} mm`]);
  if (b.division) rows.push(["Division", `${b.division} mm`]);
  if (b.handle) rows.push(["Handle", `${b.handle.length} × ${b.handle.width} mm`]);
  if (b.bitting) rows.push(["Bitting", `${b.bitting.cuts} cuts, ${b.bitting.spacing} mm apart, MACS ${b.bitting.macs}`]);
  if (b.manufacturer) rows.push(["Maker", b.manufacturer]);
  const est = new Set(b.estimates || []);
  return h("dl", { class: "dims" }, rows.map(([k, v]) => h("div", {}, h("dt", {}, k), h("dd", {}, v))),
    est.size ? h("div", {}, h("dt", {}, "Estimated"), h("dd", { class: "muted" }, [...est].join(", "))) : null);
}
