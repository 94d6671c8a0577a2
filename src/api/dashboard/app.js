// The cosma dashboard: an overview of the daemon (components, runs,
// branches, alerts, ingest rates from /metrics) and a page per component
// (the shape embedding, the run table, the part in 3D coloured by pattern
// score). Every data request carries the bearer token the user typed,
// kept in sessionStorage and sent as a header, never in a URL; alerts
// arrive over /alerts/stream, read with fetch() because EventSource
// cannot send a header.
//
// Large campaigns: the embedding is one canvas drawn with one stroke per
// branch colour, hover searches a flat array of points, and the run
// table draws only the rows in view, so 1,000 runs cost what 16 do in
// DOM nodes. window.cosma.timings holds what the last renders took.

import * as THREE from 'three';
import { OrbitControls } from '/dashboard/vendor/three-0.187.0/OrbitControls.js';

const $ = (id) => document.getElementById(id);
const TOKEN_KEY = 'cosma-token';
const POLL_MS = 2000;
const ROW = 24;
const PALETTE = ['#2563eb', '#dc2626', '#16a34a', '#9333ea', '#ea580c', '#0891b2', '#be185d', '#4d7c0f'];
const NO_BRANCH = '#9ca3af';

let token = sessionStorage.getItem(TOKEN_KEY);
let needsToken = false;

/// What the test and the curious read: render times and page state.
const cosma = {
  timings: {},
  alerts: [],
  view: null,
};
window.cosma = cosma;

class Unauthorised extends Error {}

function headers() {
  return token ? { Authorization: `Bearer ${token}` } : {};
}

/// GET `path` from the API as JSON (or text), with the token.
async function api(path, { text = false } = {}) {
  const r = await fetch(path, { headers: headers(), cache: 'no-store' });
  if (r.status === 401) {
    askToken('the token was refused');
    throw new Unauthorised();
  }
  if (!r.ok) {
    let message = r.statusText;
    try { message = (await r.json()).error; } catch (_) { /* not JSON */ }
    const e = new Error(message);
    e.status = r.status;
    throw e;
  }
  return text ? r.text() : r.json();
}

const sleep = (ms) => new Promise((ok) => setTimeout(ok, ms));
const esc = (s) => String(s).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
const branchColour = (b) => (b === null || b === undefined ? NO_BRANCH : PALETTE[b % PALETTE.length]);
const fmt = (x, d = 2) => (x === null || x === undefined || !Number.isFinite(x) ? '–' : x.toFixed(d));

/// The turbo colour map (Google, Apache-2.0 polynomial fit) at t in [0, 1].
function turbo(t) {
  t = Math.min(1, Math.max(0, t));
  const r = 0.13572138 + t * (4.6153926 + t * (-42.66032258 + t * (132.13108234 + t * (-152.94239396 + t * 59.28637943))));
  const g = 0.09140261 + t * (2.19418839 + t * (4.84296658 + t * (-14.18503333 + t * (4.27729857 + t * 2.82956604))));
  const b = 0.1066733 + t * (12.64194608 + t * (-60.58204836 + t * (110.36276771 + t * (-89.90310912 + t * 27.34824973))));
  return [r, g, b].map((c) => Math.min(1, Math.max(0, c)));
}

// ---------------------------------------------------------------- token

function askToken(why) {
  needsToken = true;
  token = null;
  sessionStorage.removeItem(TOKEN_KEY);
  $('overview').hidden = true;
  $('component').hidden = true;
  $('login').hidden = false;
  $('login-error').textContent = why || '';
  $('token').focus();
}

$('login').addEventListener('submit', (e) => {
  e.preventDefault();
  token = $('token').value.trim();
  if (!token) return;
  sessionStorage.setItem(TOKEN_KEY, token);
  $('token').value = '';
  $('login').hidden = true;
  needsToken = false;
  start();
});

// ---------------------------------------------------------------- routing

