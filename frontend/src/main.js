// cotwin operator page: wires the connection, the panels, the charts, the pad and the buttons.

import { api, askToken, clientId, readFragmentToken, setViewerCookies } from "./access.js";
import { Charts } from "./charts.js";
import { Connection, errorText } from "./connection.js";
import { EventLog } from "./eventlog.js";
import { Feedback } from "./feedback.js";
import { LinkStatus } from "./linkstatus.js";
import { Panels, norm3 } from "./panels.js";
import { setupPad } from "./pad.js";
import { Readouts } from "./readouts.js";
import { Results } from "./results.js";
import { blockedReason, nextAction, robotState } from "./robotstate.js";
import { viewerSrc } from "./viewdpr.js";
import { throttleView } from "./viewthrottle.js";

const $ = (sel) => document.querySelector(sel);
readFragmentToken();

const panels = new Panels();
const charts = new Charts(
  $("[data-testid=chart-force]"),
  $("[data-testid=chart-energy]"),
  $("[data-testid=chart-tracking]"),
  $("[data-testid=chart-freeze]"),
);
const readouts = new Readouts($("[data-testid=readouts]"));
const errorEl = $("[data-testid=last-error]");
const confirmEl = $("[data-testid=button-confirm]");
new Results(panels, $("[data-testid=run-summary]"));
const eventLog = new EventLog($("[data-testid=event-log]"), $("[data-testid=event-filter]"));
let holesShown = -1;
let generation = null;

function showError(ack) {
  errorEl.textContent = errorText(ack);
}

function renderHoles(n) {
  if (n === holesShown) return;
  holesShown = n;
  const box = $("[data-testid=holes]");
  box.replaceChildren();
  for (let i = 0; i < n; i++) {
    const b = document.createElement("button");
    b.textContent = String(i);
    b.dataset.testid = `place-hole-${i}`;
    b.addEventListener("click", () =>
      feedback.run("place_screw", { hole: i }, $("[data-testid=feedback-holes]"), `place in hole ${i}`),
    );
    box.append(b);
  }
}

// Who holds control (server.control): "you", another client (then "take control"), or nobody.
let role = null;

function showControl(control) {
  const owner = control?.owner ?? null;
  const el = $("[data-testid=control-owner]");
  const mine = owner === clientId();
  el.textContent = owner === null ? "control: free" : mine ? "control: you" : `control: ${owner}`;
  el.dataset.state = owner === null ? "free" : mine ? "mine" : "other";
  $("[data-testid=take-control]").hidden = !(role === "operator" && owner !== null && !mine);
}

$("[data-testid=take-control]").addEventListener("click", async () => {
  const res = await api("/api/control/take", { method: "POST" }).catch(() => null);
  if (res?.ok) {
    showControl(await res.json());
    errorEl.textContent = "";
  } else {
    const body = res ? await res.json().catch(() => ({})) : {};
    showError({ error: body });
  }
});

// A reset starts a new generation of the twin: old feedback goes, the log gets a separator.
function onGeneration(g) {
  if (typeof g !== "number" || g === generation) return;
  if (generation !== null) feedback.clearAll();
  generation = g;
  eventLog.setGeneration(g);
}

function renderRobotState(msg) {
  const st = robotState(msg);
  const badge = $("[data-testid=robot-state]");
  if (badge.dataset.state !== st.key) badge.dataset.state = st.key;
  const label = $("[data-testid=robot-state-label]");
  if (label.textContent !== st.label) label.textContent = st.label;
  const detail = $("[data-testid=robot-state-detail]");
  if (detail.textContent !== st.detail) detail.textContent = st.detail;
  const next = $("[data-testid=next-action]");
  const text = nextAction(msg);
  if (next.textContent !== text) next.textContent = text;
  panels.renderBlocked(blockedReason(msg));
  $("[data-testid=sim-pause]").disabled = Boolean(msg.paused);
  $("[data-testid=sim-resume]").disabled = !msg.paused;
  $("[data-testid=btn-couple]").classList.toggle(
    "wanted",
    msg.fsm_state === "S1" && msg.fsm_phase === "coupling",
  );
}

function onTelemetry(msg) {
  window.__cotwin = { last: msg, count: (window.__cotwin?.count ?? 0) + 1 };
  onGeneration(msg.generation);
  link.telemetry(msg);
  if (msg.control !== undefined) showControl(msg.control);
  panels.render(msg);
  renderRobotState(msg);
  const v3 = (v) => (Array.isArray(v) && v.length >= 3 ? v : [NaN, NaN, NaN]);
  const x = v3(msg.x);
  const xc = v3(msg.x_c);
  const dx = [0, 1, 2].map((i) => xc[i] - x[i]);
  charts.add(msg.sim_time_s, v3(msg.F_ext_T), norm3(msg.F_H), v3(msg.E), dx);
  readouts.render(msg);
  window.__cotwin.chartPoints = charts.points;
  window.__cotwin.chartRedraws = charts.redraws;
}

// The embedded 3D view; "?view=off" (or the hide button) leaves it out: a software-rendered
// WebGL scene is heavy for a small tablet, and the "open" link still opens it in its own tab.
let viewerUrl = null;
let viewerOn = new URLSearchParams(location.search).get("view") !== "off";
throttleView($("[data-testid=viewer]"));

