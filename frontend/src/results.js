// Per-screw results and the run summary, as the twin measures them at every 1 kHz tick of a
// drive (GET /api/screws/results, sim.screw_results): peak ‖F_ext^T‖ raw and filtered (the
// controller's low-pass at `filter_hz`) [N], time to seat [s, sim time], final depth [mm],
// cam-outs, outcome. Polled once a second.

import { api } from "./access.js";
import { fmt } from "./panels.js";

const POLL_MS = 1000;

export function resultText(r) {
  if (!r || r.outcome === "placed") return "";
  const parts = [
    `peak ${fmt(r.peak_force_raw_n, 1)} N raw / ${fmt(r.peak_force_filtered_n, 1)} N filtered` +
      (r.filter_hz ? ` (${fmt(r.filter_hz, 0)} Hz)` : ""),
    `depth ${fmt(r.depth_mm, 1)} mm`,
  ];
  if (r.time_to_seat_s !== null) parts.push(`seated in ${fmt(r.time_to_seat_s, 2)} s`);
  parts.push(`${r.cam_outs} cam-out${r.cam_outs === 1 ? "" : "s"}`);
  return `${r.outcome}: ${parts.join(" · ")}`;
}

export function summaryText(s) {
  return (
    `run done: ${s.seated}/${s.placed} seated, ${s.failed} failed · ` +
    `mean time to seat ${fmt(s.mean_time_to_seat_s, 2)} s · ` +
    `max peak ${fmt(s.max_peak_force_raw_n, 1)} N · ${s.cam_outs} cam-outs · ` +
    `span ${fmt(s.span_s, 1)} s`
  );
}

export class Results {
  constructor(panels, summaryEl) {
    this.panels = panels;
    this.summaryEl = summaryEl;
    setInterval(() => this.poll(), POLL_MS);
    this.poll();
  }

  async poll() {
    const r = await api("/api/screws/results").catch(() => null);
    if (!r?.ok) return;
    const body = await r.json().catch(() => null);
    if (!body) return;
    this.panels.results = Object.fromEntries(
      body.screws.map((s) => [s.id, { ...s, filter_hz: body.filter_hz }]),
    );
    window.__cotwinResults = body;
    const s = body.summary;
    this.summaryEl.hidden = !s.done;
    const text = s.done ? summaryText(s) : "";
    if (this.summaryEl.textContent !== text) this.summaryEl.textContent = text;
  }
}