function route() {
  const hash = location.hash.replace(/^#/, '') || '/';
  const [path, query] = hash.split('?');
  const params = new URLSearchParams(query || '');
  const m = path.match(/^\/c\/(.+)$/);
  if (m) return { page: 'component', name: decodeURIComponent(m[1]), run: params.get('run'), alert: params.get('alert') };
  return { page: 'overview' };
}

function show(r) {
  $('overview').hidden = r.page !== 'overview';
  $('component').hidden = r.page !== 'component';
  $('crumb').innerHTML = r.page === 'component' ? `/ <a href="#/c/${encodeURIComponent(r.name)}">${esc(r.name)}</a>` : '';
}

window.addEventListener('hashchange', () => {
  if (!needsToken) open(route());
});

let view = null;

function open(r) {
  show(r);
  cosma.view = r.page;
  if (view && view.close) view.close();
  view = r.page === 'component' ? componentPage(r) : overviewPage();
}

// ---------------------------------------------------------------- metrics

/// The plain samples of a Prometheus text answer, by name.
function parseMetrics(text) {
  const out = {};
  for (const line of text.split('\n')) {
    if (!line || line.startsWith('#')) continue;
    const [name, value] = line.split(' ');
    if (!name.includes('{')) out[name] = Number(value);
  }
  return out;
}

const samples = [];

/// Rates over the last ten seconds of samples.
function rates(now, m) {
  samples.push({ t: now, m });
  while (samples.length > 2 && now - samples[0].t > 10000) samples.shift();
  const first = samples[0];
  const dt = (now - first.t) / 1000;
  const d = (k) => (m[k] ?? 0) - (first.m[k] ?? 0);
  const steps = dt > 0 ? d('cosma_timesteps_ingested_total') / dt : 0;
  const n = d('cosma_ingest_latency_seconds_count');
  const latency = n > 0 ? d('cosma_ingest_latency_seconds_sum') / n : null;
  return { steps, latency };
}

// ---------------------------------------------------------------- overview

function overviewPage() {
  let closed = false;
  const tick = async () => {
    while (!closed) {
      try {
        await refreshOverview();
      } catch (e) {
        if (e instanceof Unauthorised) return;
        $('tiles').innerHTML = `<div class="tile bad">${esc(e.message)}</div>`;
      }
      await sleep(POLL_MS);
    }
  };
  tick();
  return { close: () => { closed = true; } };
}

async function refreshOverview() {
  const [components, metricsText] = await Promise.all([api('/components'), api('/metrics', { text: true })]);
  const m = parseMetrics(metricsText);
  const r = rates(performance.now(), m);
  const tile = (value, label) => `<div class="tile"><b>${value}</b><span>${label}</span></div>`;
  $('tiles').innerHTML = [
    tile(m.cosma_store_timesteps ?? 0, 'timesteps stored'),
    tile(r.steps.toFixed(1), 'timesteps / s (10 s)'),
    tile(r.latency === null ? '–' : `${(r.latency * 1000).toFixed(0)} ms`, 'file to stored (mean, 10 s)'),
    tile(m.cosma_runs_finished_total ?? 0, 'runs finished'),
    tile(m.cosma_timesteps_failed_total ?? 0, 'timesteps failed'),
    tile(m.cosma_alerts_total ?? 0, 'alerts'),
  ].join('');
  // Failed runs are in the run lists, not the summaries.
  const failed = await Promise.all(
    components.map((c) => api(`/components/${encodeURIComponent(c.name)}/runs`).then((runs) => runs.filter((x) => x.failed).length)),
  );
  $('components').querySelector('tbody').innerHTML = components
    .map((c, i) => {
      const running = c.runs - c.finished_runs;
      return `<tr data-component="${esc(c.name)}"><td><a href="#/c/${encodeURIComponent(c.name)}">${esc(c.name)}</a></td>` +
        `<td>${c.patches}</td><td class="n-runs">${c.runs}</td><td class="n-finished">${c.finished_runs - failed[i]}</td>` +
        `<td class="n-running">${running}</td><td class="n-failed">${failed[i]}</td><td class="n-branches">${c.branches ?? '–'}</td></tr>`;
    })
    .join('') || '<tr><td colspan="7" class="muted">no component yet: waiting for the first run</td></tr>';
  renderAlerts();
}

function alertLink(a) {
  return `#/c/${encodeURIComponent(a.component)}?run=${encodeURIComponent(a.run)}&alert=${a.id}`;
}

function alertText(a) {
  const patches = a.patches.slice(0, 5).map((p) => p[0]).join(', ');
  const what = a.early
    ? `has left every known branch while running, since step ${a.window[0]}`
    : `falls in no existing branch, from step ${a.window[0]}`;
  const settled = { confirmed: ' (confirmed at its end)', withdrawn: ' (withdrawn: it ended in a branch)' }[a.status] || '';
  return `run <b>${esc(a.run)}</b> of <b>${esc(a.component)}</b> ${what}: ${fmt(a.distance, 1)} branch radii away; most different patches ${patches}${settled}`;
}

function renderAlerts(fresh) {
  const list = cosma.alerts.slice().reverse();
  $('alerts').innerHTML = list
    .map((a) => `<li data-alert="${a.id}" class="${a.id === fresh ? 'new' : ''}"><a href="${alertLink(a)}">${alertText(a)}</a> <span class="muted">${new Date(a.time * 1000).toLocaleTimeString()}</span></li>`)
    .join('') || '<li class="muted">no alert yet</li>';
}

// ---------------------------------------------------------------- alerts

function addAlert(a, live) {
  const known = cosma.alerts.findIndex((x) => x.id === a.id);
  if (known >= 0) {
    // An early alert settled at its run's end: the same alert, a new status.
    if (cosma.alerts[known].status === a.status) return;
    cosma.alerts[known] = a;
    if (live) renderAlerts(a.id);
    return;
  }
  cosma.alerts.push(a);
  cosma.alerts.sort((x, y) => x.id - y.id);
  if (!live) return;
  renderAlerts(a.id);
  const banner = $('banner');
  banner.innerHTML = `ALERT: ${alertText(a)} — <a id="banner-link" href="${alertLink(a)}">show it</a> <button id="banner-close" type="button">×</button>`;
  banner.hidden = false;
  $('banner-close').addEventListener('click', () => { banner.hidden = true; });
  $('banner-link').addEventListener('click', () => { banner.hidden = true; });
  if (view && view.onAlert) view.onAlert(a);
}

/// Reads /alerts/stream for as long as the page lives, reconnecting after
/// a dropped connection; every alert appears at once.
async function streamAlerts() {
  for (;;) {
    try {
      const r = await fetch('/alerts/stream', { headers: { ...headers(), Accept: 'text/event-stream' }, cache: 'no-store' });
      if (r.status === 401) { askToken('the token was refused'); return; }
      if (!r.ok || !r.body) throw new Error(`alert stream: ${r.status}`);
      setLive(true);
      // Alerts raised while the stream was down are in /alerts.
      for (const a of await api('/alerts')) addAlert(a, false);
      renderAlerts();
      const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
      let buffer = '';
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buffer += value;
        let end;
        while ((end = buffer.indexOf('\n\n')) >= 0) {
          const block = buffer.slice(0, end);
          buffer = buffer.slice(end + 2);
          const event = /^event: ?(.*)$/m.exec(block)?.[1];
          const data = block.split('\n').filter((l) => l.startsWith('data:')).map((l) => l.replace(/^data: ?/, '')).join('\n');
          if (event === 'alert') addAlert(JSON.parse(data), true);
          if (event === 'lagged') for (const a of await api('/alerts')) addAlert(a, true);
        }
      }
    } catch (e) {
      if (e instanceof Unauthorised) return;
    }
    setLive(false);
    await sleep(2000);
  }
}