function showViewer() {
  const frame = $("[data-testid=viewer]");
  const missing = $("[data-testid=viewer-missing]");
  const toggle = $("[data-testid=viewer-toggle]");
  toggle.textContent = viewerOn ? "hide" : "show";
  if (!viewerUrl || !viewerOn) {
    frame.hidden = true;
    frame.removeAttribute("src");
    missing.hidden = false;
    missing.textContent = viewerUrl ? "3D view hidden" : "3D view not running";
    return;
  }
  if (frame.getAttribute("src") !== viewerUrl) {
    setViewerCookies(); // viser's page and socket are proxied at /viewer: same token
    frame.src = viewerUrl;
  }
  frame.hidden = false;
  missing.hidden = true;
}

// viser runs on 127.0.0.1 only; the app proxies it (with the same access control) at /viewer/.
function setViewer(port) {
  viewerUrl = port ? viewerSrc("/viewer/") : null; // its resolution: viewdpr.js
  if (viewerUrl) $("[data-testid=viewer-link]").href = viewerUrl;
  showViewer();
}

$("[data-testid=viewer-toggle]").addEventListener("click", () => {
  viewerOn = !viewerOn;
  showViewer();
});

const conn = new Connection({
  onTelemetry,
  onEvent: (ev, msg) => {
    if (typeof msg?.generation === "number") onGeneration(msg.generation);
    eventLog.add(ev);
  },
  onAuthFailed: (reason) => {
    askToken(reason).then(() => conn.connect());
  },
  onHello: (hello) => {
    role = hello.role ?? null;
    const roleEl = $("[data-testid=role]");
    roleEl.textContent = role ?? "";
    roleEl.dataset.role = role ?? "";
    document.body.dataset.role = role ?? "";
    showControl(hello.control);
    setViewer(hello.viser_port);
    renderHoles(hello.n_holes ?? 0);
  },
  onStatus: (s) => link.status(s),
});
const feedback = new Feedback(conn);
const link = new LinkStatus($("[data-testid=connection]"), $("[data-testid=link-stats]"), conn);
conn.connect();
window.__cotwinConn = conn;
window.__cotwinCharts = charts; // the e2e tests read the zoom (uPlot scales)

function press(name, btn, args = { source: "gui" }) {
  btn.classList.add("flash");
  setTimeout(() => btn.classList.remove("flash"), 250);
  return feedback.run(name, args, confirmEl);
}

$("[data-testid=btn-go]").addEventListener("click", (e) => press("go", e.currentTarget));
$("[data-testid=btn-rest]").addEventListener("click", (e) => press("rest", e.currentTarget));
// Safety: the emergency stop trips the twin's estop reflex; Recover clears a latched reflex
// (any cause) and the robot resumes from where it stopped. Enabled by the panels while latched.
$("[data-testid=btn-estop]").addEventListener("click", (e) => press("estop", e.currentTarget));
$("[data-testid=btn-recover]").addEventListener("click", (e) => press("recover", e.currentTarget, {}));
// The paper's step 4, done by the simulated operator's hand (a remote user can also couple with
// the pad or the 3D drag handle).
$("[data-testid=btn-couple]").addEventListener("click", () =>
  feedback.run("couple", {}, $("[data-testid=feedback-couple]"), "couple"),
);

// Reset is destructive (the screws, the queue and the run's history go): it asks first.
const RESET_QUESTION = "Reset the twin? The screws, the queue and this run's history are cleared.";
const simFeedback = $("[data-testid=feedback-sim]");
for (const btn of document.querySelectorAll(".sim-controls [data-cmd]")) {
  btn.addEventListener("click", async () => {
    const name = btn.dataset.cmd;
    if (name === "reset" && !window.confirm(RESET_QUESTION)) {
      feedback.show(simFeedback, "reset cancelled", "done");
      return;
    }
    const ack = await feedback.run(name, {}, simFeedback, name);
    if (name === "reset" && ack.ok) feedback.clearAll();
  });
}
$("[data-testid=sim-speed]").addEventListener("change", (ev) => {
  const v = ev.target.value;
  feedback.run("speed", { factor: v === "max" ? "max" : Number(v) }, simFeedback, `speed ×${v}`);
});

// Recording the live twin (a run of scenario live-recording, opened on the Runs page).
const recBtn = $("[data-testid=btn-record]");
async function showRecording() {
  const st = await api("/api/recording").then((r) => (r.ok ? r.json() : null)).catch(() => null);
  recBtn.dataset.active = st?.active ? "true" : "false";
  recBtn.textContent = st?.active ? `■ Stop rec (run ${st.id}, ${st.samples} samples)` : "● Rec";
}
recBtn.addEventListener("click", async () => {
  const path = recBtn.dataset.active === "true" ? "/api/recording/stop" : "/api/recording/start";
  const res = await api(path, { method: "POST" });
  if (!res.ok) {
    const body = await res.json().catch(() => ({}));
    showError({ ok: false, error: { status: res.status, detail: body.detail } });
  }
  showRecording();
});
setInterval(showRecording, 2000);
showRecording();

const padFeedback = $("[data-testid=feedback-pad]");
setupPad($("[data-testid=pad]"), conn, (ack) =>
  feedback.show(padFeedback, `push refused: ${errorText(ack)}`, "refused"),
);

// The twin's recent events, so that a page opened mid-run shows what happened.
api("/api/state")
  .then((r) => (r.ok ? r.json() : {}))
  .then((st) => {
    onGeneration(st.generation);
    (st.events ?? []).forEach((ev) => eventLog.add(ev));
  })
  .catch(() => {});

// The 3D view's port also comes from /api/info (in case the hello was missed).
api("/api/info")
  .then((r) => (r.ok ? r.json() : Promise.reject(new Error(String(r.status)))))
  .then((info) => {
    setViewer(info.viser_port);
    renderHoles(info.n_holes ?? 0);
  })
  .catch(() => {});
