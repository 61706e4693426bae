// Access to the server: the token (asked once per tab, kept in sessionStorage; a `#token=...`
// in the URL fills it and is then removed from the address bar), this tab's client id (the
// single control owner is a client id), and fetch() with both attached.
//
// REST: `Authorization: Bearer <token>` and `X-Cotwin-Client: <id>`; WebSocket: `?token=` and
// `?client=`; the proxied 3D views (/viewer/, /replay/): cookies `cotwin_token` / `cotwin_client`.

const TOKEN_KEY = "cotwin-token";
const CLIENT_KEY = "cotwin-client";

export function readFragmentToken() {
  const m = location.hash.match(/[#&]token=([^&]+)/);
  if (!m) return;
  sessionStorage.setItem(TOKEN_KEY, decodeURIComponent(m[1]));
  // Off the address bar (and out of bookmarks and screenshots).
  history.replaceState(null, "", location.pathname + location.search);
}

export function token() {
  return sessionStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(value) {
  sessionStorage.setItem(TOKEN_KEY, value.trim());
}

// One id per tab (kept across reloads of that tab); crypto.getRandomValues works on plain
// http too (crypto.randomUUID needs a secure context).
export function clientId() {
  let id = sessionStorage.getItem(CLIENT_KEY);
  if (!id) {
    const bytes = crypto.getRandomValues(new Uint8Array(6));
    id = "tab-" + Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
    sessionStorage.setItem(CLIENT_KEY, id);
  }
  return id;
}

export function authHeaders() {
  return { Authorization: `Bearer ${token()}`, "X-Cotwin-Client": clientId() };
}

export function api(path, options = {}) {
  return fetch(path, { ...options, headers: { ...authHeaders(), ...(options.headers || {}) } });
}

// What became of the command sent with `cmdId` (server.outcomes): 200 with its outcome, 404
// when the server has no record of it (it never arrived). Given up after `timeoutMs` (a frozen
// server, a half-open connection): the promise rejects, the caller asks again later.
export function askOutcome(cmdId, timeoutMs = 10000) {
  const ctl = new AbortController(); // (AbortSignal.timeout is missing on older tablets)
  setTimeout(() => ctl.abort(), timeoutMs); // a no-op once the answer has been read
  return api(`/api/commands/${encodeURIComponent(cmdId)}`, { signal: ctl.signal });
}

// The 3D view's page and its WebSocket (viser drops the query) carry the token as a cookie.
export function setViewerCookies(path = "/viewer") {
  const opts = `; path=${path}; SameSite=Strict`;
  document.cookie = `cotwin_token=${encodeURIComponent(token())}${opts}`;
  document.cookie = `cotwin_client=${encodeURIComponent(clientId())}${opts}`;
}

// The token dialog: resolves with the token entered (the page reconnects with it).
export function askToken(message) {
  const dialog = document.querySelector("[data-testid=token-dialog]");
  const input = dialog.querySelector("input");
  dialog.querySelector("[data-testid=token-message]").textContent = message || "";
  input.value = "";
  if (!dialog.open) dialog.showModal();
  return new Promise((resolve) => {
    dialog.querySelector("form").onsubmit = (ev) => {
      ev.preventDefault();
      if (!input.value.trim()) return;
      setToken(input.value);
      dialog.close();
      resolve(token());
    };
  });
}