function setLive(on) {
  $('live').textContent = on ? '● live' : 'reconnecting…';
  $('live').className = on ? 'good' : 'muted';
}

// ---------------------------------------------------------------- embedding plot

/// A 2D trajectory plot on `canvas`: one polyline per run over its steps,
/// coloured by branch, the highlighted run on top; returns a hover index.
function plotTrajectories(canvas, runs, highlight) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth || canvas.width, h = canvas.clientHeight || canvas.height;
  if (canvas.width !== w * dpr) { canvas.width = w * dpr; canvas.height = h * dpr; }
  const ctx = canvas.getContext('2d');
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, h);
  let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity, count = 0;
  for (const r of runs) for (const [x, y] of r.points) {
    x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y); count++;
  }
  const pad = 24;
  const sx = (w - 2 * pad) / ((x1 - x0) || 1), sy = (h - 2 * pad) / ((y1 - y0) || 1);
  const px = (x) => pad + (x - x0) * sx, py = (y) => h - pad - (y - y0) * sy;
  ctx.strokeStyle = '#e5e7eb';
  ctx.strokeRect(pad / 2, pad / 2, w - pad, h - pad);
  // One path per colour: a thousand runs are a handful of strokes.
  const byColour = new Map();
  runs.forEach((r) => {
    const c = branchColour(r.branch);
    if (!byColour.has(c)) byColour.set(c, []);
    byColour.get(c).push(r);
  });
  const alpha = runs.length > 200 ? 0.35 : 0.8;
  ctx.lineWidth = 1.2;
  ctx.globalAlpha = alpha;
  for (const [c, list] of byColour) {
    ctx.strokeStyle = c;
    ctx.beginPath();
    for (const r of list) r.points.forEach(([x, y], i) => (i ? ctx.lineTo(px(x), py(y)) : ctx.moveTo(px(x), py(y))));
    ctx.stroke();
    ctx.fillStyle = c;
    ctx.beginPath();
    for (const r of list) {
      const last = r.points[r.points.length - 1];
      if (!last) continue;
      ctx.moveTo(px(last[0]) + 2.5, py(last[1]));
      ctx.arc(px(last[0]), py(last[1]), 2.5, 0, 2 * Math.PI);
    }
    ctx.fill();
  }
  ctx.globalAlpha = 1;
  const top = runs.find((r) => r.run === highlight);
  if (top) {
    ctx.lineWidth = 4;
    ctx.strokeStyle = '#111827';
    ctx.beginPath();
    top.points.forEach(([x, y], i) => (i ? ctx.lineTo(px(x), py(y)) : ctx.moveTo(px(x), py(y))));
    ctx.stroke();
    ctx.lineWidth = 2;
    ctx.strokeStyle = branchColour(top.branch);
    ctx.stroke();
  }
  // Hover index: every point in canvas pixels, flat.
  const xy = new Float32Array(2 * count), who = new Uint32Array(count), step = new Uint32Array(count);
  let k = 0;
  runs.forEach((r, ri) => r.points.forEach(([x, y], i) => {
    xy[2 * k] = px(x); xy[2 * k + 1] = py(y); who[k] = ri; step[k] = i; k++;
  }));
  return {
    nearest(mx, my, radius = 8) {
      let best = -1, bd = radius * radius;
      for (let i = 0; i < count; i++) {
        const dx = xy[2 * i] - mx, dy = xy[2 * i + 1] - my, d = dx * dx + dy * dy;
        if (d < bd) { bd = d; best = i; }
      }
      return best < 0 ? null : { run: runs[who[best]], index: step[best], x: xy[2 * best], y: xy[2 * best + 1] };
    },
  };
}

