// Feedback where the operator acted: each command shows, next to the control that sent it,
// "pending" while in flight, then "done" or "refused" with the server's reason, and clears
// itself after HOLD_MS (and on a reset).
//
// Outcomes, each linked to its command by the command's cmd_id (server.outcomes), never by
// timing or by the words of a message:
// - refused by the server: the ack's error (HTTP-style {status, detail}), e.g. a 409 conflict;
// - ignored by the twin's FSM (GO with no screw detected, REST at rest): the ack's result says
//   `outcome: "ignored"` with the FSM's reason (the server waits for the twin's decision, whose
//   `ignored` event carries the same cmd_id); paused (or a decision later than the server
//   waits), the ack says "queued": the line says so, and the decision comes later as that
//   event (./connection.js keeps the command until then, across a reconnect too);
// - the socket dropped before the answer: "connection lost", then, once it is open again, the
//   outcome the server recorded (done / refused), or, if the command never arrived, its one
//   retry's answer, or "not sent" (./connection.js); an answer only late is asked for the same
//   way ("asked back"), as is a GO/REST waiting for the twin now and then;
// - not sent: the socket was down and the REST fallback could not reach the server either.

import { errorText } from "./connection.js";

const HOLD_MS = 6000;

export class Feedback {
  constructor(conn) {
    this.conn = conn;
    this.shown = new Map(); // element -> timer
  }

  show(el, text, outcome) {
    if (!el) return;
    el.textContent = text;
    el.dataset.outcome = outcome;
    el.className = `feedback ${outcome}`;
    clearTimeout(this.shown.get(el));
    // pending lines stay until their outcome (no timer), but a reset clears them too
    this.shown.set(el, outcome === "pending" ? undefined : setTimeout(() => this.clear(el), HOLD_MS));
  }

  clear(el) {
    clearTimeout(this.shown.get(el));
    this.shown.delete(el);
    delete el.dataset.keep;
    el.textContent = "";
    el.dataset.outcome = "";
    el.className = "feedback";
  }

  // A reset (a new generation): old lines go, but not the outcome of a command asked back
  // after a reconnect (the new server's first frame may come after that answer).
  clearAll() {
    for (const el of [...this.shown.keys()]) if (!el.dataset.keep) this.clear(el);
  }

  // Send `name` with `args`; show its progress and outcome in `el` as `label`. Returns the ack.
  // Once a newer command has taken `el` over, this one's progress and outcome are not written
  // there (a GO/REST may wait long for a paused twin, or for a reconnect).
  async run(name, args, el, label = name.toUpperCase()) {
    const offline = this.conn.status !== "open";
    let cmdId = null;
    const onSent = (id) => {
      cmdId = id;
      if (el) el.dataset.cmdId = id; // which command the feedback is about
    };
    const mine = () => !el || cmdId === null || el.dataset.cmdId === cmdId;
    const say = (text, outcome) => {
      if (mine()) this.show(el, text, outcome);
    };
    this.show(el, `${label} … ${offline ? "sending over REST" : "sending"}`, "pending");
    const onLost = () => say(`${label}: connection lost before the answer; asking its outcome once reconnected`, "pending");
    const onQueued = () => say(`${label}: queued; the robot decides at its next tick`, "pending");
    let ack;
    try {
      ack = await this.conn.command(name, args, { onLost, onSent, onQueued });
    } catch (e) {
      const why = String(e?.message ?? e);
      if (why === "not sent") {
        say(`${label} not sent: the server never got it (checked after reconnecting)`, "unsent");
      } else if (why === "no answer" || why === "outcome unknown") {
        say(`${label}: ${why}; outcome unknown (see the event log)`, "unknown");
      } else if (e instanceof TypeError) {
        // fetch() of the REST fallback failed: nothing reached the server
        say(`${label} not sent: disconnected (the server is unreachable)`, "unsent");
      } else {
        say(`${label} not sent: ${why}`, "unsent");
      }
      return { ok: false, error: { message: why } };
    }
    const lost = ack.lost !== false;
    const note = ack.retried
      ? lost ? " (sent again after reconnecting)" : " (sent again: the server had no record of it)"
      : ack.recovered
        ? lost ? " (after reconnecting)" : " (asked back)"
        : "";
    if (note && el && mine()) el.dataset.keep = "1"; // until its own timer, not the next reset
    if (!ack.ok) {
      say(`${label} refused: ${errorText(ack)}${note}`, "refused");
      return ack;
    }
    const r = ack.result ?? {};
    if (r.outcome === "ignored") {
      say(`${label} refused: ${r.reason}${note}`, "refused");
      return { ok: false, error: { message: r.reason }, result: r };
    }
    const res = typeof r.result === "string" ? ` (${r.result})` : "";
    say(`${label}: ${r.confirmed ?? name} ✓ done${res}${note}`, "done");
    return ack;
  }
}
