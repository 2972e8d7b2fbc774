// plotly.js helpers. Okabe–Ito colours: right leg blue, left leg vermillion (consistent everywhere).
export const COLORS = { right: '#0072B2', left: '#D55E00', band: 'rgba(0,114,178,0.18)', norm: 'rgba(120,120,120,0.22)',
  cycle: ['#0072B2', '#E69F00', '#009E73', '#CC79A7', '#56B4E9', '#D55E00', '#F0E442', '#000000'] };
// longer sessions are fetched decimated by the API (GET …/angles?max_points=: every k-th sample and the last)
export const MAX_POINTS = 8000;

const CONFIG = { responsive: true, displaylogo: false, modeBarButtonsToRemove: ['lasso2d', 'select2d'] };

function rgba(hex, alpha) {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${n >> 16 & 255},${n >> 8 & 255},${n & 255},${alpha})`;
}

// Three traces: lower bound, upper bound filled to it ("±2 sd" band), and the angle itself.
export function bandTraces(x, mean, sd, name, color) {
  const lo = mean.map((m, i) => m - 2 * sd[i]);
  const hi = mean.map((m, i) => m + 2 * sd[i]);
  const line = { width: 0 };
  return [
    { x, y: lo, name: '−2 sd', mode: 'lines', line, hoverinfo: 'skip', showlegend: false },
    { x, y: hi, name: '+2 sd', mode: 'lines', line, fill: 'tonexty', fillcolor: rgba(color, 0.2), hoverinfo: 'skip',
      showlegend: false },
    { x, y: mean, name, mode: 'lines', line: { color, width: 1.6 },
      hovertemplate: '%{y:.1f}°<extra>' + name + '</extra>' },
  ];
}

export async function anglePlot(div, time, mean, sd, title, axisTitle, color) {
  const layout = { margin: { l: 60, r: 16, t: 28, b: 36 }, title: { text: title, font: { size: 14 }, x: 0.01 },
    xaxis: { title: { text: 'time, s' }, zeroline: false }, yaxis: { title: { text: axisTitle }, zeroline: true },
    hovermode: 'x', showlegend: false };
  await Plotly.newPlot(div, bandTraces(time, mean, sd, title, color), layout, CONFIG);
}

// Zoom and hover of one plot follow on the others (the three angles share the time axis).
export function linkPlots(divs) {
  let busy = false;
  for (const div of divs) {
    div.on('plotly_relayout', (ev) => {
      if (busy) return;
      const r = {};
      if ('xaxis.range[0]' in ev) { r['xaxis.range'] = [ev['xaxis.range[0]'], ev['xaxis.range[1]']]; }
      else if (ev['xaxis.autorange']) { r['xaxis.autorange'] = true; }
      else return;
      busy = true;
      Promise.all(divs.filter((d) => d !== div).map((d) => Plotly.relayout(d, r))).finally(() => { busy = false; });
    });
    div.on('plotly_hover', (ev) => {
      if (busy || !ev.points || !ev.points.length) return;
      busy = true;
      const x = ev.points[0].x;
      for (const d of divs) if (d !== div) Plotly.Fx.hover(d, { xval: x }, ['xy']);
      busy = false;
    });
    div.on('plotly_unhover', () => { for (const d of divs) if (d !== div) Plotly.Fx.unhover(d); });
  }
}

// 0–100 % view: each cycle thin (legend click toggles it), mean ± SD band of the included ones,
// the normative band (gait) in grey behind.
export async function cyclesPlot(div, view, angle, axisTitle) {
  const pct = view.curves.percent;
  const traces = [];
  if (view.normative && angle === 'flexion') {
    const n = view.normative;
    traces.push({ x: n.percent, y: n.mean_deg.map((m, i) => m - n.sd_deg[i]), mode: 'lines', line: { width: 0 },
      hoverinfo: 'skip', showlegend: false, name: 'norm −1 SD' });
    traces.push({ x: n.percent, y: n.mean_deg.map((m, i) => m + n.sd_deg[i]), mode: 'lines', line: { width: 0 },
      fill: 'tonexty', fillcolor: COLORS.norm, name: 'normative ±1 SD', hoverinfo: 'skip' });
  }
  const mean = view.curves.mean[angle], sd = view.curves.sd[angle];
  const color = COLORS[view.side] || COLORS.right;
  if (mean.every((v) => v !== null)) {
    const s = sd.map((v) => (v === null ? 0 : v));
    traces.push({ x: pct, y: mean.map((m, i) => m - s[i]), mode: 'lines', line: { width: 0 }, hoverinfo: 'skip',
      showlegend: false, name: 'mean −1 SD' });
    traces.push({ x: pct, y: mean.map((m, i) => m + s[i]), mode: 'lines', line: { width: 0 }, fill: 'tonexty',
      fillcolor: rgba(color, 0.22), name: 'mean ± SD', hoverinfo: 'skip' });
    traces.push({ x: pct, y: mean, mode: 'lines', line: { color, width: 3 }, name: 'mean',
      hovertemplate: '%{y:.1f}°<extra>mean</extra>' });
  }
  view.rows.forEach((row, i) => {
    const label = `${view.kind === 'stride' ? 'stride' : 'rep.'} ${row.number}${row.included ? '' : ' (excluded)'}`;
    traces.push({ x: pct, y: view.curves.cycles[angle][i], mode: 'lines', name: label,
      line: { width: 1, color: COLORS.cycle[i % COLORS.cycle.length], dash: row.included ? 'solid' : 'dot' },
      opacity: row.included ? 0.75 : 0.35, visible: row.included ? true : 'legendonly',
      hovertemplate: '%{y:.1f}°<extra>' + label + '</extra>' });
  });
  const layout = { margin: { l: 60, r: 16, t: 10, b: 40 }, hovermode: 'closest',
    xaxis: { title: { text: view.kind === 'stride' ? '% of stride (heel strike to heel strike)' : '% of repetition' },
      range: [0, 100] },
    yaxis: { title: { text: axisTitle } }, legend: { orientation: 'v', font: { size: 11 } } };
  await Plotly.react(div, traces, layout, CONFIG);
}

export async function comparisonPlot(div, cmp, angle, axisTitle) {
  const traces = [];
  for (const side of ['right', 'left']) {
    const v = cmp[side];
    if (!v || !v.curves.mean[angle].every((x) => x !== null)) continue;
    const m = v.curves.mean[angle], s = v.curves.sd[angle].map((x) => (x === null ? 0 : x));
    traces.push({ x: v.curves.percent, y: m.map((a, i) => a - s[i]), mode: 'lines', line: { width: 0 },
      showlegend: false, hoverinfo: 'skip', name: `${side} −1 SD` });
    traces.push({ x: v.curves.percent, y: m.map((a, i) => a + s[i]), mode: 'lines', line: { width: 0 },
      fill: 'tonexty', fillcolor: rgba(COLORS[side], 0.2), showlegend: false, hoverinfo: 'skip', name: `${side} +1 SD` });
    traces.push({ x: v.curves.percent, y: m, mode: 'lines', line: { color: COLORS[side], width: 2.5 },
      name: `${side} knee (mean ± SD)` });
  }
  const layout = { margin: { l: 60, r: 16, t: 10, b: 40 }, xaxis: { title: { text: '% of cycle' }, range: [0, 100] },
    yaxis: { title: { text: axisTitle } }, legend: { orientation: 'h', y: -0.25 } };
  await Plotly.react(div, traces, layout, CONFIG);
}