function hover(canvas, tip, index, onPick) {
  const nearest = (e) => {
    const i = index(), b = canvas.getBoundingClientRect();
    return i ? i.nearest(e.clientX - b.left, e.clientY - b.top) : null;
  };
  canvas.onmousemove = (e) => {
    const t0 = performance.now();
    const hit = nearest(e);
    cosma.timings.hover_ms = performance.now() - t0;
    if (!hit) { tip.hidden = true; return; }
    tip.hidden = false;
    tip.textContent = `${hit.run.run} · step ${hit.run.steps[hit.index]} · branch ${hit.run.branch ?? '–'}`;
    tip.style.left = `${hit.x + 10}px`;
    tip.style.top = `${hit.y - 10}px`;
  };
  canvas.onmouseleave = () => { tip.hidden = true; };
  canvas.onclick = (e) => {
    const hit = nearest(e);
    if (hit && onPick) onPick(hit.run.run, hit.run.steps[hit.index]);
  };
}

// ---------------------------------------------------------------- run table

/// A virtual list: only the rows in view (and a few around) exist.
function runTable(body, onPick) {
  const spacer = body.querySelector('.runs-spacer');
  // The rows of the page this one replaces.
  body.querySelectorAll('.runs-row').forEach((n) => n.remove());
  let rows = [], selected = null, alerted = new Set();
  const pool = [];
  const draw = () => {
    const first = Math.max(0, Math.floor(body.scrollTop / ROW) - 5);
    const last = Math.min(rows.length, Math.ceil((body.scrollTop + body.clientHeight) / ROW) + 5);
    while (pool.length < last - first) {
      const div = document.createElement('div');
      div.className = 'runs-row';
      div.innerHTML = '<span></span><span></span><span></span><span></span><span></span>';
      div.addEventListener('click', () => onPick(div.dataset.run));
      body.appendChild(div);
      pool.push(div);
    }
    pool.forEach((div, i) => {
      const r = rows[first + i];
      if (!r || first + i >= last) { div.hidden = true; return; }
      div.hidden = false;
      div.style.top = `${(first + i) * ROW}px`;
      div.dataset.run = r.name;
      div.classList.toggle('selected', r.name === selected);
      div.classList.toggle('alerted', alerted.has(r.name));
      const state = r.failed ? 'failed' : r.finished ? 'finished' : 'running';
      const cells = div.children;
      cells[0].textContent = r.name;
      cells[1].innerHTML = r.branch === null ? '–' : `<i style="color:${branchColour(r.branch)}">■</i> ${r.branch}`;
      cells[2].textContent = fmt(r.distance);
      cells[3].textContent = r.steps;
      cells[4].textContent = state;
      cells[4].className = `state-${state}`;
      if (r.failed) div.title = r.failed; else div.removeAttribute('title');
    });
  };
  body.onscroll = draw;
  return {
    set(list, sel, alerts) {
      const t0 = performance.now();
      rows = list;
      selected = sel;
      alerted = alerts;
      spacer.style.height = `${rows.length * ROW}px`;
      draw();
      cosma.timings.table_ms = performance.now() - t0;
      cosma.timings.table_rows = rows.length;
      cosma.timings.table_nodes = pool.length;
    },
    reveal(name) {
      const i = rows.findIndex((r) => r.name === name);
      if (i >= 0 && (i * ROW < body.scrollTop || (i + 1) * ROW > body.scrollTop + body.clientHeight)) {
        body.scrollTop = Math.max(0, i * ROW - body.clientHeight / 2);
      }
      draw();
    },
  };
}

