// Renders the telemetry into the page: FSM state, current screw, screw queue with detection
// status, drill, wrench read-outs. Pure DOM updates, only when a value changed.

const $ = (sel) => document.querySelector(sel);

const FSM_NAMES = {
  IDLE: "waiting",
  S1: "go to screw",
  S2: "insert screw",
  S3: "go rest",
};

export function norm3(v) {
  if (!Array.isArray(v) || v.length < 3) return NaN;
  return Math.hypot(v[0], v[1], v[2]);
}

export function fmt(x, digits = 1) {
  return typeof x === "number" && Number.isFinite(x) ? x.toFixed(digits) : "–";
}

function setText(el, text) {
  if (el && el.textContent !== text) el.textContent = text;
}

function setAttr(el, name, value) {
  if (el && el.getAttribute(name) !== value) el.setAttribute(name, value);
}

function fsmParts(msg) {
  const raw = String(msg.fsm_state ?? "–");
  const [state, phaseFromState] = raw.split("/");
  const phase = msg.fsm_phase ?? msg.phase ?? phaseFromState ?? "";
  return { state, phase };
}

function screwLabel(s) {
  const id = s.id ?? s.hole ?? "?";
  const hole = s.hole !== undefined ? ` (hole ${s.hole})` : "";
  return `screw ${id}${hole}`;
}

function poseText(p) {
  const v = Array.isArray(p) ? p : p?.p ?? p?.position;
  if (!Array.isArray(v) || v.length < 3) return "";
  return `at (${v.slice(0, 3).map((x) => (x * 1000).toFixed(0)).join(", ")}) mm`;
}

export function currentScrew(msg) {
  const c = msg.current_screw;
  if (c === null || c === undefined) return "none";
  if (typeof c === "object") return screwLabel(c);
  return `screw ${c}`;
}

// Detection status line from the vision block: hold countdown, "remove your hand", detected.
export function detectionText(vision) {
  if (!vision || typeof vision !== "object") return { text: "", cls: "" };
  const hold = vision.hold_remaining_s ?? vision.hold_countdown_s ?? vision.countdown_s;
  if (vision.message) {
    const cls = /remove/i.test(vision.message) ? "remove" : hold ? "hold" : "";
    return { text: vision.message, cls };
  }
  if (typeof hold === "number" && hold > 0) {
    return { text: `hold the screw still: ${hold.toFixed(1)} s`, cls: "hold" };
  }
  if (vision.remove_hand || vision.status === "remove_hand") {
    return { text: "screw detected: remove your hand", cls: "remove" };
  }
  if (vision.status) return { text: String(vision.status).replaceAll("_", " "), cls: "" };
  return { text: "", cls: "" };
}

export class Panels {
  constructor() {
    this.el = {
      fsm: $("[data-testid=fsm-state]"),
      phase: $("[data-testid=fsm-phase]"),
      current: $("[data-testid=current-screw]"),
      drill: $("[data-testid=drill-state]"),
      queue: $("[data-testid=screw-queue]"),
      detection: $("[data-testid=detection-status]"),
      time: $("[data-testid=sim-time]"),
      rtf: $("[data-testid=rtf]"),
      fault: $("[data-testid=fault]"),
      ftz: $("[data-testid=ft-z]"),
      fh: $("[data-testid=fh]"),
      energy: $("[data-testid=energy]"),
      log: $("[data-testid=event-log]"),
    };
    this.lastQueue = "";
  }

  render(msg) {
    const e = this.el;
    const { state, phase } = fsmParts(msg);
    setText(e.fsm, state);
    setAttr(e.fsm, "data-state", state);
    setText(e.phase, [FSM_NAMES[state], phase].filter(Boolean).join(" · "));
    setText(e.current, currentScrew(msg));
    setText(e.time, fmt(msg.sim_time_s, 2));
    setText(e.rtf, msg.paused ? "paused" : fmt(msg.rtf, 2));
    const fault = msg.fault ? String(msg.fault.message ?? msg.fault.reason ?? msg.fault) : "";
    e.fault.hidden = !fault;
    setText(e.fault, fault ? `FAULT: ${fault}` : "");
    const d = msg.drill ?? {};
    const drill =
      typeof d === "object"
        ? `${d.on ? "on" : "off"}${d.speed_rad_s !== undefined ? ` · ${fmt(d.speed_rad_s, 0)} rad/s` : ""}${d.clutch_slipping ? " · clutch slips" : ""}`
        : String(d);
    setText(e.drill, drill);
    const fT = msg.F_ext_T ?? [];
    setText(e.ftz, fmt(fT[2]));
    setText(e.fh, fmt(norm3(msg.F_H)));
    setText(e.energy, fmt(typeof msg.E === "number" ? msg.E : norm3(msg.E), 3));
    const det = detectionText(msg.vision);
    setText(e.detection, det.text);
    e.detection.className = `detection ${det.cls}`;
    this.renderQueue(msg.screws ?? []);
  }

  renderQueue(screws) {
    const key = JSON.stringify(screws);
    if (key === this.lastQueue) return;
    this.lastQueue = key;
    const ol = this.el.queue;
    ol.replaceChildren();
    if (!screws.length) {
      const li = document.createElement("li");
      li.className = "empty";
      li.textContent = "no screw yet: place one in a hole";
      ol.append(li);
      return;
    }
    screws.forEach((s, i) => {
      const li = document.createElement("li");
      li.dataset.testid = "screw-item";
      li.dataset.status = s.status ?? "";
      if (s.head || i === 0) li.classList.add("head");
      const status = String(s.status ?? (s.detected ? "detected" : "waiting")).replaceAll("_", " ");
      const hold = s.hold_remaining_s;
      const extra = typeof hold === "number" && hold > 0 ? ` · hold ${hold.toFixed(1)} s` : "";
      li.textContent = `${screwLabel(s)}: ${status}${extra}`;
      const pose = poseText(s.detected_pose ?? s.pose);
      if (pose) {
        const span = document.createElement("span");
        span.className = "pose";
        span.textContent = `detected ${pose}`;
        li.append(span);
      }
      ol.append(li);
    });
  }

  logEvent(ev) {
    const li = document.createElement("li");
    const t = typeof ev.t === "number" ? ev.t : ev.sim_time_s;
    const kind = ev.kind ?? ev.type ?? "event";
    const text = ev.message ?? ev.text ?? ev.detail ?? JSON.stringify(ev);
    li.textContent = `${fmt(t, 3)} s  ${kind}: ${typeof text === "string" ? text : JSON.stringify(text)}`;
    this.el.log.prepend(li);
    while (this.el.log.children.length > 200) this.el.log.lastChild.remove();
  }
}
