// Live force/energy charts (uPlot): F_ext^T z and |F_H| [N] in one chart, E in another, over
// the last WINDOW_S seconds of simulation time. Data live in fixed ring buffers; redraws are
// throttled to the display (requestAnimationFrame), not to the telemetry rate.

import uPlot from "/vendor/uplot/uPlot.esm.js";

const WINDOW_S = 10;
const CAP = 1200; // 10 s at up to 120 Hz

function ring() {
  return { t: [], a: [], b: [] };
}

function push(buf, t, a, b) {
  // A reset (time going back) starts the chart afresh.
  if (buf.t.length && t < buf.t[buf.t.length - 1]) {
    buf.t.length = buf.a.length = buf.b.length = 0;
  }
  buf.t.push(t);
  buf.a.push(a);
  buf.b.push(b);
  const cut = buf.t.findIndex((x) => x >= t - WINDOW_S);
  const drop = Math.max(cut, buf.t.length - CAP);
  if (drop > 0) {
    buf.t.splice(0, drop);
    buf.a.splice(0, drop);
    buf.b.splice(0, drop);
  }
}

// Auto-scale, but never narrower than ±minSpan around zero (tiny noise stays flat).
const rangeAtLeast = (minSpan) => (_u, min, max) => [
  Math.min(min ?? 0, -minSpan),
  Math.max(max ?? 0, minSpan),
];

function makePlot(el, title, series, height, minSpan) {
  const width = Math.max(200, el.clientWidth || 400);
  const opts = {
    title,
    width,
    height,
    legend: { live: false },
    cursor: { show: false },
    scales: { x: { time: false }, y: { range: rangeAtLeast(minSpan) } },
    axes: [
      { stroke: "#9aa4b2", grid: { stroke: "#2a3140" }, label: "sim time [s]" },
      { stroke: "#9aa4b2", grid: { stroke: "#2a3140" } },
    ],
    series: [{}, ...series.map((s) => ({ points: { show: false }, ...s }))],
  };
  return new uPlot(opts, [[], ...series.map(() => [])], el);
}

export class Charts {
  constructor(forceEl, energyEl) {
    this.force = ring();
    this.energy = ring();
    this.forcePlot = makePlot(
      forceEl,
      "F_ext^T z and |F_H| [N]",
      [
        { label: "F_ext^T z", stroke: "#ff9f1a", width: 2 },
        { label: "|F_H|", stroke: "#4da3ff", width: 2 },
      ],
      200,
      5,
    );
    this.energyPlot = makePlot(
      energyEl,
      "E z and |F_ext^E|",
      [
        { label: "E z", stroke: "#7bd88f", width: 2 },
        { label: "|F_ext^E|", stroke: "#c792ea", width: 1 },
      ],
      150,
      0.05,
    );
    this.dirty = false;
    this.points = 0;
    this.redraws = 0;
    const onResize = () => {
      this.forcePlot.setSize({ width: forceEl.clientWidth, height: 200 });
      this.energyPlot.setSize({ width: energyEl.clientWidth, height: 150 });
    };
    new ResizeObserver(onResize).observe(forceEl);
    const loop = () => {
      if (this.dirty) {
        this.dirty = false;
        this.forcePlot.setData([this.force.t, this.force.a, this.force.b]);
        this.energyPlot.setData([this.energy.t, this.energy.a, this.energy.b]);
        this.redraws += 1;
      }
      requestAnimationFrame(loop);
    };
    requestAnimationFrame(loop);
  }

  add(t, fTz, fH, e, fE) {
    push(this.force, t, fTz, fH);
    push(this.energy, t, e, fE);
    this.points += 1;
    this.dirty = true;
  }
}