// ---------------------------------------------------------------- the part in 3D

/// The part: a three.js mesh coloured by the score of each face's patch,
/// outlines around chosen patches, a click reports the patch under it.
function partView(container, onPatch) {
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.setSize(container.clientWidth, container.clientHeight);
  renderer.setClearColor(0xeef1f5, 1);
  container.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  const camera = new THREE.PerspectiveCamera(35, container.clientWidth / container.clientHeight, 1e-4, 1e4);
  scene.add(new THREE.AmbientLight(0xffffff, 1.6));
  const light = new THREE.DirectionalLight(0xffffff, 1.4);
  camera.add(light);
  light.position.set(0.3, 0.6, 1);
  scene.add(camera);
  const controls = new OrbitControls(camera, renderer.domElement);
  const render = () => renderer.render(scene, camera);
  controls.addEventListener('change', render);
  const material = new THREE.MeshLambertMaterial({
    vertexColors: true, side: THREE.DoubleSide, polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1,
  });
  let mesh = null, outline = null, picked = null, data = null, scores = null, fitted = false;

  const colours = () => {
    const n = data.face_patches.length;
    const c = new Float32Array(9 * n);
    for (let f = 0; f < n; f++) {
      const s = scores ? scores[data.face_patches[f]] : null;
      const rgb = s === null || s === undefined ? [0.75, 0.77, 0.8] : turbo(s);
      for (let k = 0; k < 3; k++) c.set(rgb, 9 * f + 3 * k);
    }
    return c;
  };
  const positions = () => {
    const n = data.face_patches.length, p = data.positions, f = data.faces;
    const out = new Float32Array(9 * n);
    for (let i = 0; i < 3 * n; i++) {
      const v = f[i];
      out[3 * i] = p[3 * v]; out[3 * i + 1] = p[3 * v + 1]; out[3 * i + 2] = p[3 * v + 2];
    }
    return out;
  };
  /// The edges of `patches` that border another patch, as line segments.
  const boundary = (patches, colour) => {
    const set = new Set(patches), count = new Map(), f = data.faces, fp = data.face_patches, p = data.positions;
    for (let i = 0; i < fp.length; i++) {
      if (!set.has(fp[i])) continue;
      for (let k = 0; k < 3; k++) {
        const a = f[3 * i + k], b = f[3 * i + ((k + 1) % 3)];
        const key = `${fp[i]}:${Math.min(a, b)}:${Math.max(a, b)}`;
        count.set(key, (count.get(key) || 0) + 1);
      }
    }
    const seg = [];
    for (const [key, n] of count) {
      if (n !== 1) continue;
      const [, a, b] = key.split(':').map(Number);
      seg.push(p[3 * a], p[3 * a + 1], p[3 * a + 2], p[3 * b], p[3 * b + 1], p[3 * b + 2]);
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.Float32BufferAttribute(seg, 3));
    return new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color: colour }));
  };
  /// Looks at the whole part, from the side of the outlined patches when
  /// there are some (an alert's patches are what the user came to see).
  const fit = () => {
    mesh.geometry.computeBoundingSphere();
    const { center, radius } = mesh.geometry.boundingSphere;
    const dir = new THREE.Vector3(0.9, 0.7, 1.6).normalize();
    if (outlined.length) {
      const set = new Set(outlined), p = data.positions, f = data.faces, mean = new THREE.Vector3();
      let n = 0;
      data.face_patches.forEach((patch, i) => {
        if (!set.has(patch)) return;
        for (let k = 0; k < 3; k++) mean.add(new THREE.Vector3(p[3 * f[3 * i + k]], p[3 * f[3 * i + k] + 1], p[3 * f[3 * i + k] + 2]));
        n += 3;
      });
      const out = mean.divideScalar(n).sub(center);
      if (out.length() > 1e-3 * radius) dir.multiplyScalar(0.6).add(out.normalize()).normalize();
    }
    controls.target.copy(center);
    camera.position.copy(center).add(dir.multiplyScalar(radius * 2.7));
    camera.near = radius / 100;
    camera.far = radius * 100;
    camera.updateProjectionMatrix();
    controls.update();
  };
  let outlined = [];
  let pickedLine = null;
  const setOutline = () => {
    for (const line of [outline, pickedLine]) if (line) { scene.remove(line); line.geometry.dispose(); }
    outline = outlined.length ? boundary(outlined, 0xd946ef) : null;
    pickedLine = picked === null ? null : boundary([picked], 0xffffff);
    for (const line of [outline, pickedLine]) if (line) scene.add(line);
  };

  let down = null;
  renderer.domElement.addEventListener('pointerdown', (e) => { down = [e.clientX, e.clientY]; });
  renderer.domElement.addEventListener('pointerup', (e) => {
    if (!down || Math.hypot(e.clientX - down[0], e.clientY - down[1]) > 4 || !mesh) return;
    const hit = pick(e.clientX, e.clientY);
    if (hit === null) return;
    picked = hit;
    setOutline();
    render();
    onPatch(hit, scores ? scores[hit] : null);
  });
  const raycaster = new THREE.Raycaster();
  /// The patch drawn at client pixel (x, y), or null.
  const pick = (x, y) => {
    const b = renderer.domElement.getBoundingClientRect();
    const ndc = new THREE.Vector2(((x - b.left) / b.width) * 2 - 1, -((y - b.top) / b.height) * 2 + 1);
    raycaster.setFromCamera(ndc, camera);
    const hits = raycaster.intersectObject(mesh, false);
    return hits.length ? data.face_patches[hits[0].faceIndex] : null;
  };

  return {
    /// Draws `part` (a /mesh answer) coloured by `patchScores` (per patch, or null).
    show(part, patchScores, outlinePatches) {
      const sameTopology = data && mesh && data.faces.length === part.faces.length;
      data = part;
      scores = patchScores;
      outlined = outlinePatches || [];
      if (!sameTopology) {
        if (mesh) { scene.remove(mesh); mesh.geometry.dispose(); }
        const g = new THREE.BufferGeometry();
        g.setAttribute('position', new THREE.BufferAttribute(positions(), 3));
        g.setAttribute('color', new THREE.BufferAttribute(colours(), 3));
        g.computeVertexNormals();
        mesh = new THREE.Mesh(g, material);
        scene.add(mesh);
      } else {
        mesh.geometry.attributes.position.array.set(positions());
        mesh.geometry.attributes.position.needsUpdate = true;
        mesh.geometry.attributes.color.array.set(colours());
        mesh.geometry.attributes.color.needsUpdate = true;
        mesh.geometry.computeVertexNormals();
        mesh.geometry.computeBoundingSphere();
      }
      if (!fitted) { fit(); fitted = true; }
      setOutline();
      render();
    },
    /// Points of the canvas (client pixels) well inside one patch each,
    /// on a grid: the patch, its score and where.
    samples(grid = 24) {
      const b = renderer.domElement.getBoundingClientRect(), out = [];
      for (let i = 1; i < grid; i++) for (let j = 1; j < grid; j++) {
        const x = b.left + (b.width * i) / grid, y = b.top + (b.height * j) / grid;
        const p = pick(x, y);
        if (p === null || [[-4, 0], [4, 0], [0, -4], [0, 4]].some(([dx, dy]) => pick(x + dx, y + dy) !== p)) continue;
        out.push({ x: x - b.left, y: y - b.top, patch: p, score: scores ? scores[p] : null });
      }
      return out;
    },
    canvas: renderer.domElement,
    dispose() { controls.dispose(); renderer.dispose(); container.innerHTML = ''; },
  };
}

