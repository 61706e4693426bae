// The Runs page: start a run or a sweep, list and filter runs (progress polled while any is
// queued or running), open one (summary, its recorded F_ext^T z and |F_H| from the store,
// downloads, a replay in 3D with a time slider), compare several on one plot (Fig. 6 as a
// page), a sweep's table. REST: /api/runs, /api/sweeps, /api/scenarios
// (server/api/scripted_runs.py), /api/runs/{id}/replay (server/api/replay.py); the replay
// itself is viser's page at /replay/ (its slider, Play and speed are in viser's panel).

import uPlot from "/vendor/uplot/uPlot.esm.js";
import { api, askToken, readFragmentToken, setViewerCookies, token } from "/src/access.js";
import { viewerSrc } from "/src/viewdpr.js";

const $ = (sel) => document.querySelector(`[data-testid=${sel}]`);
const COLORS = ["#4fc3f7", "#ffb74d", "#81c784", "#e57373", "#ba68c8", "#fff176"];
const selected = new Set();
let sweepId = null;

async function call(path, options) {
  for (;;) {
    const res = await api(path, options);
    if (res.status !== 401) return res;
    await askToken("this page needs a token (viewer to look, operator to start runs)");
  }
}

async function json(path, options) {
  const res = await call(path, options);
  const body = await res.json().catch(() => ({}));
  if (!res.ok) {
    const d = body.detail;
    const first = Array.isArray(d) ? d[0] : { msg: String(d), loc: [] };
    const loc = (first.loc || []).filter((x) => x !== "body").join(".");
    throw new Error(`${res.status}: ${loc ? loc + ": " : ""}${first.msg}`);
  }
  return body;
}

function parseLines(text, split) {
  const out = {};
  for (const line of text.split("\n").map((l) => l.trim()).filter(Boolean)) {
    const i = line.indexOf("=");
    if (i < 1) throw new Error(`expected KEY=VALUE, got "${line}"`);
    const key = line.slice(0, i).trim();
    const raw = line.slice(i + 1).trim();
    out[key] = split ? raw.split(",").map((v) => scalar(v.trim())) : scalar(raw);
  }
  return out;
}

function scalar(text) {
  try {
    const v = JSON.parse(text);
    return typeof v === "object" ? text : v;
  } catch {
    return text;
  }
}

async function submit(ev) {
  ev.preventDefault();
  const form = ev.target;
  const action = ev.submitter?.value || "run";
  const out = $("form-result");
  out.dataset.ok = "";
  out.textContent = "sending…";
  try {
    const body = {
      scenario: form.scenario.value,
      controller: form.controller.value || null,
      seed: Number(form.seed.value || 0),
      tags: form.tags.value.split(",").map((t) => t.trim()).filter(Boolean),
      overrides: parseLines(form.overrides.value, false),
      record_hz: 100, // the page plots and exports what was recorded
    };
    if (action === "sweep") {
      body.grid = parseLines(form.grid.value, true);
      body.executor = form.executor.value;
      const r = await json("/api/sweeps", { method: "POST", body: JSON.stringify(body), headers: { "Content-Type": "application/json" } });
      out.textContent = `sweep ${r.id} queued: ${r.runs.length} runs`;
      sweepId = r.id;
    } else {
      const r = await json("/api/runs", { method: "POST", body: JSON.stringify(body), headers: { "Content-Type": "application/json" } });
      out.textContent = `run ${r.id} ${r.status}`;
    }
    out.dataset.ok = "true";
    refresh();
  } catch (err) {
    out.dataset.ok = "false";
    out.textContent = `refused: ${err.message}`;
  }
}

function fmt(v, digits = 1) {
  return typeof v === "number" && Number.isFinite(v) ? v.toFixed(digits) : "–";
}

// a running scripted run: its estimated progress and the sim time done (from its worker)
function running(r) {
  if (r.status !== "running" || r.scenario === "live" || !r.sim_time_s) return "";
  const pct = r.progress > 0 ? ` ${Math.round(r.progress * 100)} % (est.),` : "";
  return `${pct} ${r.sim_time_s.toFixed(1)} s sim`;
}

