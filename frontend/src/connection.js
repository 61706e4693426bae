// The link to the server: one WebSocket (telemetry in, commands out) that reconnects by
// itself with a capped back-off, and a REST fallback for commands while it is down.
//
// Messages in: {type: "hello" | "telemetry" | "event" | "ack" | "pong" | "error" | "run", ...}
// (the types in ./protocol.js SERVER_MESSAGES).
// Commands out: {type: "command", id, cmd_id, name, args} -> the server answers {type: "ack",
// id, cmd_id, ok, result | error}; command() returns a Promise of that ack. Every command has a
// cmd_id (this tab's id + a counter; REST: the X-Cotwin-Cmd-Id header), the server's
// idempotency key (server.outcomes): a command in flight when the socket drops is not given up:
// once the socket is open again the page asks GET /api/commands/{cmd_id}; known, its recorded
// outcome is the answer (`recovered`); unknown (it never arrived), it is sent once more with the
// same cmd_id (the server runs it at most once); unknown again: "not sent".
//
// A GO/REST that the twin has not decided yet (its ack or its recorded outcome says `queued`: a
// paused twin, or a decision later than the server waits) is kept until the twin's `fsm` /
// `ignored` event with its cmd_id comes on the socket (it may come before the ack: such events
// are remembered); if the socket drops first, its outcome is asked again at the next open, as
// for any command in flight (its server may have stopped before its twin decided: then the new
// server has no record of it and it is sent once more). command() resolves with the final
// answer only; `onQueued()` says when it waits for the twin.
//
// Access: the socket carries ?token= and ?client= (./access.js); a refusal (close code 1008,
// no or a wrong token) stops the reconnecting and calls onAuthFailed(reason), as does a 401
// on the REST fallback.

import { askOutcome, authHeaders, clientId, token } from "./access.js";
import { COMMANDS } from "./protocol.js";

// The REST route of each command, from the generated protocol table (./protocol.js, built from
// the server's models; a test checks it against GET /api/schema/ws).
const REST_ROUTES = Object.fromEntries(
  Object.entries(COMMANDS).map(([name, c]) => [name, [c.method, c.path]]),
);
const ANSWER_MS = 10000; // an open socket that does not answer a command in this long
const ORPHAN_MS = 180000; // a command in flight when the socket dropped waits this long for it
const ASK_AGAIN_MS = 2000; // an open socket: ask a command's outcome again this often
// A GO/REST waiting for the twin is also asked for this often: its decision event may have gone
// out before this socket opened (a REST fallback), or been lost on the way. (A reset decides it
// too: the new twin's first events ignore the presses the old one had not decided.)
const RECHECK_MS = 5000;
// An open socket silent this long is pinged (a paused twin publishes no telemetry): the pong
// keeps it open; silent for SILENT_MS (a frozen server answers nothing) it is dropped.
const PING_AFTER_MS = 1500;
const SILENT_MS = 4000;
const DECISIONS_KEPT = 64; // twin decisions (by cmd_id) remembered for an ack that comes later
// What a GO/REST's outcome is while the twin has not decided it (server.outcomes)
const UNDECIDED = new Set(["pending", "queued"]);

// The ack of a command, rebuilt from its recorded outcome (GET /api/commands/{cmd_id}).
// `lost`: whether the socket dropped before the answer (else the answer was only late).
export function ackFromOutcome(out, lost) {
  const common = { type: "ack", cmd_id: out.cmd_id, name: out.command, recovered: true, lost };
  if (out.status === "refused" || out.status === "error") {
    return { ...common, ok: false, error: { status: out.http_status, detail: out.detail ?? [] } };
  }
  const result = {
    ...(out.result ?? { command: out.command }),
    cmd_id: out.cmd_id,
    outcome: out.status,
    reason: out.reason,
    event_seq: out.event_seq,
  };
  return { ...common, ok: true, result, previousServer: Boolean(out.previous_server) };
}

