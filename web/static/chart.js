// Line charts on a canvas for the viewer: the retargeting review's bone-direction error per
// frame and a run's loss curves (no chart library: one small drawing routine, hi-dpi aware).
// A line chart on a canvas: series [{name, values, colour, fill}] over x, an optional cursor.
export function lineChart(canvas, { x, series, cursor = null, yUnit = "", xUnit = "s" }) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth || 600, h = canvas.clientHeight || 150;
  canvas.width = w * dpr;
  canvas.height = h * dpr;
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, h);
  const pad = { l: 44, r: 10, t: 8, b: 22 };
  const vals = series.flatMap((s) => s.values).filter((v) => v != null && isFinite(v));
  let lo = Math.min(0, ...vals), hi = Math.max(...vals, 1e-9);
  if (hi - lo < 1e-9) hi = lo + 1;
  hi += (hi - lo) * 0.06;
  const x0 = x[0] ?? 0, x1 = x[x.length - 1] ?? 1;
  const X = (v) => pad.l + ((v - x0) / (x1 - x0 || 1)) * (w - pad.l - pad.r);
  const Y = (v) => pad.t + (1 - (v - lo) / (hi - lo)) * (h - pad.t - pad.b);
  g.font = "11px system-ui, sans-serif";
  g.fillStyle = "#6b7280";
  g.strokeStyle = "#e5e7eb";
  g.lineWidth = 1;
  const ticks = 4;
  for (let k = 0; k <= ticks; k++) {
    const v = lo + ((hi - lo) * k) / ticks, y = Math.round(Y(v)) + 0.5;
    g.beginPath();
    g.moveTo(pad.l, y);
    g.lineTo(w - pad.r, y);
    g.stroke();
    g.textAlign = "right";
    g.fillText((Math.abs(v) >= 100 ? v.toFixed(0) : v.toFixed(hi - lo < 5 ? 2 : 1)) + yUnit, pad.l - 5, y + 4);
  }
  g.textAlign = "center";
  for (let k = 0; k <= 5; k++) {
    const v = x0 + ((x1 - x0) * k) / 5;
    g.fillText(+v.toFixed(1) + (k === 5 ? " " + xUnit : ""), Math.min(X(v), w - pad.r - 12), h - 6);
  }
  for (const s of series) {
    g.strokeStyle = s.colour;
    g.lineWidth = s.width || 1.6;
    g.beginPath();
    let open = false;
    s.values.forEach((v, i) => {
      if (v == null || !isFinite(v)) return void (open = false);
      open ? g.lineTo(X(x[i]), Y(v)) : g.moveTo(X(x[i]), Y(v));
      open = true;
    });
    g.stroke();
    if (s.fill) {
      g.globalAlpha = 0.12;
      g.fillStyle = s.colour;
      g.beginPath();
      g.moveTo(X(x0), Y(lo));
      s.values.forEach((v, i) => g.lineTo(X(x[i]), Y(v ?? lo)));
      g.lineTo(X(x1), Y(lo));
      g.fill();
      g.globalAlpha = 1;
    }
  }
  if (cursor != null) {
    g.strokeStyle = "#111827";
    g.lineWidth = 1;
    const cx = Math.round(X(cursor)) + 0.5;
    g.beginPath();
    g.moveTo(cx, pad.t);
    g.lineTo(cx, h - pad.b);
    g.stroke();
  }
  canvas.chartX = { x0, x1, l: pad.l, r: w - pad.r };
}