// ---------------------------------------------------------------- a component

function componentPage(r) {
  const name = r.name, base = `/components/${encodeURIComponent(name)}`;
  let closed = false, selected = r.run, step = null, runs = [], emb = null, scores = null, index = null;
  const outlineFor = () => {
    const a = r.alert !== null ? cosma.alerts.find((x) => String(x.id) === r.alert) : null;
    return a && a.run === selected ? a.patches.map((p) => p[0]) : [];
  };
  const alertedRuns = () => new Set(cosma.alerts.filter((a) => a.component === name).map((a) => a.run));
  const table = runTable($('runs'), (run) => select(run, null));
  const part = partView($('three'), async (patch, score) => {
    $('patch-info').textContent = `patch ${patch} · score ${fmt(score)}`;
    try {
      const p = await api(`${base}/patches/${patch}/embedding`);
      plotTrajectories($('patch-embedding'), p.runs, selected);
      $('patch-info').textContent = `patch ${patch} · score ${fmt(score)} · its own embedding (${p.explained.map((e) => `${(100 * e).toFixed(0)} %`).join(', ')})`;
    } catch (e) {
      if (!(e instanceof Unauthorised)) $('patch-info').textContent = `patch ${patch} · score ${fmt(score)} · ${e.message}`;
    }
  });
  cosma.part = part;
  hover($('embedding'), $('tip'), () => index, (run, s) => select(run, s));
  $('patch-embedding').getContext('2d').clearRect(0, 0, 1e4, 1e4);
  $('patch-info').textContent = 'click the part';

  const drawEmbedding = () => {
    if (!emb) return;
    const t0 = performance.now();
    index = plotTrajectories($('embedding'), emb.runs, selected);
    cosma.timings.embedding_draw_ms = performance.now() - t0;
    cosma.timings.embedding_runs = emb.runs.length;
    const branches = [...new Set(emb.runs.map((x) => x.branch))].sort((a, b) => (a ?? -1) - (b ?? -1));
    $('legend').innerHTML = branches.map((b) => `<span><i style="background:${branchColour(b)}"></i>${b === null ? 'no branch yet' : `branch ${b}`}</span>`).join('');
    $('emb-info').textContent = `${emb.runs.length} runs · axes explain ${emb.explained.map((e) => `${(100 * e).toFixed(0)} %`).join(', ')}`;
  };

  let meshToken = 0;
  const drawPart = async () => {
    const mine = ++meshToken;
    const run = runs.find((x) => x.name === selected);
    let part_, label;
    try {
      if (run && step !== null) {
        part_ = await api(`${base}/mesh?run=${encodeURIComponent(run.name)}&step=${step}`);
        label = `${run.name} · step ${step}`;
      }
    } catch (e) {
      if (e instanceof Unauthorised) return;
      label = `template at rest (${e.message})`;
    }
    if (!part_) {
      part_ = await api(`${base}/mesh`);
      label = label || 'template at rest';
    }
    if (mine !== meshToken || closed) return;
    const outline = outlineFor();
    const t0 = performance.now();
    part.show(part_, scores, outline);
    cosma.timings.part_ms = performance.now() - t0;
    cosma.timings.part_faces = part_.face_patches.length;
    $('part-info').textContent = `${label}${scores ? '' : ' · no scores yet (fewer than two branches)'}${outline.length ? ` · outlined: most different patches ${outline.join(', ')}` : ''}`;
    $('step-label').textContent = step === null ? '' : `step ${step}`;
    cosma.partShown = { run: run ? run.name : null, step, scored: !!scores, outlined: outline };
  };

  const setSlider = () => {
    const e = emb && emb.runs.find((x) => x.run === selected);
    const s = $('step');
    if (!e) { s.max = 0; s.disabled = true; return; }
    s.disabled = false;
    s.max = e.steps.length - 1;
    if (step === null || !e.steps.includes(step)) step = e.steps[e.steps.length - 1];
    s.value = e.steps.indexOf(step);
    s.oninput = () => {
      step = e.steps[Number(s.value)];
      $('step-label').textContent = `step ${step}`;
      clearTimeout(s.timer);
      s.timer = setTimeout(drawPart, 120);
    };
  };

  const select = (run, s) => {
    selected = run;
    step = s;
    table.set(runs, selected, alertedRuns());
    table.reveal(selected);
    drawEmbedding();
    setSlider();
    drawPart();
  };

  let seen = null;
  const load = async () => {
    const detail = await api(base);
    const key = `${detail.runs}/${detail.finished_runs}/${detail.branches}`;
    if (key === seen) return;
    seen = key;
    const t0 = performance.now();
    const [runList, embedding, sc] = await Promise.all([
      api(`${base}/runs`),
      api(`${base}/embedding`).catch((e) => (e instanceof Unauthorised ? Promise.reject(e) : { error: e.message })),
      detail.branches >= 2 ? api(`${base}/scores`).catch((e) => (e instanceof Unauthorised ? Promise.reject(e) : null)) : null,
    ]);
    cosma.timings.fetch_ms = performance.now() - t0;
    if (closed) return;
    runs = runList.sort((a, b) => a.name.localeCompare(b.name, undefined, { numeric: true }));
    emb = embedding.error ? null : embedding;
    scores = sc ? sc.patches.map((p) => p.score) : null;
    if (!emb) $('emb-info').textContent = embedding.error;
    if (!selected && runs.length) selected = runs[runs.length - 1].name;
    const failed = runs.filter((x) => x.failed).length, running = runs.filter((x) => !x.finished).length;
    $('runs-info').textContent = `${runs.length} runs · ${detail.branches ?? 'no'} branches · ${running} running · ${failed} failed`;
    table.set(runs, selected, alertedRuns());
    table.reveal(selected);
    drawEmbedding();
    setSlider();
    await drawPart();
    cosma.loaded = { component: name, runs: runs.length, branches: detail.branches, at: performance.now() };
  };

  const tick = async () => {
    while (!closed) {
      try {
        await load();
      } catch (e) {
        if (e instanceof Unauthorised) return;
        $('runs-info').textContent = e.message;
      }
      await sleep(POLL_MS);
    }
  };
  tick();
  return {
    close() { closed = true; part.dispose(); },
    onAlert(a) {
      if (a.component === name) { seen = null; table.set(runs, selected, alertedRuns()); }
    },
  };
}

// ---------------------------------------------------------------- start

async function start() {
  streamAlerts();
  open(route());
}

(async () => {
  try {
    const health = await (await fetch('/health', { cache: 'no-store' })).json();
    if (health.token && !token) { askToken(); return; }
  } catch (_) {
    setLive(false);
  }
  start();
})();
