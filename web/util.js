// Helpers every part of the dashboard shares: the API (signed in by the session cookie), the
// DOM, escaping, colours and times.

/** A request to the API: same-origin, with the session cookie; never a token. */
export const api = (path, opts = {}) =>
  fetch(path, { credentials: "same-origin", ...opts, headers: { "Content-Type": "application/json", ...(opts.headers || {}) } });

export const $ = (id) => document.getElementById(id);
export const esc = (s) => String(s).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
export const q = (s) => encodeURIComponent(s);

/** The message of an error response. */
export async function errorText(r) {
  try { const v = await r.json(); return v.error || `HTTP ${r.status}`; } catch { return `HTTP ${r.status}`; }
}

/** Distinct on white at AA contrast for lines and text. */
export const COLORS = ["#b71c1c", "#0d47a1", "#1b5e20", "#6a1b9a", "#8d4f00", "#006064", "#37474f", "#880e4f"];

/** "19:20:31" local time of a Unix time in seconds. */
export const clock = (s) => (s == null ? "–" : new Date(s * 1000).toLocaleTimeString([], { hour12: false }));

/** "Dec 18 19:20:31" of a Unix time. */
export function stamp(s) {
  const d = new Date(s * 1000);
  return `${d.toLocaleDateString([], { month: "short", day: "numeric" })} ${d.toLocaleTimeString([], { hour12: false })}`;
}

/** Sets an element's text only when it changed (so a selection inside it survives). */
export function setText(el, text) {
  if (el && el.textContent !== text) el.textContent = text;
}
