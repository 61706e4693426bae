// Keeps the page responsive with the embedded 3D view shown. viser's page is proxied on this
// origin (/viewer/), so its iframe shares the page's main thread: with software WebGL one of
// its frames can take most of a second, and a click's feedback waits behind it. This module
// (on the iframe's load, same origin only):
// - caps the view's frame rate at IDLE_FPS by wrapping the iframe window's
//   requestAnimationFrame (three.js / react-three-fiber ask it for every frame);
// - pauses the view's frames for BUSY_MS after the operator acts on the page (a pointer or key
//   press outside the view), so that the command's feedback paints first;
// - hides viser's own toasts (the "Software WebGL rendering detected" notice) in the
//   embedded view; the page's header says what the connection and the robot do.
// window.__cotwinView reports {frames, skipped, busy} for the benchmark and the tests;
// "?throttle=off" in the page's URL leaves the view's frames alone (the benchmark's baseline).
// The view's resolution: viewdpr.js.

const IDLE_FPS = 12;
const BUSY_MS = 1500;
const HIDE_CSS = ".mantine-Notifications-root { display: none !important; }";

const stats = { frames: 0, skipped: 0, busy: false, patched: false };
let busyUntil = 0;

export function markBusy() {
  busyUntil = performance.now() + BUSY_MS;
}

for (const type of ["pointerdown", "keydown"]) {
  window.addEventListener(type, markBusy, { capture: true, passive: true });
}

function patch(win) {
  if (!win || win.__cotwinThrottled) return;
  const raw = win.requestAnimationFrame.bind(win);
  let next = 0;
  win.requestAnimationFrame = (cb) =>
    raw(function tick(t) {
      const now = performance.now();
      stats.busy = now < busyUntil;
      if (stats.busy || t < next) {
        stats.skipped += 1;
        raw(tick);
        return;
      }
      next = t + 1000 / IDLE_FPS;
      stats.frames += 1;
      cb(t);
    });
  win.__cotwinThrottled = true;
  stats.patched = true;
}

function hideNotices(doc) {
  if (!doc?.head || doc.querySelector("style[data-cotwin]")) return;
  const style = doc.createElement("style");
  style.dataset.cotwin = "";
  style.textContent = HIDE_CSS;
  doc.head.append(style);
}

const THROTTLE = new URLSearchParams(location.search).get("throttle") !== "off";

export function throttleView(frame) {
  const apply = () => {
    try {
      if (THROTTLE) patch(frame.contentWindow);
      hideNotices(frame.contentDocument);
    } catch {
      // another origin (the "open" link's own tab is not framed): nothing to do
    }
  };
  frame.addEventListener("load", apply);
  // viser's scripts start before "load": patch as soon as its document exists, too
  const early = setInterval(() => {
    if (frame.contentWindow?.location?.pathname?.startsWith("/viewer")) {
      apply();
      clearInterval(early);
    }
  }, 20);
  setTimeout(() => clearInterval(early), 60_000);
  window.__cotwinView = stats;
}
