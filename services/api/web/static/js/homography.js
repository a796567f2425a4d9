// The blade's homography, as the reconstruction computes it: the four clicked corners O, P, R, Q
// (photo px) against the blade rectangle (mm, blade frame: O origin, +x to the tip, +y to the
// upper edge). Eight equations in the eight unknowns of H (h33 = 1), solved by Gaussian
// elimination with partial pivoting. Pure functions on plain arrays; no DOM.

/** Solve A x = b (n×n, row arrays); returns x or null when A is singular. */
export function solve(A, b) {
  const n = b.length;
  const M = A.map((row, i) => [...row, b[i]]);
  for (let c = 0; c < n; c++) {
    let p = c;
    for (let r = c + 1; r < n; r++) if (Math.abs(M[r][c]) > Math.abs(M[p][c])) p = r;
    if (Math.abs(M[p][c]) < 1e-12) return null;
    [M[c], M[p]] = [M[p], M[c]];
    for (let r = c + 1; r < n; r++) {
      const f = M[r][c] / M[c][c];
      if (f === 0) continue;
      for (let k = c; k <= n; k++) M[r][k] -= f * M[c][k];
    }
  }
  const x = new Array(n).fill(0);
  for (let r = n - 1; r >= 0; r--) {
    let s = M[r][n];
    for (let k = r + 1; k < n; k++) s -= M[r][k] * x[k];
    x[r] = s / M[r][r];
  }
  return x;
}

/**
 * H (3×3, row-major flat array of 9) with dst ~ H · src for four point pairs.
 * src, dst: [[x, y] × 4]. Returns null for degenerate corners (three in a line, repeats).
 */
export function homographyFrom4(src, dst) {
  const A = [];
  const b = [];
  for (let i = 0; i < 4; i++) {
    const [x, y] = src[i];
    const [u, v] = dst[i];
    A.push([x, y, 1, 0, 0, 0, -u * x, -u * y]);
    b.push(u);
    A.push([0, 0, 0, x, y, 1, -v * x, -v * y]);
    b.push(v);
  }
  const h = solve(A, b);
  return h ? [...h, 1] : null;
}

export function apply(H, x, y) {
  const w = H[6] * x + H[7] * y + H[8];
  return [(H[0] * x + H[1] * y + H[2]) / w, (H[3] * x + H[4] * y + H[5]) / w];
}

export function invert(H) {
  const [a, b, c, d, e, f, g, h, i] = H;
  const A = e * i - f * h, B = -(d * i - f * g), C = d * h - e * g;
  const det = a * A + b * B + c * C;
  if (Math.abs(det) < 1e-15) return null;
  const inv = [
    A, -(b * i - c * h), b * f - c * e,
    B, a * i - c * g, -(a * f - c * d),
    C, -(a * h - b * g), a * e - b * d,
  ];
  return inv.map((v) => v / det);
}

/** Twice the signed area of a polygon (px²); sign tells the winding. */
export function signedArea2(pts) {
  let s = 0;
  for (let i = 0; i < pts.length; i++) {
    const [x1, y1] = pts[i];
    const [x2, y2] = pts[(i + 1) % pts.length];
    s += x1 * y2 - x2 * y1;
  }
  return s;
}

/** Is the quadrilateral convex (no self-intersection, no reflex corner)? */
export function isConvexQuad(q) {
  let sign = 0;
  for (let i = 0; i < 4; i++) {
    const [ax, ay] = q[i], [bx, by] = q[(i + 1) % 4], [cx, cy] = q[(i + 2) % 4];
    const z = (bx - ax) * (cy - by) - (by - ay) * (cx - bx);
    if (Math.abs(z) < 1e-9) return false;
    const s = Math.sign(z);
    if (sign && s !== sign) return false;
    sign = s;
  }
  return true;
}

/**
 * The blade homography: blade frame (mm) → photo (px), from corners {O, P, R, Q} (photo px) and
 * the blank's length L and width W (mm). Null while a corner is missing or they are degenerate.
 */
export function bladeHomography(corners, L, W) {
  const names = ["O", "P", "R", "Q"];
  if (!names.every((n) => corners[n])) return null;
  const dst = names.map((n) => corners[n]);
  if (!isConvexQuad(dst)) return null;
  return homographyFrom4([[0, 0], [L, 0], [L, W], [0, W]], dst);
}

/**
 * Warp the blade into an RGBA buffer: output pixel (i, j) ↔ blade point
 * (x0 + (i + ½)/s, y1 − (j + ½)/s) mm (y up), sampled bilinearly from a working copy of the
 * photo (src: {data, width, height}, scaled by k = working px per photo px).
 * H: blade mm → photo px. Returns a Uint8ClampedArray of outW × outH × 4.
 */
export function warpBlade(src, k, H, x0, y1, s, outW, outH, out) {
  const buf = out || new Uint8ClampedArray(outW * outH * 4);
  const { data, width, height } = src;
  for (let j = 0; j < outH; j++) {
    const y = y1 - (j + 0.5) / s;
    // Row start and per-pixel step of the projective map: numerators and denominator are
    // affine in x, so the inner loop adds three increments and divides once.
    const dx = 1 / s;
    let x = x0 + 0.5 / s;
    let nu = H[0] * x + H[1] * y + H[2];
    let nv = H[3] * x + H[4] * y + H[5];
    let nw = H[6] * x + H[7] * y + H[8];
    const du = H[0] * dx, dv = H[3] * dx, dw = H[6] * dx;
    let o = j * outW * 4;
    for (let i = 0; i < outW; i++, o += 4) {
      // photo px (pixel centres at integers) → working-copy pixel-centre index
      const u = (nu / nw + 0.5) * k - 0.5;
      const v = (nv / nw + 0.5) * k - 0.5;
      nu += du; nv += dv; nw += dw;
      const iu = Math.floor(u), iv = Math.floor(v);
      if (iu < 0 || iv < 0 || iu >= width - 1 || iv >= height - 1) {
        buf[o] = 24; buf[o + 1] = 28; buf[o + 2] = 36; buf[o + 3] = 255;
        continue;
      }
      const fu = u - iu, fv = v - iv;
      const p = (iv * width + iu) * 4;
      const q = p + width * 4;
      for (let c = 0; c < 3; c++) {
        const top = data[p + c] + (data[p + 4 + c] - data[p + c]) * fu;
        const bot = data[q + c] + (data[q + 4 + c] - data[q + c]) * fu;
        buf[o + c] = top + (bot - top) * fv;
      }
      buf[o + 3] = 255;
    }
  }
  return buf;
}

/** Photo px → blade mm for a list of points, given Hinv (photo → blade). */
export function toBlade(Hinv, pts) {
  return pts.map(([x, y]) => apply(Hinv, x, y));
}