function renderRuns(rows) {
  const body = $("runs-table").querySelector("tbody");
  body.replaceChildren(
    ...rows.map((r) => {
      const tr = document.createElement("tr");
      tr.dataset.status = r.status;
      tr.dataset.runId = r.id;
      const s = r.summary || {};
      const check = r.scenario === "live" ? "" : `<input type="checkbox" data-testid="pick-${r.id}" ${selected.has(r.id) ? "checked" : ""}>`;
      tr.innerHTML = `<td>${check}</td><td>${r.id}</td><td>${r.scenario}</td><td>${r.controller ?? ""}</td>
        <td>${Object.entries(r.overrides || {}).map(([k, v]) => `${k}=${v}`).join(" ")}</td><td>${r.seed ?? ""}</td>
        <td data-testid="status-${r.id}">${r.status}${running(r)}${r.error ? `: ${r.error}` : ""}</td>
        <td>${fmt(s.peak_force_z_raw_n)} / ${fmt(s.peak_force_z_n)}</td><td>${fmt(r.wall_time_s)}</td>
        <td>${r.scenario === "live" ? "" : `<button data-testid="open-${r.id}">open</button>`}
        ${r.scenario !== "live" && ["queued", "running"].includes(r.status) ? `<button data-testid="cancel-${r.id}">cancel</button>` : ""}</td>`;
      return tr;
    }),
  );
}

async function refresh() {
  const q = new URLSearchParams();
  if ($("q-scenario").value) q.set("scenario", $("q-scenario").value);
  if ($("q-status").value) q.set("status", $("q-status").value);
  if ($("q-tag").value) q.set("tag", $("q-tag").value);
  q.set("limit", "100");
  try {
    const rows = await json(`/api/runs?${q}`);
    renderRuns(rows);
    $("runs-status").textContent = `${rows.length} runs · ${new Date().toLocaleTimeString()}`;
    if (sweepId !== null) await showSweep(sweepId);
    const busy = rows.some((r) => r.status === "queued" || r.status === "running");
    setTimeout(refresh, busy ? 1000 : 5000);
  } catch (err) {
    $("runs-status").textContent = `list failed: ${err.message}`;
    setTimeout(refresh, 5000);
  }
}

async function showSweep(id) {
  const sw = await json(`/api/sweeps/${id}`);
  $("sweep-panel").hidden = false;
  $("sweep-id").textContent = `${sw.id} (${sw.scenario}, ${sw.executor})`;
  $("sweep-progress").textContent = `${sw.status}: ${Math.round(sw.progress * 100)} % · ${sw.summary.done} done, ${sw.summary.failed} failed`;
  const figs = ["peak_force_z_raw_n", "peak_force_z_n", "time_to_seat_s", "cam_outs", "success"];
  const table = $("sweep-table");
  table.querySelector("thead").innerHTML = `<tr><th>point</th><th>runs</th>${figs.map((f) => `<th>${f} mean [min, max]</th>`).join("")}</tr>`;
  table.querySelector("tbody").innerHTML = sw.summary.groups
    .map((g) => `<tr><td>${JSON.stringify(g.point)}</td><td>${g.runs}</td>${figs
      .map((f) => { const x = g.figures[f]; return `<td>${x ? `${fmt(x.mean, 2)} [${fmt(x.min, 2)}, ${fmt(x.max, 2)}]` : "–"}</td>`; })
      .join("")}</tr>`)
    .join("");
  if (sw.status === "done") sweepId = null;
}

async function columns(id, names) {
  return json(`/api/runs/${id}/telemetry?columns=${encodeURIComponent(names.join(","))}&max_points=3000`);
}

function plot(el, title, xs, series) {
  el.replaceChildren();
  const opts = {
    title, width: Math.max(300, el.clientWidth || 600), height: 260,
    scales: { x: { time: false } },
    axes: [{ stroke: "#9aa4b2", label: "sim time [s]" }, { stroke: "#9aa4b2", label: "[N]" }],
    series: [{}, ...series.map((s, i) => ({ label: s.label, stroke: COLORS[i % COLORS.length], points: { show: false } }))],
  };
  return new uPlot(opts, [xs, ...series.map((s) => s.data)], el);
}

