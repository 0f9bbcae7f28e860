// REST access with the bearer token. Every call goes to the same origin (the server serves web/).
const KEY = "fk_token";
let token = sessionStorage.getItem(KEY) || localStorage.getItem(KEY) || "";

export class ApiError extends Error {
  constructor(status, detail) {
    super(typeof detail === "string" ? detail : JSON.stringify(detail));
    this.status = status;
  }
}

export function getToken() { return token; }

/** Called when the server answers 401 (token revoked or unknown): the shell signs out. */
export const hooks = { unauthorized: null };

export function setToken(t, remember) {
  token = t || "";
  sessionStorage.removeItem(KEY);
  localStorage.removeItem(KEY);
  if (token) (remember ? localStorage : sessionStorage).setItem(KEY, token);
}

export async function api(method, path, body, { raw = false, contentType } = {}) {
  const headers = {};
  if (token) headers.Authorization = `Bearer ${token}`;
  let payload;
  if (body !== undefined) {
    if (contentType) { headers["Content-Type"] = contentType; payload = body; }
    else { headers["Content-Type"] = "application/json"; payload = JSON.stringify(body); }
  }
  let res;
  try {
    res = await fetch(path, { method, headers, body: payload });
  } catch (e) {
    throw new ApiError(0, `the station server cannot be reached (${e.message})`);
  }
  if (!res.ok) {
    let detail = res.statusText || `HTTP ${res.status}`;
    try { const j = await res.json(); if (j && j.detail) detail = j.detail; } catch { /* not JSON */ }
    if (res.status === 401 && token && hooks.unauthorized) hooks.unauthorized(detail);
    throw new ApiError(res.status, detail);
  }
  if (raw) return res;
  const ct = res.headers.get("content-type") || "";
  return ct.includes("json") ? res.json() : res.text();
}

export const get = (p) => api("GET", p);
export const post = (p, b = {}) => api("POST", p, b);
export const del = (p) => api("DELETE", p);

/** Fetch a file with the token and hand it to the browser as a download. */
export async function download(path, fallbackName) {
  const res = await api("GET", path, undefined, { raw: true });
  const cd = res.headers.get("content-disposition") || "";
  const m = /filename="?([^";]+)"?/.exec(cd);
  const blob = await res.blob();
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = m ? m[1] : fallbackName;
  document.body.appendChild(a);
  a.click();
  setTimeout(() => { URL.revokeObjectURL(a.href); a.remove(); }, 1000);
}
