// A G-code reader for the layer view: moves grouped by layer, extrusion vs travel, the bounds.
// Pure: parseGcode(text) → {layers: [{z, moves: Float32Array [x0,y0,x1,y1,kind]*}], bounds}.
// kind: 0 travel, 1 extrude (2 = perimeter, 3 = infill/other when ;TYPE: comments say so).

export function parseGcode(text) {
  const layers = [];
  let cur = null;
  let x = 0, y = 0, z = 0, e = 0;
  let absolute = true, absE = true;
  let type = 1;
  let pending = []; // moves of the current layer
  const bounds = { minX: Infinity, minY: Infinity, maxX: -Infinity, maxY: -Infinity };
  let layerByComment = false;
  const meta = {};

  function closeLayer() {
    if (cur && pending.length) {
      cur.moves = Float32Array.from(pending);
      layers.push(cur);
    }
    pending = [];
  }
  function openLayer(zz) {
    closeLayer();
    cur = { z: zz, moves: null };
  }

  const lines = text.split("\n");
  for (let li = 0; li < lines.length; li++) {
    let line = lines[li];
    const sc = line.indexOf(";");
    if (sc >= 0) {
      const comment = line.slice(sc + 1).trim();
      line = line.slice(0, sc);
      if (/^LAYER:/i.test(comment) || /^LAYER_CHANGE/i.test(comment)) {
        // the layer's Z is where its first extrusion happens (the Z move follows the comment)
        layerByComment = true;
        openLayer(null);
      } else if (/^TYPE:/i.test(comment)) {
        const t = comment.slice(5).toLowerCase();
        type = t.includes("perimeter") || t.includes("wall") || t.includes("external") ? 2 : 3;
      } else {
        const m = /^(estimated printing time[^=]*|filament used \[\w+\]|LAYER_COUNT|TIME)\s*[=:]\s*(.+)$/i.exec(comment);
        if (m) meta[m[1].trim()] = m[2].trim();
      }
    }
    line = line.trim();
    if (!line) continue;
    const parts = line.split(/\s+/);
    const cmd = parts[0].toUpperCase();
    if (cmd === "G90") { absolute = true; absE = true; continue; }
    if (cmd === "G91") { absolute = false; absE = false; continue; }
    if (cmd === "M82") { absE = true; continue; }
    if (cmd === "M83") { absE = false; continue; }
    if (cmd === "G92") {
      for (const p of parts.slice(1)) if (p[0].toUpperCase() === "E") e = parseFloat(p.slice(1)) || 0;
      continue;
    }
    if (cmd !== "G0" && cmd !== "G1" && cmd !== "G00" && cmd !== "G01") continue;
    let nx = x, ny = y, nz = z, ne = e, hasE = false;
    for (const p of parts.slice(1)) {
      const v = parseFloat(p.slice(1));
      if (Number.isNaN(v)) continue;
      switch (p[0].toUpperCase()) {
        case "X": nx = absolute ? v : x + v; break;
        case "Y": ny = absolute ? v : y + v; break;
        case "Z": nz = absolute ? v : z + v; break;
        case "E": ne = absE ? v : e + v; hasE = true; break;
      }
    }
    const extruding = hasE && ne > e + 1e-6 && (nx !== x || ny !== y);
    if (nz !== z) {
      z = nz;
      if (!layerByComment) cur = null; // a new layer starts at the next extrusion
    }
    if (extruding && !cur) openLayer(z);
    if (extruding && cur && cur.z !== null && cur.z !== z && !layerByComment) openLayer(z);
    if (cur && (nx !== x || ny !== y)) {
      if (extruding && (cur.z === undefined || cur.z === null)) cur.z = z;
      pending.push(x, y, nx, ny, extruding ? type : 0);
      if (extruding) {
        bounds.minX = Math.min(bounds.minX, x, nx);
        bounds.maxX = Math.max(bounds.maxX, x, nx);
        bounds.minY = Math.min(bounds.minY, y, ny);
        bounds.maxY = Math.max(bounds.maxY, y, ny);
      }
    }
    x = nx; y = ny; e = ne;
  }
  closeLayer();
  // Layers opened by comments carry the Z of their first move.
  for (const L of layers) {
    if (L.z === null || L.z === undefined) L.z = 0;
  }
  const kept = layers.filter((L) => {
    for (let i = 4; i < L.moves.length; i += 5) if (L.moves[i] > 0) return true;
    return false;
  });
  // Fit the view to the part: the first layer often carries a purge line or skirt far away,
  // so when there are more layers the bounds come from the second layer up.
  const partBounds = kept.length > 1 ? extrusionBounds(kept.slice(1)) : null;
  return { layers: kept, bounds: partBounds && Number.isFinite(partBounds.minX) ? partBounds : bounds, allBounds: bounds, meta };
}

