// Who is signed in, and what their role lets them do.
// Roles (the contract): submitter < operator < admin; printer tokens are for daemons only.

import { api, ApiError, getToken, setToken } from "./api.js";

const RANK = { printer: 0, submitter: 1, operator: 2, admin: 3 };

export const session = { name: null, role: null };

/**
 * Ask the API who the token belongs to: ``GET /api/me`` → {name, role}.
 * If the API has no /api/me, infer the role from a harmless probe: an operator-only command on
 * a printer that does not exist answers 404 to operators and 403 to everyone else.
 */
export async function identify(token = getToken()) {
  if (!token) return null;
  setToken(token);
  try {
    const me = await api("/api/me");
    session.name = me.name;
    session.role = me.role;
    return { ...session };
  } catch (e) {
    if (!(e instanceof ApiError) || e.status !== 404) {
      if (e instanceof ApiError && e.status === 401) setToken("");
      throw e;
    }
  }
  // Fallback for an API without /api/me.
  await api("/api/jobs?limit=1"); // 401 here means a bad token
  let role = "submitter";
  try {
    await api("/api/printers/__keyprint-role-probe__/pause", { method: "POST" });
    role = "operator";
  } catch (e) {
    if (e instanceof ApiError && e.status !== 403 && e.status !== 401) role = "operator";
  }
  session.name = "token";
  session.role = role;
  return { ...session };
}

export function signOut() {
  setToken("");
  session.name = null;
  session.role = null;
}

export function atLeast(role) {
  return (RANK[session.role] ?? -1) >= RANK[role];
}

/** May the signed-in person take this action on this job? (mirrors the API's checks) */
export function canOnJob(action, job) {
  const operator = atLeast("operator");
  switch (action) {
    case "approve":
      return operator;
    case "cancel":
    case "retry":
    case "confirm":
      return operator || (atLeast("submitter") && job && job.owner === session.name);
    default:
      return false;
  }
}

export const canControlPrinters = () => atLeast("operator");
export const canAddBlanks = () => atLeast("operator");
export const canSubmit = () => atLeast("submitter");
