// The viewer's only way to the service: JSON calls and images, each with the tab's bearer token.
//
// The token lives in sessionStorage only: it is gone when the tab closes and never shared with other tabs,
// so a borrowed browser does not keep a key. Paths are relative, so the page also works behind a proxy prefix.

const TOKEN_KEY = "react-sg.token";

export function token() {
  return sessionStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(value) {
  const trimmed = (value || "").trim();
  if (trimmed) sessionStorage.setItem(TOKEN_KEY, trimmed);
  else sessionStorage.removeItem(TOKEN_KEY);
}

/** An HTTP error with the problem-details text the service sent (RFC 9457). */
export class ApiError extends Error {
  constructor(status, detail) {
    super(detail);
    this.status = status;
  }
}

function headers(extra) {
  const all = { Accept: "application/json", ...extra };
  const t = token();
  if (t) all.Authorization = `Bearer ${t}`;
  return all;
}

async function failure(response) {
  let detail = response.statusText;
  try {
    const problem = await response.json();
    detail = problem.detail || problem.title || detail;
  } catch {
    // Not JSON (a proxy's HTML error page): keep the status text.
  }
  return new ApiError(response.status, typeof detail === "string" ? detail : JSON.stringify(detail));
}

/** GET (or, with `body`, POST) a JSON resource; rejects with ApiError on any non-2xx answer. */
export async function api(path, { method, body } = {}) {
  const init = { method: method || (body === undefined ? "GET" : "POST"), headers: headers() };
  if (body !== undefined) {
    init.body = JSON.stringify(body);
    init.headers["Content-Type"] = "application/json";
  }
  const response = await fetch(path, init);
  if (!response.ok) throw await failure(response);
  return response.status === 204 ? null : response.json();
}

/** Like `api`, but a 404 answers `null` (for optional resources: a training job, an evaluation plot). */
export async function optional(path) {
  try {
    return await api(path);
  } catch (error) {
    if (error instanceof ApiError && error.status === 404) return null;
    throw error;
  }
}

// <img src> cannot send an Authorization header, so images are fetched and shown as blob URLs.
const images = new Map();

/** A blob URL of an image resource (cached for the page's life, or until `forgetImages`); null on 404. */
export function imageUrl(path) {
  if (!images.has(path)) {
    const pending = fetch(path, { headers: headers({ Accept: "image/png" }) }).then(async (response) => {
      if (response.status === 404) return null;
      if (!response.ok) throw await failure(response);
      return URL.createObjectURL(await response.blob());
    });
    // A failed fetch must not stay cached: the next try (say, after a token is entered) asks again.
    pending.catch(() => images.delete(path));
    images.set(path, pending);
  }
  return images.get(path);
}

/** Drop cached images (a new map, a new token, or a re-uploaded plot). */
export function forgetImages(prefix = "") {
  for (const [path, pending] of images) {
    if (!path.startsWith(prefix)) continue;
    images.delete(path);
    pending.then((url) => url && URL.revokeObjectURL(url)).catch(() => {});
  }
}