async function openRun(id) {
  const run = await json(`/api/runs/${id}`);
  $("run-panel").hidden = false;
  $("run-id").textContent = `${id}: ${run.scenario} ${run.controller ?? ""} seed ${run.seed} · ${run.status}`;
  $("run-summary").textContent = JSON.stringify({ ...run, summary: { ...(run.summary || {}), curve: undefined, events: undefined } }, null, 2);
  $("run-panel").dataset.runId = id;
  $("replay-panel").hidden = true;
  $("replay-frame").removeAttribute("src");
  try {
    const c = await columns(id, ["t", "F_ext_T.z", "F_H.x", "F_H.y", "F_H.z"]);
    const k = c.columns;
    const fh = k["F_H.x"].map((x, i) => Math.hypot(x, k["F_H.y"][i], k["F_H.z"][i]));
    plot($("run-plot"), "recorded F_ext^T z and |F_H| [N] (raw samples)", k.t, [
      { label: "F_ext^T z [N]", data: k["F_ext_T.z"] },
      { label: "|F_H| [N]", data: fh },
    ]);
  } catch (err) {
    $("run-plot").textContent = `no telemetry: ${err.message}`;
  }
}

async function replay() {
  const id = $("run-panel").dataset.runId;
  const panel = $("replay-panel");
  try {
    const st = await json(`/api/runs/${id}/replay`, { method: "POST" });
    setViewerCookies("/replay"); // viser's socket drops the query: the proxy reads cookies
    panel.hidden = false;
    $("replay-state").textContent = `run ${st.run_id}: ${st.samples} samples, ${st.duration_s.toFixed(2)} s of sim time; the slider, Play and speed are in the view's panel`;
    $("replay-frame").src = viewerSrc("/replay/", { run: st.run_id }); // a new run: reload
  } catch (err) {
    panel.hidden = false;
    $("replay-state").textContent = `no replay: ${err.message}`;
  }
}

async function compare() {
  const ids = [...selected];
  let got;
  try {
    got = await Promise.all(ids.map((id) => columns(id, ["t", "F_ext_T.z"])));
  } catch (err) {
    $("compare-panel").hidden = false;
    $("compare-plot").textContent = `compare failed: ${err.message}`;
    return;
  }
  // one x axis: each run's samples resampled onto the longest run's time base (same rate)
  const base = got.reduce((a, b) => (b.columns.t.length > a.columns.t.length ? b : a)).columns.t;
  const series = got.map((g, i) => ({
    label: `run ${ids[i]} [N]`,
    data: base.map((_, j) => (j < g.columns["F_ext_T.z"].length ? g.columns["F_ext_T.z"][j] : null)),
  }));
  $("compare-panel").hidden = false;
  plot($("compare-plot"), `runs ${ids.join(", ")}`, base, series);
}

async function download(fmt) {
  const id = $("run-panel").dataset.runId;
  const res = await call(`/api/runs/${id}/${fmt}`);
  if (!res.ok) {
    $("run-summary").textContent = `download failed: HTTP ${res.status}`;
    return;
  }
  const url = URL.createObjectURL(await res.blob());
  const a = document.createElement("a");
  a.href = url;
  a.download = `cotwin-run-${id}.${fmt.split(".").pop()}`;
  a.click();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

async function main() {
  readFragmentToken();
  if (!token()) await askToken("this page needs a token (printed by cotwin serve)");
  const scenarios = await json("/api/scenarios");
  $("f-scenario").innerHTML = scenarios.map((s) => `<option>${s.name}</option>`).join("");
  $("f-scenario").value = "insert";
  $("run-form").addEventListener("submit", submit);
  for (const id of ["q-scenario", "q-status", "q-tag"]) $(id).addEventListener("change", refresh);
  $("runs-table").addEventListener("click", async (ev) => {
    const t = ev.target;
    const id = Number(t.closest("tr")?.dataset.runId);
    if (t.dataset.testid?.startsWith("open-")) openRun(id);
    if (t.dataset.testid?.startsWith("cancel-")) {
      await json(`/api/runs/${id}/cancel`, { method: "POST" }).catch((e) => alert(e.message));
      refresh();
    }
    if (t.dataset.testid?.startsWith("pick-")) {
      if (t.checked) selected.add(id); else selected.delete(id);
      $("btn-compare").disabled = selected.size < 2;
    }
  });
  $("btn-compare").addEventListener("click", compare);
  $("btn-replay").addEventListener("click", replay);
  for (const b of document.querySelectorAll(".downloads button[data-fmt]")) b.addEventListener("click", () => download(b.dataset.fmt));
  refresh();
}

main();