export class Connection {
  constructor({ onTelemetry, onEvent, onStatus, onHello, onAuthFailed }) {
    this.onAuthFailed = onAuthFailed;
    this.onTelemetry = onTelemetry;
    this.onEvent = onEvent;
    this.onStatus = onStatus;
    this.onHello = onHello;
    this.ws = null;
    this.nextId = 1;
    this.answerMs = ANSWER_MS; // how long an open socket may take to answer a command
    this.pending = new Map(); // ws message id -> the command awaiting its ack
    this.orphans = []; // commands in flight when the socket dropped
    this.undecided = new Map(); // cmd_id -> a GO/REST run but not decided yet by the twin
    this.decisions = new Map(); // cmd_id -> the twin's fsm/ignored event (the last few)
    this.cmdPrefix = `${clientId()}-${Date.now().toString(36)}`.slice(0, 48);
    this.backoffMs = 250;
    this.status = "connecting";
    this.lastMessageAt = 0;
    this.rateCount = 0;
    this.rate = 0;
    this.lastCheck = performance.now();
    setInterval(() => {
      this.rate = this.rateCount;
      this.rateCount = 0;
      const now = performance.now();
      // This timer itself ran late: the page was busy (e.g. the 3D view loading), so the
      // silence says nothing about the socket.
      const busy = now - this.lastCheck > 1500;
      this.lastCheck = now;
      if (this.status !== "open" || !this.ws) return;
      const silent = now - this.lastMessageAt;
      // Nothing for SILENT_MS on an "open" socket, pings included: treat it as dead and reconnect
      // (a frozen server never completes the close handshake: drop the socket now).
      if (!busy && silent > SILENT_MS) this.drop(this.ws, 1006);
      else if (silent > PING_AFTER_MS) this.ping();
    }, 1000);
  }