function extrusionBounds(layers) {
  const b = { minX: Infinity, minY: Infinity, maxX: -Infinity, maxY: -Infinity };
  for (const L of layers) {
    const m = L.moves;
    for (let i = 0; i < m.length; i += 5) {
      if (!m[i + 4]) continue;
      b.minX = Math.min(b.minX, m[i], m[i + 2]);
      b.maxX = Math.max(b.maxX, m[i], m[i + 2]);
      b.minY = Math.min(b.minY, m[i + 1], m[i + 3]);
      b.maxY = Math.max(b.maxY, m[i + 1], m[i + 3]);
    }
  }
  return b;
}

/** Draw one layer (and the one below, faint) onto a 2D canvas context, fitted to the bounds. */
export function drawLayer(ctx, width, height, parsed, index, { showTravel = true, view = null } = {}) {
  ctx.fillStyle = "#11151c";
  ctx.fillRect(0, 0, width, height);
  const { bounds, layers } = parsed;
  if (!layers.length || !Number.isFinite(bounds.minX)) return;
  const pad = 24;
  const bw = Math.max(bounds.maxX - bounds.minX, 1e-3);
  const bh = Math.max(bounds.maxY - bounds.minY, 1e-3);
  const s = Math.min((width - 2 * pad) / bw, (height - 2 * pad) / bh);
  const ox = (width - bw * s) / 2 - bounds.minX * s;
  const oy = (height + bh * s) / 2 + bounds.minY * s; // G-code y up, canvas y down
  // view: the person's zoom and pan on top of the fit, screen' = a · screen + (bx, by)
  const a = view ? view.a : 1, bx = view ? view.bx : 0, by = view ? view.by : 0;
  const X = (v) => a * (ox + v * s) + bx;
  const Y = (v) => a * (oy - v * s) + by;
  // grid, 1 mm (5 mm bold)
  ctx.lineWidth = 1;
  for (let g = Math.floor(bounds.minX); g <= Math.ceil(bounds.maxX); g++) {
    ctx.strokeStyle = g % 5 === 0 ? "#2a3342" : "#1b212b";
    ctx.beginPath(); ctx.moveTo(X(g), Y(bounds.minY) + 8); ctx.lineTo(X(g), Y(bounds.maxY) - 8); ctx.stroke();
  }
  for (let g = Math.floor(bounds.minY); g <= Math.ceil(bounds.maxY); g++) {
    ctx.strokeStyle = g % 5 === 0 ? "#2a3342" : "#1b212b";
    ctx.beginPath(); ctx.moveTo(X(bounds.minX) - 8, Y(g)); ctx.lineTo(X(bounds.maxX) + 8, Y(g)); ctx.stroke();
  }
  const lineW = Math.max(1, Math.min(0.42 * s * a, 24));
  const strokeMoves = (moves, styleOf, widthOf) => {
    let last = -1;
    for (let i = 0; i < moves.length; i += 5) {
      const k = moves[i + 4];
      if (k === 0 && !showTravel) continue;
      if (k !== last) {
        if (last !== -1) ctx.stroke();
        ctx.beginPath();
        ctx.strokeStyle = styleOf(k);
        ctx.lineWidth = widthOf(k);
        last = k;
      }
      ctx.moveTo(X(moves[i]), Y(moves[i + 1]));
      ctx.lineTo(X(moves[i + 2]), Y(moves[i + 3]));
    }
    if (last !== -1) ctx.stroke();
  };
  ctx.lineCap = "round";
  if (index > 0) {
    strokeMoves(layers[index - 1].moves, (k) => (k ? "rgba(120,140,170,0.25)" : "rgba(0,0,0,0)"), () => lineW);
  }
  const colours = { 0: "rgba(130,150,180,0.35)", 1: "#f59e0b", 2: "#f97316", 3: "#fbbf24" };
  strokeMoves(layers[index].moves, (k) => colours[k] || "#f59e0b", (k) => (k ? lineW : 1));
}
