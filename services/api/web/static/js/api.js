// The API client: bearer token from localStorage, JSON errors as ApiError, blobs for images.
// Images and downloads are fetched with the Authorization header and shown through object URLs,
// so the token never appears in a URL.

const TOKEN_KEY = "keyprint.token";

export class ApiError extends Error {
  constructor(status, detail) {
    super(detail || `HTTP ${status}`);
    this.status = status;
    this.detail = detail;
  }
}

export function getToken() {
  return localStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(token) {
  if (token) localStorage.setItem(TOKEN_KEY, token);
  else localStorage.removeItem(TOKEN_KEY);
}

export function authHeaders(extra = {}) {
  const t = getToken();
  return t ? { Authorization: `Bearer ${t}`, ...extra } : { ...extra };
}

async function errorOf(resp) {
  let detail = `${resp.status} ${resp.statusText}`;
  try {
    const body = await resp.json();
    if (typeof body.detail === "string") detail = body.detail;
    else if (Array.isArray(body.detail) && body.detail[0]?.msg) detail = body.detail[0].msg;
  } catch (_) { /* not JSON */ }
  return new ApiError(resp.status, detail);
}

/** fetch() against the API; returns parsed JSON (or null for 202/204 without a body). */
export async function api(path, { method = "GET", json, form, signal } = {}) {
  const opts = { method, headers: authHeaders(), signal };
  if (json !== undefined) {
    opts.headers["Content-Type"] = "application/json";
    opts.body = JSON.stringify(json);
  } else if (form) {
    opts.body = form;
  }
  const resp = await fetch(path, opts);
  if (!resp.ok) {
    const err = await errorOf(resp);
    if (resp.status === 401) window.dispatchEvent(new CustomEvent("keyprint:unauthorized"));
    throw err;
  }
  if (resp.status === 204) return null;
  const type = resp.headers.get("content-type") || "";
  return type.includes("json") ? resp.json() : resp.text();
}

export async function fetchBlob(path, signal) {
  const resp = await fetch(path, { headers: authHeaders(), signal });
  if (!resp.ok) throw await errorOf(resp);
  return resp.blob();
}

export async function fetchArrayBuffer(path, signal) {
  const resp = await fetch(path, { headers: authHeaders(), signal });
  if (!resp.ok) throw await errorOf(resp);
  return resp.arrayBuffer();
}

export async function fetchText(path, signal) {
  const resp = await fetch(path, { headers: authHeaders(), signal });
  if (!resp.ok) throw await errorOf(resp);
  return resp.text();
}

// Object URLs of images, cached by API path for the life of the page (photos do not change).
const blobUrls = new Map();

export function imageUrl(path) {
  if (!blobUrls.has(path)) {
    const p = fetchBlob(path).then((b) => URL.createObjectURL(b));
    p.catch(() => blobUrls.delete(path));
    blobUrls.set(path, p);
  }
  return blobUrls.get(path);
}

/** Save an API resource as a file, through an object URL (the link needs the bearer token). */
export async function download(path, filename) {
  const blob = await fetchBlob(path);
  const url = URL.createObjectURL(blob);
  const a = document.createElement("a");
  a.href = url;
  a.download = filename;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}