  url() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const q = `token=${encodeURIComponent(token())}&client=${encodeURIComponent(clientId())}`;
    return `${proto}//${location.host}/ws?${q}`;
  }

  // Whether the socket is open now.
  isOpen() {
    return this.ws?.readyState === WebSocket.OPEN;
  }

  ping() {
    if (this.isOpen()) this.ws.send(JSON.stringify({ type: "ping", t: Date.now() }));
  }

  setStatus(s) {
    this.status = s;
    this.onStatus?.(s);
  }

  connect() {
    if (!token()) {
      this.setStatus("unauthorised");
      this.onAuthFailed?.("enter the operator or viewer token");
      return;
    }
    this.setStatus(this.status === "open" ? "reconnecting" : this.status);
    let ws;
    try {
      ws = new WebSocket(this.url());
    } catch (e) {
      this.scheduleReconnect();
      return;
    }
    this.ws = ws;
    ws.onopen = () => {
      this.backoffMs = 250;
      this.lastMessageAt = performance.now();
      this.setStatus("open");
      this.settleOrphans();
    };
    ws.onmessage = (ev) => this.handle(ev.data);
    ws.onclose = (ev) => this.drop(ws, ev.code, ev.reason);
    ws.onerror = () => ws.close();
  }

  // The socket `ws` is gone (closed, or silent for too long): its commands in flight wait for
  // the next open to learn their outcome; reconnect (unless the token was refused).
  drop(ws, code, reason) {
    if (this.ws !== ws) return;
    this.ws = null;
    ws.onmessage = null;
    if (ws.readyState === WebSocket.OPEN || ws.readyState === WebSocket.CONNECTING) ws.close();
    for (const [, p] of this.pending) this.orphan(p);
    this.pending.clear();
    // the twin's decision on these would have come on that socket: ask for it at the next open
    for (const [, cmd] of this.undecided) this.orphan(cmd);
    this.undecided.clear();
    if (code === 1008) {
      this.setStatus("unauthorised");
      this.onAuthFailed?.(reason || "the server refused the token");
      return;
    }
    this.setStatus("reconnecting");
    this.scheduleReconnect();
  }

  scheduleReconnect() {
    const delay = this.backoffMs;
    this.backoffMs = Math.min(this.backoffMs * 2, 4000);
    setTimeout(() => this.connect(), delay);
  }

  handle(text) {
    let msg;
    try {
      msg = JSON.parse(text);
    } catch {
      return;
    }
    this.lastMessageAt = performance.now();
    switch (msg.type) {
      case "telemetry":
        this.rateCount += 1;
        this.onTelemetry?.(msg);
        break;
      case "event":
        this.noteDecision(msg.event);
        this.onEvent?.(msg.event, msg);
        break;
      case "hello":
        this.onHello?.(msg);
        break;
      case "ack": {
        const p = this.pending.get(msg.id);
        if (p) {
          this.pending.delete(msg.id);
          clearTimeout(p.timer);
          this.settle(p, msg);
        }
        break;
      }
      default:
        break;
    }
  }

  // A command's answer `ack`: final, or (a GO/REST the twin has not decided) kept until the
  // twin's decision comes.
  settle(cmd, ack) {
    const r = ack.ok ? ack.result : null;
    if (!r || !UNDECIDED.has(r.outcome) || !cmd.cmdId) {
      cmd.resolve(ack);
      return;
    }
    clearTimeout(cmd.timer);
    cmd.ack = ack;
    cmd.deadline = undefined; // its server knows it: a later drop starts a new ORPHAN_MS
    const ev = this.decisions.get(cmd.cmdId);
    if (ev) {
      this.decide(cmd, ev);
      return;
    }
    this.undecided.set(cmd.cmdId, cmd);
    cmd.epoch = (cmd.epoch ?? 0) + 1; // a recheck of an earlier stay here is stale
    cmd.timer = setTimeout(() => this.recheck(cmd), RECHECK_MS);
    cmd.onQueued?.();
  }

  // A GO/REST still waiting for the twin: what does its server say now? Decided: that answer.
  // Unknown to the server this socket talks to (it forgot it): outcome unknown. Else: later.
  async recheck(cmd) {
    if (this.undecided.get(cmd.cmdId) !== cmd) return;
    const ws = this.ws;
    const epoch = cmd.epoch;
    const res = await askOutcome(cmd.cmdId).catch(() => null);
    const out = res?.ok ? await res.json().catch(() => null) : null;
    // decided, or its socket dropped (and it may be waiting here again, rechecked anew), meanwhile
    if (this.undecided.get(cmd.cmdId) !== cmd || cmd.epoch !== epoch) return;
    if (out && !UNDECIDED.has(out.status)) {
      this.undecided.delete(cmd.cmdId);
      cmd.resolve({ ...ackFromOutcome(out, cmd.lost), decided: true });
    } else if (res?.status === 404 && ws === this.ws) {
      this.undecided.delete(cmd.cmdId);
      cmd.reject(new Error("outcome unknown"));
    } else {
      cmd.timer = setTimeout(() => this.recheck(cmd), RECHECK_MS);
    }
  }

  // A twin event: the fsm/ignored event that decides a GO/REST names its cmd_id.
  noteDecision(ev) {
    const cid = ev?.cmd_id;
    if (typeof cid !== "string" || (ev.kind !== "fsm" && ev.kind !== "ignored")) return;
    const cmd = this.undecided.get(cid);
    if (cmd) {
      this.undecided.delete(cid);
      this.decide(cmd, ev);
      return;
    }
    this.decisions.set(cid, ev); // its ack (or recorded outcome) has not come yet
    if (this.decisions.size > DECISIONS_KEPT) this.decisions.delete(this.decisions.keys().next().value);
  }

  // `cmd`'s answer from the twin's decision event `ev` (an fsm or ignored event).
  decide(cmd, ev) {
    clearTimeout(cmd.timer);
    this.decisions.delete(cmd.cmdId);
    const ignored = ev.kind === "ignored";
    const result = {
      ...(cmd.ack?.result ?? { command: cmd.name }),
      cmd_id: cmd.cmdId,
      outcome: ignored ? "ignored" : "accepted",
      reason: ignored ? (ev.cause ?? ev.message ?? null) : null,
      event_seq: typeof ev.seq === "number" ? ev.seq : null,
    };
    cmd.resolve({ ...(cmd.ack ?? { type: "ack", cmd_id: cmd.cmdId, ok: true }), ok: true, result, decided: true });
  }

  newCmdId() {
    return `${this.cmdPrefix}-${this.nextId++}`;
  }

  // Send a command; resolves with {ok, result | error}. Falls back to REST when offline.
  // `onSent(cmd_id)` is called at once; `onLost()` if the socket drops before the answer (the
  // outcome is asked later).
  command(name, args = {}, { onLost, onSent, onQueued } = {}) {
    const cmdId = this.newCmdId();
    onSent?.(cmdId);
    if (this.isOpen()) {
      return new Promise((resolve, reject) => {
        this.send({ name, args, cmdId, resolve, reject, onLost, onQueued, retried: false, lost: false });
      });
    }
    return this.rest(name, args, cmdId, { onLost, onQueued });
  }

  send(cmd) {
    const id = this.nextId++;
    this.pending.set(id, cmd);
    cmd.timer = setTimeout(() => {
      if (!this.pending.delete(id)) return;
      if (!cmd.cmdId) {
        cmd.reject(new Error("no answer"));
        return;
      }
      // a slow server (a loaded machine): its outcome is known by its cmd_id, ask for it
      this.orphan(cmd, false);
      this.askAgain();
    }, this.answerMs);
    this.ws.send(JSON.stringify({ type: "command", id, cmd_id: cmd.cmdId, name: cmd.name, args: cmd.args }));
  }

  // A command whose answer did not come (`lost`: the socket dropped; else late): kept, and
  // its outcome asked by its cmd_id, until ORPHAN_MS after it was first orphaned.
  orphan(cmd, lost = true) {
    clearTimeout(cmd.timer);
    cmd.deadline ??= Date.now() + ORPHAN_MS;
    cmd.timer = setTimeout(() => {
      this.orphans = this.orphans.filter((c) => c !== cmd);
      cmd.expired = true; // (a question about it still under way drops its answer)
      cmd.reject(new Error("outcome unknown"));
    }, Math.max(0, cmd.deadline - Date.now()));
    this.orphans.push(cmd);
    if (lost) {
      cmd.lost = true;
      cmd.onLost?.();
    }
  }

  askAgain() {
    clearTimeout(this.askTimer);
    this.askTimer = setTimeout(() => {
      if (this.orphans.length && this.isOpen()) this.settleOrphans();
    }, ASK_AGAIN_MS);
  }

  // The socket is open again (or a command's answer is late): what became of each command
  // that was in flight? Anything short of an answer (no reply, the socket dropped or dropped
  // and opened again meanwhile, the command still running or waiting for the twin) keeps it:
  // asked again in ASK_AGAIN_MS on an open socket, else at the next open.
  async settleOrphans() {
    const orphans = this.orphans;
    this.orphans = [];
    for (const cmd of orphans) {
      if (cmd.expired) continue; // given up while an earlier one was asked
      clearTimeout(cmd.timer);
      const res = await askOutcome(cmd.cmdId).catch(() => null);
      const open = this.isOpen(); // now
      const out = res?.ok ? await res.json().catch(() => null) : null;
      if (out && !UNDECIDED.has(out.status)) {
        cmd.resolve(ackFromOutcome(out, cmd.lost));
      } else if (out?.status === "queued" && open) {
        this.settle(cmd, ackFromOutcome(out, cmd.lost)); // its decision comes on this socket
      } else if (res?.status === 404 && open && !cmd.retried) {
        cmd.retried = true; // it never arrived: once more, with the same cmd_id
        const inner = cmd.resolve;
        cmd.resolve = (ack) => inner({ ...ack, retried: true, lost: cmd.lost });
        this.send(cmd);
      } else if (res?.status === 404 && open) {
        cmd.reject(new Error("not sent"));
      } else {
        this.orphan(cmd, !open);
        if (open) this.askAgain();
      }
    }
  }

  // A command over REST (the socket is down). A GO/REST the twin has not decided yet is kept
  // like one sent on the socket: its decision is asked for at the next open.
  async rest(name, args, cmdId = this.newCmdId(), { onLost, onQueued } = {}) {
    const route = REST_ROUTES[name];
    if (!route) return { ok: false, error: { detail: [{ msg: `unknown command ${name}` }] } };
    const [method, path] = route;
    const res = await fetch(path, {
      method,
      headers: { "Content-Type": "application/json", "X-Cotwin-Cmd-Id": cmdId, ...authHeaders() },
      body: method === "GET" ? undefined : JSON.stringify(args),
    });
    const body = await res.json().catch(() => ({}));
    if (res.status === 401) this.onAuthFailed?.(errorText({ error: body }));
    if (!res.ok) return { ok: false, error: { status: res.status, ...body } };
    const ack = { type: "ack", cmd_id: cmdId, ok: true, result: body };
    if (!UNDECIDED.has(body?.outcome)) return ack;
    return new Promise((resolve, reject) => {
      const cmd = { name, args, cmdId, resolve, reject, onLost, onQueued, retried: false, lost: false };
      if (this.isOpen()) {
        this.settle(cmd, ack);
        return;
      }
      cmd.ack = ack;
      cmd.lost = true; // its decision is learnt once the socket is open again
      onQueued?.();
      this.orphan(cmd, false);
    });
  }
}

export function errorText(ack) {
  const d = ack?.error?.detail;
  if (Array.isArray(d) && d.length) {
    return d
      .map((e) => {
        const loc = (e.loc || []).join(".");
        return loc ? `${loc}: ${e.msg}` : e.msg;
      })
      .join("; ");
  }
  return ack?.error?.message || String(ack?.error || "failed");
}
