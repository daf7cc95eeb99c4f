/* gmt-play playground front-end: vanilla JS, no build step, nothing fetched from outside the server.
 *
 * The API contract is docs/playground.md. On load the page reuses its session (id kept in
 * sessionStorage) or creates one, embeds the session's 3D view (viser, /viser/<id>/), opens the
 * WebSocket stream (reconnecting on drops) and polls the session state every 2 s. Nothing is closed
 * on unload: the server reaps idle sessions.
 *
 * The 3D view is embedded through the API server's proxy (`viser_path`, same origin: it always works,
 * through tunnels too, and lets the page fold viser's side panel away); its cost on the server was
 * measured as negligible. `?view=direct` embeds it from its own port instead when the server allows
 * that (`viser_direct`).
 *
 * Element ids (stable, used by tests/test_browser.py and tools/screenshot_playground.py):
 *   page       #banner (no-policy message), #fatal (e.g. "all sessions are in use"), #session-info,
 *              #session-id (full id in its title), #mode, #ws-state
 *   layout     #topbar, #layout, #controls (left), #view-wrap (middle), #plots (right), #view-overlay
 *   policy     #policy-select, #policy-info (spec and config it runs with), #policy-upload-box (details), #policy-file, #policy-config, #policy-extra,
 *              #policy-upload (button), #policy-status
 *   motion     #motion-search, #motion-category, #motion-select, #motion-description, #motion-quality
 *              (retarget report of a human-motion upload), #motion-upload (file input: uploads on
 *              change), #motion-fps, #upload-progress, #upload-status
 *   playback   #play, #pause, #step, #reset, #speed, #speed-value, #loop, #auto-reset, #timeline,
 *              #timeline-value, #start-here, #control-status
 *   queue      #queue-pick (any motion: queueing does not switch), #queue-add, #queue-send, #queue-clear, #queue-list, #queue-server
 *   push       #push-direction, #push-direction-value, #push-strength, #push-strength-value, #push,
 *              #random-push (checkbox), #random-strength, #random-interval
 *   steer      #heading, #heading-value, #override-box (details), #override-weight, #override-weight-value,
 *              #override-joints (one slider #override-<joint name> per arm joint), #override-reset
 *   view/data  #view (iframe), #camera-follow, #ghost, #download-csv, #download-rrd, #download-progress,
 *              #download-status
 *   readouts   #motion-name, #motion-time (clip time), #motion-duration, #rtf, #status, #err-E_mpkpe, #err-E_mpjpe, #err-E_vel,
 *              #err-E_yaw_vel, #gating-values ("0.12 0.55 0.33"), #torque-max, #msg-rate, #step-count
 *   summary    #summary-box, #summary (completion, falls, errors, per body, torque), #summary-refresh,
 *              #download-run-csv, #download-run-json (the whole run)
 *   plots      #gating-plot, #gating-legend, #gating-message, #errors-message, #plot-E_mpkpe,
 *              #plot-E_mpjpe, #plot-E_vel, #plot-E_yaw_vel, #plot-global_mpkpe, #torque-plot; each plot
 *              canvas says in data-series which series it drew ("A" or "A,B")
 *   A/B        #ab-toggle (checkbox), #ab-box, #ab-policy-select, #ab-offset, #ab-offset-value, #ab-show
 *              (both / a / b), #ab-status, #ab-legend (#ab-legend-a, #ab-legend-b: the robots' labels
 *              and tints in the overlay), #gating-ab-legend, #errors-ab-legend, #err-b-<error key>,
 *              #download-run-csv-b, #msg-rate-b-box, #msg-rate-b (B's steps per second)
 *   atlas      #atlas-link (the current policy's expert atlas, when it has one), #atlas-link-b (B's)
 *   deep link  #link-message: what `?motion=<clip name>&t=<seconds>` could not do
 */
"use strict";

const $ = (id) => document.getElementById(id);

const SESSION_KEY = "gmt-play-session";
const WINDOW_S = 10; // seconds of history in the plots
const POLL_MS = 2000;
const RATE_WINDOW_MS = 2000; // #msg-rate: stream messages per second over this window
const ERRORS = [
  { key: "E_mpkpe", unit: "mm", digits: 1 },
  { key: "E_mpjpe", unit: "rad", digits: 3 },
  { key: "E_vel", unit: "m/s", digits: 3 },
  { key: "E_yaw_vel", unit: "rad/s", digits: 3 },
  { key: "global_mpkpe", unit: "mm", digits: 1 },
];
const EXPERT_COLORS = ["#2563eb", "#f97316", "#16a34a", "#9333ea", "#e11d48", "#0891b2", "#ca8a04", "#64748b"];
const TORQUE_WARN = 0.9;
const AB_COLORS = { a: "#2563eb", b: "#ea580c" }; // the robots' tints in the 3D view
const RUN_GAP_S = 1.0; // a longer gap between stream messages (paused, fallen) breaks the plotted lines

const app = {
  sid: null,
  session: null, // latest session state (REST)
  now: {}, // latest readout values (from the stream, or a state answer)
  samples: [], // {wall, errors, gating} of simulated steps, last WINDOW_S seconds
  msgTimes: [], // page times (ms) of the stream messages of the last RATE_WINDOW_MS
  bStepTimes: [], // page times (ms) of the messages carrying a new step of B (A/B mode)
  lastBStep: null,
  policies: [], // the policy list (with each one's atlas address)
  ws: null,
  wsRetry: 0,
  dirty: true,
  lastReadout: 0,
  motions: [],
  queue: [], // [{id, name}] built in the page, sent with "play queue"
  scrubbing: false,
  seekBase: 0, // session motion time at which the current clip pass started
  restarting: false,
  pollTimer: null,
};

// ---------------------------------------------------------------------------------------------
// HTTP helpers

function detailText(body, response) {
  const d = body && body.detail;
  if (typeof d === "string") return d;
  if (Array.isArray(d)) return d.map((x) => `${(x.loc || []).slice(1).join(".")}: ${x.msg}`).join("; ");
  return `${response.status} ${response.statusText || "error"}`;
}

async function api(path, options = {}) {
  const response = await fetch(path, options);
  let body = null;
  try {
    body = await response.json();
  } catch (_) {
    body = null;
  }
  if (!response.ok) {
    const err = new Error(detailText(body, response));
    err.status = response.status;
    throw err;
  }
  return body;
}

function postJSON(path, data) {
  return api(path, { method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify(data) });
}

/** A random job id: the page names the job, so it can poll the job while the request runs. */
function newJobId() {
  const bytes = crypto.getRandomValues(new Uint8Array(12));
  return `job-${Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("")}`;
}

/** Poll /api/jobs/<job> every 250 ms, calling onProgress(phase, percent) until stop() is called. */
function pollJob(job, onProgress) {
  let stopped = false;
  const timer = setInterval(async () => {
    try {
      const j = await api(`/api/jobs/${job}?session=${app.sid}`);
      if (!stopped && !j.done) onProgress(j.phase, j.percent);
    } catch (_) {
      // not registered yet (the body is still arriving) or already gone: keep the last shown progress
    }
  }, 250);
  return () => {
    stopped = true;
    clearInterval(timer);
  };
}

/** POST a form, reporting the transfer (XHR upload events) and then the server's work (job polling). */
function postWithProgress(path, form, onProgress) {
  const job = newJobId();
  form.append("job", job);
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    let stopPolling = () => {};
    xhr.open("POST", path);
    xhr.upload.onprogress = (ev) => {
      if (ev.lengthComputable) onProgress("uploading", (100 * ev.loaded) / ev.total);
    };
    xhr.upload.onload = () => {
      onProgress("processing", 0);
      stopPolling = pollJob(job, onProgress);
    };
    xhr.onload = () => {
      stopPolling();
      let body = null;
      try {
        body = JSON.parse(xhr.responseText);
      } catch (_) {
        body = null;
      }
      if (xhr.status >= 200 && xhr.status < 300) return resolve(body);
      const err = new Error(detailText(body, { status: xhr.status, statusText: xhr.statusText }));
      err.status = xhr.status;
      reject(err);
    };
    xhr.onerror = () => {
      stopPolling();
      reject(new Error("the connection to the server was lost"));
    };
    onProgress("uploading", 0);
    xhr.send(form);
  });
}

/** Show `phase percent` in a <progress> and its status line. */
function showProgress(barId, statusId, label, phase, percent) {
  const bar = $(barId);
  bar.hidden = false;
  bar.value = percent;
  setStatus(statusId, `${label}: ${phase} ${Math.round(percent)} %`);
}

function setStatus(id, text, kind = "") {
  const el = $(id);
  el.textContent = text;
  el.className = `status-line ${kind}`;
}

/** Send one control action; the answer (session state) updates the page. Returns it, or null on error. */
async function control(action, args = {}) {
  const sid = app.sid;
  if (!sid) return null;
  try {
    const st = await postJSON(`/api/sessions/${sid}/control`, { action, ...args });
    if (sid !== app.sid) return null; // answered for a session this page has left
    applyState(st);
    setStatus("control-status", "");
    return st;
  } catch (err) {
    if (err.status === 404) sessionLost(sid);
    else setStatus("control-status", `${action} failed: ${err.message}`, "error");
    return null;
  }
}

/** Wrap an async sender so that at most one call is in flight; the newest pending value wins. */
function latestOnly(fn) {
  let busy = false;
  let pending;
  let hasPending = false;
  async function run(value) {
    if (busy) {
      pending = value;
      hasPending = true;
      return;
    }
    busy = true;
    try {
      await fn(value);
    } finally {
      busy = false;
      if (hasPending) {
        hasPending = false;
        run(pending);
      }
    }
  }
  return run;
}

// ---------------------------------------------------------------------------------------------
// Session

async function openSession() {
  const saved = sessionStorage.getItem(SESSION_KEY);
  if (saved) {
    try {
      return await api(`/api/sessions/${saved}`);
    } catch (_) {
      sessionStorage.removeItem(SESSION_KEY);
    }
  }
  try {
    const st = await postJSON("/api/sessions", {});
    sessionStorage.setItem(SESSION_KEY, st.id);
    return st;
  } catch (err) {
    if (err.status === 503) {
      showFatal(
        "All sessions are in use: the server runs a few simulations at once and all are taken. " +
          "This page tries again every 10 s.",
        err.message,
      );
      setTimeout(start, 10000);
    } else {
      showFatal(`Could not start a session: ${err.message}`);
    }
    return null;
  }
}

/** A page-wide problem (no session): shown at the top, the controls dimmed. Empty text clears it. */
function showFatal(text, detail = "") {
  const el = $("fatal");
  el.textContent = text;
  el.title = detail;
  el.hidden = !text;
  document.body.classList.toggle("no-session", Boolean(text));
  if (text) $("ws-state").textContent = "—";
}

async function start() {
  const st = await openSession();
  if (!st) return;
  showFatal("");
  app.sid = st.id;
  app.samples = [];
  $("session-id").textContent = st.id.slice(0, 8);
  $("session-id").title = st.id;
  loadView(st);
  $("download-csv").href = `/api/sessions/${st.id}/metrics.csv`;
  $("download-rrd").href = `/api/sessions/${st.id}/recording.rrd`;
  $("download-run-csv").href = `/api/sessions/${st.id}/run.csv`;
  $("download-run-json").href = `/api/sessions/${st.id}/run.json`;
  $("download-run-csv-b").href = `/api/sessions/${st.id}/run.csv?side=b`;
  app.summaryStatus = null;
  buildOverride(st.arm_joints);
  applyState(st, true);
  connectStream();
  startPolling();
  await Promise.all([loadPolicies(), loadMotions()]);
  // The 3D view's toggles are not in the state: make the server match the checkboxes.
  control("camera", { follow: $("camera-follow").checked });
  control("ghost", { visible: $("ghost").checked });
  await applyDeepLink();
}

/** `?motion=<clip name>&t=<seconds>`: open that clip paused at that clip time. A clip this
 * playground does not have changes nothing and is said in #link-message, as is a time that is no
 * number (0 is used) or past the clip's end (its end is used). */
async function applyDeepLink() {
  const params = new URLSearchParams(location.search);
  const name = params.get("motion");
  const tText = params.get("t");
  if (name === null && tText === null) return;
  const problems = [];
  let motion = app.session.motion;
  if (name !== null) {
    motion = app.motions.find((m) => m.name === name);
    if (!motion) {
      showLinkMessage(
        `This link asks for the motion “${name}”, which this playground does not have: ` +
          `nothing was changed. Pick a motion from the list (or upload it).`,
      );
      return;
    }
  }
  let t = 0;
  if (tText !== null) {
    t = Number(tText);
    if (tText.trim() === "" || !Number.isFinite(t) || t < 0) {
      problems.push(`t=${tText} is not a time in seconds: opened at 0 s`);
      t = 0;
    } else if (t > motion.duration) {
      problems.push(`t=${tText} is past the end of “${motion.name}” (${motion.duration.toFixed(2)} s): opened at its end`);
      t = motion.duration;
    }
  }
  const st = await control("open", { motion_id: motion.id, time: t });
  if (!st) problems.push(`could not open “${motion.name}”: ${$("control-status").textContent}`);
  showLinkMessage(problems.length ? `Link: ${problems.join("; ")}.` : "");
}

function showLinkMessage(text) {
  const box = $("link-message");
  box.textContent = text;
  box.hidden = !text;
  box.title = text ? "click to dismiss" : "";
}

/** The server no longer knows session `sid` (closed or reaped): start a new one, unless the page has
 * already moved on from it. */
async function sessionLost(sid) {
  if (app.restarting || sid !== app.sid) return;
  app.restarting = true;
  sessionStorage.removeItem(SESSION_KEY);
  setStatus("control-status", "the session was closed by the server; starting a new one…", "error");
  if (app.ws) {
    const ws = app.ws;
    app.ws = null;
    ws.close();
  }
  app.sid = null;
  try {
    await start();
    if (app.sid) setStatus("control-status", "the server had closed the previous session; this is a new one");
  } finally {
    app.restarting = false;
  }
}

function startPolling() {
  clearInterval(app.pollTimer);
  app.pollTimer = setInterval(async () => {
    const sid = app.sid;
    if (!sid || app.scrubbing) return;
    try {
      const st = await api(`/api/sessions/${sid}`);
      if (sid === app.sid) applyState(st);
    } catch (err) {
      if (err.status === 404) sessionLost(sid);
    }
  }, POLL_MS);
}

/** Take in a session state: readouts always; the controls' values only when `initial`. */
function applyState(st, initial = false) {
  const before = app.session;
  app.session = st;
  $("mode").textContent = st.mode;
  const sim = st.mode === "sim"; // a kinematic state can still carry the last simulated step's values
  const stale = sim ? {} : { errors: null, gating: null, torque_ratio: null };
  setReadouts({ ...st, motion: st.motion.name, ...stale, b: st.ab ? st.ab.b : null });
  showGatingMessage(st.gating_message);
  $("errors-message").textContent = st.mode === "sim" ? "" : "kinematic: no errors";
  const rrd = $("download-rrd");
  rrd.classList.toggle("disabled", st.mode !== "sim");
  rrd.title = st.mode === "sim" ? "rerun recording of the last 60 s" : "simulated sessions only";
  $("queue-server").textContent = st.queue.length ? st.queue.map(motionName).join(" → ") : "empty";
  renderAbState(st);
  renderAtlasLinks();
  const p = st.policy;
  $("policy-info").textContent = p
    ? `runs with spec ${p.spec} · config ${p.config_name} · ${p.robot_variant}${p.description ? ` — ${p.description}` : ""}`
    : "";
  updateBanner();
  if (st.status !== app.summaryStatus || Date.now() - (app.summaryAt || 0) > 5000) {
    app.summaryStatus = st.status;
    loadSummary();
  }
  if (!before || before.motion.id !== st.motion.id) showCurrentMotion(st.motion);
  if (initial) setControlsFromState(st);
}

function setControlsFromState(st) {
  $("speed").value = st.speed;
  $("speed-value").textContent = `${Number(st.speed).toFixed(2)}×`;
  $("loop").checked = st.loop;
  $("auto-reset").checked = Boolean(st.auto_reset);
  $("heading").value = Math.round(st.heading_deg);
  $("heading-value").textContent = `${Math.round(st.heading_deg)}°`;
  $("override-weight").value = st.override_weight;
  $("override-weight-value").textContent = Number(st.override_weight).toFixed(2);
}

// ---------------------------------------------------------------------------------------------
// Stream

function connectStream() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const sid = app.sid;
  const ws = new WebSocket(`${proto}://${location.host}/api/sessions/${sid}/stream`);
  app.ws = ws;
  $("ws-state").textContent = "connecting";
  ws.onopen = () => {
    app.wsRetry = 0;
    $("ws-state").textContent = "live";
  };
  ws.onmessage = (ev) => onMessage(JSON.parse(ev.data));
  ws.onclose = (ev) => {
    if (app.ws !== ws) return; // replaced on purpose
    $("ws-state").textContent = "reconnecting";
    if (ev.code === 1008) {
      sessionLost(sid); // the server does not know this session
      return;
    }
    const delay = Math.min(5000, 500 * 2 ** app.wsRetry++);
    setTimeout(() => {
      if (app.ws === ws && app.sid === sid) connectStream();
    }, delay);
  };
}

function onMessage(msg) {
  const now = performance.now();
  app.msgTimes.push(now);
  const b = msg.ab ? msg.ab.b : null;
  if (b && b.step !== app.lastBStep && b.errors) app.bStepTimes.push(now);
  app.lastBStep = b ? b.step : null;
  setReadouts({ ...msg, b });
  if (msg.errors || msg.gating || (b && (b.errors || b.gating))) {
    app.samples.push({
      wall: msg.wall, t: msg.motion_time, errors: msg.errors, gating: msg.gating,
      b: b && { errors: b.errors, gating: b.gating },
    });
    const oldest = msg.wall - WINDOW_S - 1;
    let drop = 0;
    while (drop < app.samples.length && app.samples[drop].wall < oldest) drop++;
    if (drop) app.samples.splice(0, drop);
  }
  if (app.session && msg.motion !== app.session.motion.name) refreshState();
  app.dirty = true;
}

async function refreshState() {
  if (app.refreshing) return;
  app.refreshing = true;
  const sid = app.sid;
  try {
    const st = await api(`/api/sessions/${sid}`);
    if (sid === app.sid) applyState(st);
  } catch (_) {
    /* the poll will notice */
  } finally {
    app.refreshing = false;
  }
}

// ---------------------------------------------------------------------------------------------
// Readouts

function setReadouts(values) {
  app.now = { ...app.now, ...values };
  app.dirty = true;
}

function fmt(value, digits) {
  return typeof value === "number" && Number.isFinite(value) ? value.toFixed(digits) : "—";
}

function renderReadouts() {
  const n = app.now;
  $("rtf").textContent = fmt(n.rtf, 2);
  $("motion-time").textContent = fmt(n.clip_time ?? n.motion_time, 2);
  $("motion-duration").textContent = app.session ? fmt(app.session.duration, 2) : "—";
  $("motion-name").textContent = n.motion || "…";
  $("step-count").textContent = n.step ?? 0;
  const status = $("status");
  let text = n.status || "…";
  if (n.reason) text += ` — ${n.reason}`;
  else if (n.status === "running" && n.playing === false) text += " (paused)";
  const sides = n.ab || (app.session && app.session.ab);
  if (sides && n.status === "running") {
    const down = [["A", sides.a], ["B", sides.b]].filter(([, s]) => s && s.status !== "running");
    if (down.length) text += ` · ${down.map(([k, s]) => `${k} ${s.status}: ${s.reason}`).join(" · ")}`;
  }
  status.textContent = text;
  status.className = n.status || "";
  for (const { key, digits } of ERRORS) $(`err-${key}`).textContent = n.errors ? fmt(n.errors[key], digits) : "—";
  const ab = Boolean(app.session && app.session.ab);
  for (const { key, digits } of ERRORS) {
    const out = $(`err-b-${key}`);
    out.hidden = !ab;
    out.textContent = ab ? `B ${n.b && n.b.errors ? fmt(n.b.errors[key], digits) : "—"}` : "";
  }
  $("gating-values").textContent = n.gating ? n.gating.map((g) => g.toFixed(2)).join(" ") : "—";
  renderTorqueMax(n.torque_ratio);
  renderTimeline(n);
  const cutoff = performance.now() - RATE_WINDOW_MS; // messages arrive in bursts when the page is busy
  while (app.msgTimes.length && app.msgTimes[0] < cutoff) app.msgTimes.shift();
  $("msg-rate").textContent = Math.round((app.msgTimes.length * 1000) / RATE_WINDOW_MS);
  while (app.bStepTimes.length && app.bStepTimes[0] < cutoff) app.bStepTimes.shift();
  $("msg-rate-b-box").hidden = !ab;
  $("msg-rate-b").textContent = Math.round((app.bStepTimes.length * 1000) / RATE_WINDOW_MS);
}

function renderTorqueMax(ratio) {
  const el = $("torque-max");
  if (!ratio || !ratio.length || !app.session) {
    el.textContent = "—";
    return;
  }
  let worst = 0;
  ratio.forEach((r, i) => {
    if (r > ratio[worst]) worst = i;
  });
  el.textContent = `max ${ratio[worst].toFixed(2)} ${shortJoint(app.session.joint_names[worst] || "")}`;
  el.style.color = ratio[worst] > TORQUE_WARN ? "var(--bad)" : "";
}

function renderTimeline(n) {
  if (app.scrubbing || !app.session) return;
  const slider = $("timeline");
  slider.max = app.session.duration;
  if (typeof n.clip_time === "number") {
    slider.value = n.clip_time;
    $("timeline-value").textContent = `${n.clip_time.toFixed(2)} / ${app.session.duration.toFixed(2)} s`;
  }
}

function showGatingMessage(message) {
  const box = $("gating-message");
  box.textContent = message || "";
  box.hidden = !message;
  $("gating-plot").hidden = Boolean(message);
  $("gating-legend").hidden = Boolean(message);
}

function updateBanner() {
  const banner = $("banner");
  const text = app.policyMessage && app.session && app.session.mode === "kinematic" ? app.policyMessage : "";
  banner.textContent = text;
  banner.hidden = !text;
}

function shortJoint(name) {
  return name.replace(/_joint$/, "").replace(/^left_/, "L ").replace(/^right_/, "R ").replace(/_/g, " ");
}

// ---------------------------------------------------------------------------------------------
// Plots (canvas, redrawn on requestAnimationFrame when new data came in)

function fitCanvas(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth;
  const h = canvas.clientHeight;
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, h);
  return { ctx, w, h };
}

function niceMax(value) {
  if (!(value > 0)) return 1;
  const p = 10 ** Math.floor(Math.log10(value));
  for (const m of [1, 2, 2.5, 5, 10]) if (m * p >= value) return m * p;
  return 10 * p;
}

/** Split samples into runs: a new run starts after a pause (a gap in wall time) or a restart
 * (motion time going back), so that plots do not join across them. */
function runs(samples) {
  const out = [];
  let current = [];
  samples.forEach((s, i) => {
    const prev = samples[i - 1];
    if (prev && (s.wall - prev.wall > RUN_GAP_S || s.t < prev.t - 1e-6)) {
      out.push(current);
      current = [];
    }
    current.push(s);
  });
  if (current.length) out.push(current);
  return out;
}

/** x position of a sample: seconds before the newest sample, mapped onto [0, w]. */
function xOf(wall, newest, w) {
  return w * (1 - (newest - wall) / WINDOW_S);
}

function drawTimeGrid(ctx, w, h) {
  ctx.strokeStyle = "#e5e7eb";
  ctx.fillStyle = "#9ca3af";
  ctx.font = "9px system-ui, sans-serif";
  ctx.lineWidth = 1;
  for (let s = 0; s <= WINDOW_S; s += 2) {
    const x = Math.round(w * (1 - s / WINDOW_S)) + 0.5;
    ctx.beginPath();
    ctx.moveTo(x, 0);
    ctx.lineTo(x, h);
    ctx.stroke();
    if (s > 0 && s < WINDOW_S) ctx.fillText(`-${s}s`, x + 2, h - 2);
  }
}

function drawGating() {
  const canvas = $("gating-plot");
  if (canvas.hidden) return;
  const { ctx, w, h } = fitCanvas(canvas);
  drawTimeGrid(ctx, w, h);
  const ab = Boolean(app.session && app.session.ab);
  const pts = app.samples.filter((s) => s.gating || (ab && s.b && s.b.gating));
  canvas.dataset.series = "";
  if (pts.length < 2) return noData(ctx, w, h, app.session && app.session.mode === "sim" ? "waiting for data" : "");
  const newest = pts[pts.length - 1].wall;
  const pad = 2;
  const y = (v) => pad + (h - 2 * pad) * (1 - v);
  if (ab) {
    drawGatingLines(ctx, pts, newest, w, y);
  } else {
    const n = pts[pts.length - 1].gating.length;
    updateLegend(n);
    for (const run of runs(pts)) {
      let lower = run.map(() => 0);
      for (let k = 0; k < n; k++) {
        const upper = run.map((p, i) => lower[i] + (p.gating[k] || 0));
        ctx.beginPath();
        run.forEach((p, i) => ctx.lineTo(xOf(p.wall, newest, w), y(upper[i])));
        for (let i = run.length - 1; i >= 0; i--) ctx.lineTo(xOf(run[i].wall, newest, w), y(lower[i]));
        ctx.closePath();
        ctx.fillStyle = expertColor(k, 0.75);
        ctx.fill();
        lower = upper;
      }
    }
    canvas.dataset.series = "A";
  }
  ctx.strokeStyle = "rgba(0,0,0,.25)";
  ctx.setLineDash([3, 3]);
  ctx.beginPath();
  ctx.moveTo(0, y(0.5));
  ctx.lineTo(w, y(0.5));
  ctx.stroke();
  ctx.setLineDash([]);
}

/** A/B: every expert's weight as a line, A solid and B dashed, in the expert's colour (stacked
 * areas of two policies would hide each other). */
function drawGatingLines(ctx, pts, newest, w, y) {
  const drawn = [];
  let experts = 0;
  for (const [side, dash] of [["a", []], ["b", [5, 3]]]) {
    const of = (p) => (side === "a" ? p.gating : p.b && p.b.gating);
    const mine = pts.filter(of);
    if (mine.length < 2) continue;
    const n = of(mine[mine.length - 1]).length;
    experts = Math.max(experts, n);
    ctx.setLineDash(dash);
    ctx.lineWidth = 1.5;
    for (const run of runs(mine)) {
      for (let k = 0; k < n; k++) {
        ctx.strokeStyle = expertColor(k, 0.9);
        ctx.beginPath();
        run.forEach((p) => ctx.lineTo(xOf(p.wall, newest, w), y(of(p)[k] || 0)));
        ctx.stroke();
      }
    }
    drawn.push(side.toUpperCase());
  }
  ctx.setLineDash([]);
  updateLegend(experts);
  $("gating-plot").dataset.series = drawn.join(",");
}

function expertColor(k, alpha = 1) {
  const hex = EXPERT_COLORS[k % EXPERT_COLORS.length];
  const [r, g, b] = [1, 3, 5].map((i) => parseInt(hex.slice(i, i + 2), 16));
  return `rgba(${r},${g},${b},${alpha})`;
}

function updateLegend(n) {
  const legend = $("gating-legend");
  if (legend.childElementCount === n) return;
  legend.replaceChildren(
    ...Array.from({ length: n }, (_, k) => {
      const item = document.createElement("span");
      const swatch = document.createElement("i");
      swatch.style.background = expertColor(k);
      item.append(swatch, `expert ${k}`);
      return item;
    }),
  );
}

function noData(ctx, w, h, text) {
  if (!text) return;
  ctx.fillStyle = "#9ca3af";
  ctx.font = "11px system-ui, sans-serif";
  ctx.textAlign = "center";
  ctx.fillText(text, w / 2, h / 2 + 4);
  ctx.textAlign = "left";
}

function drawErrorChart(key, color) {
  const canvas = $(`plot-${key}`);
  const { ctx, w, h } = fitCanvas(canvas);
  drawTimeGrid(ctx, w, h);
  const ab = Boolean(app.session && app.session.ab);
  // In A/B mode A and B take the robots' tints (B dashed); alone, A keeps the chart's own colour.
  const series = [{ name: "A", color: ab ? AB_COLORS.a : color, dash: [], of: (p) => p.errors }];
  if (ab) series.push({ name: "B", color: AB_COLORS.b, dash: [5, 3], of: (p) => p.b && p.b.errors });
  const sets = series.map((sr) => ({ ...sr, pts: app.samples.filter((p) => sr.of(p) && Number.isFinite(sr.of(p)[key])) }));
  const shown = sets.filter((sr) => sr.pts.length >= 2);
  canvas.dataset.series = shown.map((sr) => sr.name).join(",");
  if (!shown.length) return;
  const newest = Math.max(...shown.map((sr) => sr.pts[sr.pts.length - 1].wall));
  const top = niceMax(Math.max(...shown.flatMap((sr) => sr.pts.map((p) => sr.of(p)[key]))));
  const pad = 3;
  ctx.lineWidth = 1.5;
  for (const sr of shown) {
    ctx.strokeStyle = sr.color;
    ctx.setLineDash(sr.dash);
    for (const run of runs(sr.pts)) {
      ctx.beginPath();
      run.forEach((p) => ctx.lineTo(xOf(p.wall, newest, w), pad + (h - 2 * pad) * (1 - sr.of(p)[key] / top)));
      ctx.stroke();
    }
  }
  ctx.setLineDash([]);
  ctx.fillStyle = "#6b7280";
  ctx.font = "9px system-ui, sans-serif";
  ctx.fillText(`${top}`, 2, 10);
}

function drawTorque() {
  const canvas = $("torque-plot");
  const { ctx, w, h } = fitCanvas(canvas);
  const ratio = app.now.torque_ratio;
  if (!ratio || !ratio.length) {
    const sim = app.session && app.session.mode === "sim";
    return noData(ctx, w, h, sim ? "waiting for data" : "no torques (kinematic playback)");
  }
  const top = Math.max(1, ...ratio);
  const pad = 4;
  const y = (v) => pad + (h - 2 * pad) * (1 - v / top);
  const bw = w / ratio.length;
  ratio.forEach((r, i) => {
    ctx.fillStyle = r > TORQUE_WARN ? "#dc2626" : "#60a5fa";
    ctx.fillRect(i * bw + 1, y(r), Math.max(1, bw - 2), y(0) - y(r));
  });
  ctx.strokeStyle = "#dc2626";
  ctx.setLineDash([4, 3]);
  ctx.beginPath();
  ctx.moveTo(0, y(TORQUE_WARN));
  ctx.lineTo(w, y(TORQUE_WARN));
  ctx.stroke();
  ctx.setLineDash([]);
  ctx.fillStyle = "#6b7280";
  ctx.font = "9px system-ui, sans-serif";
  ctx.fillText(`${TORQUE_WARN}`, 2, y(TORQUE_WARN) - 2);
}

function torqueTooltip(ev) {
  const canvas = $("torque-plot");
  const ratio = app.now.torque_ratio;
  if (!ratio || !app.session) {
    canvas.title = "";
    return;
  }
  const i = Math.floor((ev.offsetX / canvas.clientWidth) * ratio.length);
  const name = app.session.joint_names[i];
  canvas.title = name ? `${name}: ${ratio[i].toFixed(2)} of its limit` : "";
}

function frame(t) {
  if (app.dirty || t - app.lastReadout > 250) {
    renderReadouts();
    app.lastReadout = t;
  }
  if (app.dirty) {
    drawGating();
    ERRORS.forEach(({ key }, i) => drawErrorChart(key, EXPERT_COLORS[(i + 4) % EXPERT_COLORS.length]));
    drawTorque();
    app.dirty = false;
  }
  requestAnimationFrame(frame);
}

// ---------------------------------------------------------------------------------------------
// Policies

async function loadPolicies() {
  let data;
  try {
    data = await api(`/api/policies?session=${app.sid}`);
  } catch (err) {
    setStatus("policy-status", `could not list the policies: ${err.message}`, "error");
    return;
  }
  app.policyMessage = data.message;
  app.policies = data.policies;
  const select = $("policy-select");
  const label = (p) => {
    const tags = [p.kind, p.spec, p.has_gating ? "MoE" : null, p.source === "uploaded" ? "uploaded" : null];
    return `${p.name} · ${tags.filter(Boolean).join(" · ")}`;
  };
  select.replaceChildren(new Option("none (kinematic)", "none"), ...data.policies.map((p) => new Option(label(p), p.id)));
  select.value = app.session && app.session.policy ? app.session.policy.id : "none";
  const b = $("ab-policy-select");
  const picked = b.value;
  b.replaceChildren(...data.policies.map((p) => new Option(label(p), p.id)));
  if (app.session && app.session.ab) b.value = app.session.ab.policy.id;
  else if (picked) b.value = picked;
  else {
    // B: another policy than A's when there is one
    const a = app.session && app.session.policy ? app.session.policy.id : null;
    const other = data.policies.find((p) => p.id !== a);
    if (other) b.value = other.id;
  }
  updateBanner();
  renderAtlasLinks();
}

/** "Expert atlas" beside the gating panel, for the current policy (and B's) when it has one. */
function renderAtlasLinks() {
  const st = app.session;
  const show = (id, policy, title) => {
    const entry = policy && app.policies.find((p) => p.id === policy.id);
    const link = $(id);
    link.hidden = !(entry && entry.atlas);
    if (entry && entry.atlas) {
      link.href = entry.atlas;
      link.title = `${title}: what each expert of ${entry.name} does`;
    }
  };
  show("atlas-link", st && st.policy, "expert atlas");
  show("atlas-link-b", st && st.ab && st.ab.policy, "expert atlas of B");
}

// ---------------------------------------------------------------------------------------------
// A/B

/** Take in the A/B part of a session state: the toggle, B's picker and the view's settings, legends. */
function renderAbState(st) {
  const ab = st.ab;
  if (!app.abBusy) $("ab-toggle").checked = Boolean(ab);
  $("ab-box").hidden = !$("ab-toggle").checked;
  if (ab) {
    $("ab-policy-select").value = ab.policy.id;
    $("ab-show").value = ab.show;
    if (!app.abOffsetMoving) {
      $("ab-offset").value = ab.offset;
      $("ab-offset-value").textContent = `${Number(ab.offset).toFixed(1)} m`;
    }
  }
  if (st.ab_message && st.ab_message !== app.abMessageShown) {
    app.abMessageShown = st.ab_message;
    setStatus("ab-status", st.ab_message, "error");
  }
  const aName = st.policy ? st.policy.name : "kinematic";
  $("ab-legend").hidden = !ab;
  $("ab-legend-a").textContent = `A ${aName}`;
  $("ab-legend-b").textContent = ab ? `B ${ab.policy.name}` : "B";
  for (const id of ["gating-ab-legend", "errors-ab-legend"]) {
    const legend = $(id);
    legend.hidden = !ab;
    if (ab) {
      const item = (side, text) => {
        const span = document.createElement("span");
        const line = document.createElement("i");
        line.className = `line ${side}`;
        span.append(line, text);
        return span;
      };
      const key = `${aName}|${ab.policy.name}`;
      if (legend.dataset.key !== key) {
        legend.dataset.key = key;
        legend.replaceChildren(item("a", `A ${aName}`), item("b", `B ${ab.policy.name}`));
      }
    }
  }
  $("download-run-csv-b").hidden = !ab;
}

/** Turn A/B on with the picked B policy (or switch B), or off. The session loads B while A runs on. */
async function setAb(on) {
  const policyId = $("ab-policy-select").value;
  if (on && !policyId) {
    setStatus("ab-status", "no policy to compare with: upload one first", "error");
    $("ab-toggle").checked = false;
    $("ab-box").hidden = true;
    return;
  }
  const resume = app.now.playing !== false || stopped();
  app.abBusy = true;
  $("ab-toggle").disabled = $("ab-policy-select").disabled = true;
  setStatus("ab-status", on ? "loading B…" : "");
  try {
    const st = await control("ab", on ? { policy_id: policyId } : {});
    if (!st) {
      // B could not start: A runs on as it was, and the reason is shown here
      setStatus("ab-status", $("control-status").textContent.replace(/^ab failed: /, "B could not start: "), "error");
      setStatus("control-status", "");
      return;
    }
    app.samples = [];
    if (on) {
      setStatus("ab-status", `A ${st.policy ? st.policy.name : "—"} vs B ${st.ab.policy.name}: same motion, same start, in lockstep`, "ok");
      if (resume && !st.playing) await control("play");
    } else {
      setStatus("ab-status", "");
    }
  } finally {
    app.abBusy = false;
    $("ab-toggle").disabled = $("ab-policy-select").disabled = false;
    if (app.session) renderAbState(app.session);
  }
}

async function switchPolicy(policyId) {
  const before = app.session;
  const resume = app.now.playing !== false || stopped();
  setStatus("policy-status", "switching policy…");
  const st = await control("policy", policyId === "none" ? {} : { policy_id: policyId });
  if (!st) {
    $("policy-select").value = before && before.policy ? before.policy.id : "none";
    setStatus("policy-status", $("control-status").textContent, "error");
    return;
  }
  app.samples = [];
  setStatus("policy-status", st.policy ? `running ${st.policy.name} (${st.mode})` : "kinematic playback", "ok");
  if (resume && !st.playing) control("play");
  if (variantOf(before) !== variantOf(st)) loadView(st); // the session made a new 3D view for the new robot
  if (!before || before.arm_joints.join() !== st.arm_joints.join()) buildOverride(st.arm_joints);
}

function viewUrl(st) {
  const direct = new URLSearchParams(location.search).get("view") === "direct";
  return direct && st.viser_direct && st.viser_port
    ? `${location.protocol}//${location.hostname}:${st.viser_port}/`
    : st.viser_path;
}

function variantOf(st) {
  return st && st.policy ? st.policy.robot_variant : "g1_23dof";
}

/** Fold viser's own side panel (scene tree, share button) away once the 3D view has loaded, so that
 * the robot gets the whole frame; its » / + handle brings it back. Same origin, so the page can reach
 * the frame's document; anything unexpected there is ignored. */
function collapseViewPanel() {
  const view = $("view");
  let tries = 0;
  clearInterval(app.collapseTimer);
  app.collapseTimer = setInterval(() => {
    try {
      const doc = view.contentDocument;
      const chevron = doc && doc.querySelector('[data-dock-region-collapse="right"]');
      if (chevron && doc.querySelector("canvas[data-engine]")) {
        chevron.click();
        setTimeout(() => doc.activeElement && doc.activeElement.blur(), 500); // no focus ring on viser's handle
        clearInterval(app.collapseTimer);
      }
    } catch (_) {
      clearInterval(app.collapseTimer);
    }
    if (++tries > 120) clearInterval(app.collapseTimer);
  }, 250);
}

/** Point the 3D view at the session's viser server; reload it when the address is unchanged (the
 * session made a new view for another robot behind the same proxied path). */
function loadView(st) {
  const view = $("view");
  const url = viewUrl(st);
  if (view.getAttribute("src") !== url) {
    view.src = url;
  } else {
    try {
      view.contentWindow.location.reload();
    } catch (_) {
      view.src = "about:blank";
      setTimeout(() => {
        view.src = url;
      }, 50);
    }
  }
  collapseViewPanel();
}

async function uploadPolicy() {
  const file = $("policy-file").files[0];
  if (!file) {
    setStatus("policy-status", "choose a policy file (.onnx or .pt) first", "error");
    return;
  }
  const form = new FormData();
  form.append("session_id", app.sid);
  form.append("file", file);
  const config = $("policy-config").files[0];
  if (config) form.append("config_file", config);
  for (const extra of $("policy-extra").files) form.append("extra_files", extra);
  setStatus("policy-status", `uploading ${file.name}…`);
  try {
    const entry = await api("/api/policies", { method: "POST", body: form });
    await loadPolicies();
    $("policy-select").value = entry.id;
    await switchPolicy(entry.id);
  } catch (err) {
    setStatus("policy-status", `Policy upload failed: ${err.message}`, "error");
  }
}

// ---------------------------------------------------------------------------------------------
// Motions

async function loadMotions() {
  const q = encodeURIComponent($("motion-search").value.trim());
  const category = encodeURIComponent($("motion-category").value);
  let data;
  try {
    data = await api(`/api/motions?session=${app.sid}&q=${q}&category=${category}`);
  } catch (err) {
    setStatus("upload-status", `could not list the motions: ${err.message}`, "error");
    return;
  }
  app.motions = mergeMotions(app.motions, data.motions);
  fillCategories(data.categories);
  const select = $("motion-select");
  select.replaceChildren(
    ...data.motions.map((m) => {
      const label = `${m.name} · ${m.duration.toFixed(1)} s${m.source === "uploaded" ? " · uploaded" : ""}`;
      const option = new Option(label, m.id);
      option.title = m.description || m.name;
      return option;
    }),
  );
  if (app.session) select.value = app.session.motion.id;
  const pick = $("queue-pick");
  const picked = pick.value;
  pick.replaceChildren(...app.motions.map((m) => new Option(m.name, m.id)));
  if (picked) pick.value = picked;
}

function mergeMotions(known, fresh) {
  const byId = new Map(known.map((m) => [m.id, m]));
  fresh.forEach((m) => byId.set(m.id, m));
  return [...byId.values()];
}

function motionName(id) {
  const m = app.motions.find((x) => x.id === id);
  return m ? m.name : id;
}

function fillCategories(categories) {
  const select = $("motion-category");
  const current = select.value;
  select.replaceChildren(new Option("all categories", ""), ...categories.map((c) => new Option(c, c)));
  select.value = categories.includes(current) ? current : "";
}

function showCurrentMotion(motion) {
  $("motion-select").value = motion.id;
  $("motion-description").textContent = motion.description || "";
  showQuality(app.motions.find((m) => m.id === motion.id) || motion);
}

async function uploadMotion() {
  const input = $("motion-upload");
  const file = input.files[0];
  if (!file) return;
  const form = new FormData();
  form.append("session_id", app.sid);
  form.append("file", file);
  const fps = $("motion-fps").value;
  if (fps) form.append("fps", fps);
  const busy = [input, $("motion-fps")];
  busy.forEach((el) => (el.disabled = true));
  try {
    const m = await postWithProgress("/api/motions", form, (phase, percent) =>
      showProgress("upload-progress", "upload-status", file.name, phase, percent),
    );
    $("motion-search").value = "";
    $("motion-category").value = "";
    await loadMotions();
    const what = `${m.frames} frames, ${m.duration.toFixed(2)} s${m.quality ? ", retargeted" : ""}`;
    setStatus("upload-status", `added “${m.name}” (${what}) to the list`, "ok");
    if (m.quality) showQuality(m);
  } catch (err) {
    setStatus("upload-status", `Upload failed: ${err.message}`, "error");
  } finally {
    $("upload-progress").hidden = true;
    busy.forEach((el) => (el.disabled = false));
    input.value = "";
  }
}

/** The retarget report of a human-motion upload, beside the clip: what came from the data and
 * what the retargeting added. */
function showQuality(motion) {
  const el = $("motion-quality");
  const q = motion && motion.quality;
  el.hidden = !q;
  if (!q) return;
  const num = (v, d, unit) => (v === null || v === undefined ? "—" : `${Number(v).toFixed(d)}${unit}`);
  el.textContent =
    `retargeted from ${q.source_format || "human motion"} · self-collision ${num(q.self_collision_percent, 1, " %")} ` +
    `of frames · foot skating ${num(q.foot_skating_cm_s, 1, " cm/s")} (source ${num(q.source_foot_skating_cm_s, 1, " cm/s")}) ` +
    `· joint limits ${num(q.joint_limit_hit_percent, 1, " %")} of frames · floor ${num(q.penetration_mm, 0, " mm")}`;
}

/** Download with progress: the server writes the file (job polled meanwhile), then the browser saves it. */
async function downloadWithProgress(link, label) {
  if (link.classList.contains("disabled") || link.dataset.busy) return;
  link.dataset.busy = "1";
  const job = newJobId();
  const stop = pollJob(job, (phase, percent) => showProgress("download-progress", "download-status", label, phase, percent));
  showProgress("download-progress", "download-status", label, "starting", 0);
  try {
    const url = new URL(link.href, location.href);
    url.searchParams.set("job", job);
    const response = await fetch(url);
    if (!response.ok) {
      let body = null;
      try {
        body = await response.json();
      } catch (_) {
        body = null;
      }
      throw new Error(detailText(body, response));
    }
    const blob = await response.blob();
    const a = document.createElement("a");
    a.href = URL.createObjectURL(blob);
    a.download = link.getAttribute("download") || label;
    a.click();
    setTimeout(() => URL.revokeObjectURL(a.href), 10000);
    setStatus("download-status", `${label}: saved (${(blob.size / 1e6).toFixed(1)} MB)`, "ok");
  } catch (err) {
    setStatus("download-status", `${label} failed: ${err.message}`, "error");
  } finally {
    stop();
    $("download-progress").hidden = true;
    delete link.dataset.busy;
  }
}

// ---------------------------------------------------------------------------------------------
// Run summary

const loadSummary = latestOnly(async () => {
  const sid = app.sid;
  if (!sid) return;
  app.summaryAt = Date.now();
  try {
    const summary = await api(`/api/sessions/${sid}/summary`);
    if (sid === app.sid) renderSummary(summary);
  } catch (err) {
    if (err.status !== 404) $("summary").textContent = `summary unavailable: ${err.message}`;
  }
});

function el(tag, text, cls = "") {
  const e = document.createElement(tag);
  e.textContent = text;
  if (cls) e.className = cls;
  return e;
}

/** Top `n` entries of {name: value} by value, largest first. */
function topEntries(obj, n, value = (v) => v) {
  return Object.entries(obj || {})
    .sort((a, b) => value(b[1]) - value(a[1]))
    .slice(0, n);
}

function renderSummary(s) {
  const box = $("summary");
  if (!s || s.mode !== "sim" || !s.steps) {
    box.replaceChildren(el("div", s && s.mode === "kinematic" ? "kinematic playback: nothing simulated" : "no simulated steps yet"));
    return;
  }
  if (s.ab) return renderAbSummary(box, s, s.ab);
  const pct = (v) => (v === null || v === undefined ? "—" : `${(100 * v).toFixed(1)} %`);
  const head = el(
    "div",
    `${s.motions.join(" → ")} · ${s.seconds.toFixed(1)} s simulated · completion ${pct(s.completion)} · ` +
      `${s.falls.length ? `${s.falls.length} fall${s.falls.length > 1 ? "s" : ""}` : "no falls"}`,
    s.falls.length ? "bad" : "good",
  );
  const rows = [head];
  for (const f of s.falls.slice(0, 5)) {
    rows.push(el("div", `fall at ${f.clip_time.toFixed(2)} s of ${f.motion}: ${f.reason}`, "fall"));
  }
  const table = document.createElement("table");
  table.className = "summary-table";
  table.append(el("tr", ""));
  table.rows[0].append(el("th", "error"), el("th", "mean"), el("th", "max"));
  for (const { key, unit, digits } of ERRORS) {
    const e = s.errors[key] || {};
    const tr = document.createElement("tr");
    tr.append(el("td", `${key} (${unit})`), el("td", fmt(e.mean, digits)), el("td", fmt(e.max, digits)));
    table.append(tr);
  }
  rows.push(table);
  const bodies = topEntries(s.per_body, 3, (v) => v.global_mm)
    .map(([name, v]) => `${name} ${v.local_mm.toFixed(0)}/${v.global_mm.toFixed(0)}`)
    .join(", ");
  if (bodies) rows.push(el("div", `worst bodies (local/global mm): ${bodies}`));
  const joints = topEntries(s.peak_torque_ratio, 3)
    .map(([name, v]) => `${shortJoint(name)} ${(100 * v).toFixed(0)} %`)
    .join(", ");
  if (joints) rows.push(el("div", `peak torque / limit: ${joints}`));
  if (s.truncated) rows.push(el("div", "rows past the first hour are summarised but not exported"));
  box.replaceChildren(...rows);
}

/** A/B: each side's completion and falls, and the errors of both side by side. */
function renderAbSummary(box, a, b) {
  const pct = (v) => (v === null || v === undefined ? "—" : `${(100 * v).toFixed(1)} %`);
  const line = (name, s) =>
    el(
      "div",
      `${name} ${s.policy}: ${s.seconds.toFixed(1)} s simulated · completion ${pct(s.completion)} · ` +
        `${s.falls.length ? `fell at ${s.falls[0].clip_time.toFixed(2)} s (${s.falls[0].reason})` : "no falls"}` +
        `${s.falls.length > 1 ? `, ${s.falls.length} falls` : ""}`,
      s.falls.length ? "bad" : "good",
    );
  const rows = [el("div", a.motions.join(" → ")), line("A", a), line("B", b)];
  const table = document.createElement("table");
  table.className = "summary-table";
  const head = document.createElement("tr");
  head.append(el("th", "error"), el("th", "A mean"), el("th", "A max"), el("th", "B mean", "b"), el("th", "B max", "b"));
  table.append(head);
  for (const { key, unit, digits } of ERRORS) {
    const ea = a.errors[key] || {};
    const eb = b.errors[key] || {};
    const tr = document.createElement("tr");
    tr.append(el("td", `${key} (${unit})`), el("td", fmt(ea.mean, digits)), el("td", fmt(ea.max, digits)),
      el("td", fmt(eb.mean, digits), "b"), el("td", fmt(eb.max, digits), "b"));
    table.append(tr);
  }
  rows.push(table);
  const peak = (s) => (s.max_torque_ratio === null || s.max_torque_ratio === undefined ? "—" : `${(100 * s.max_torque_ratio).toFixed(0)} %`);
  rows.push(el("div", `peak torque / limit: A ${peak(a)} · B ${peak(b)}`));
  box.replaceChildren(...rows);
}

// ---------------------------------------------------------------------------------------------
// Queue

function renderQueue() {
  const list = $("queue-list");
  list.replaceChildren(
    ...app.queue.map((m, i) => {
      const li = document.createElement("li");
      li.textContent = m.name;
      li.title = "click to remove";
      li.onclick = () => {
        app.queue.splice(i, 1);
        renderQueue();
      };
      return li;
    }),
  );
}

function addToQueue() {
  const select = $("queue-pick");
  const id = select.value;
  if (!id) return;
  app.queue.push({ id, name: motionName(id) });
  renderQueue();
}

// ---------------------------------------------------------------------------------------------
// Playback

function stopped() {
  return Boolean(app.now.status) && app.now.status !== "running";
}

/** Reset; keep playing if it was playing, or if it had stopped (fallen / finished): the server's
 * reset leaves a stopped session paused. */
async function resetSession() {
  const resume = app.now.playing !== false || stopped();
  const st = await control("reset");
  if (st && resume && !st.playing) await control("play");
}

/** Play; after a fall or the end of the clip, start over (reset + play). The server's own restart on
 * play keeps a motion switched to after the fall, whose start is the fallen pose. */
function play() {
  return stopped() ? resetSession() : control("play");
}

/** Switch live (blending from the robot's pose); when stopped, start the new motion from its beginning. */
async function switchMotion(motionId) {
  const st = await control("motion", { motion_id: motionId, blend: 1.0 });
  if (!st) {
    // The switch failed: the list shows what is playing, not the clip that could not start.
    if (app.session) showCurrentMotion(app.session.motion);
    return;
  }
  if (st.status !== "running") await resetSession();
}

// ---------------------------------------------------------------------------------------------
// Timeline

const sendSeek = latestOnly(async (clipTime) => {
  let st = await control("seek", { time: app.seekBase + clipTime });
  // seek clamps to the end of the current clip's first pass; once a looping clip has wrapped,
  // learn where that pass started from the clamped answer and seek again.
  if (st && st.motion_time < app.seekBase + clipTime - 1e-6 && Math.abs(st.clip_time - clipTime) > 0.02) {
    app.seekBase = st.motion_time - st.duration;
    st = await control("seek", { time: app.seekBase + clipTime });
  }
  if (st) $("timeline-value").textContent = `${st.clip_time.toFixed(2)} / ${st.duration.toFixed(2)} s`;
});

function onTimelineInput() {
  const value = Number($("timeline").value);
  if (!app.scrubbing) {
    app.scrubbing = true;
    const n = app.now;
    app.seekBase = Math.max(0, (n.motion_time || 0) - (n.clip_time || 0));
  }
  $("timeline-value").textContent = `${value.toFixed(2)} s`;
  sendSeek(value);
}

function onTimelineChange() {
  setTimeout(() => {
    app.scrubbing = false;
  }, 300);
}

// ---------------------------------------------------------------------------------------------
// Upper-body override

function buildOverride(joints) {
  $("override-joints").replaceChildren(...joints.map(overrideSlider));
}

function overrideSlider(name) {
  const label = document.createElement("label");
  const output = document.createElement("output");
  const input = document.createElement("input");
  label.className = "override-joint";
  output.textContent = "0.00";
  Object.assign(input, { type: "range", min: -2, max: 2, step: 0.01, value: 0, id: `override-${name}` });
  input.dataset.joint = name;
  input.addEventListener("input", () => {
    output.textContent = Number(input.value).toFixed(2);
    sendOverride();
  });
  label.append(shortJoint(name), output, input);
  return label;
}

const sendOverride = latestOnly(async () => {
  const joints = {};
  for (const input of $("override-joints").querySelectorAll("input")) joints[input.dataset.joint] = Number(input.value);
  await control("override", { joints, weight: Number($("override-weight").value) });
});

function resetOverride() {
  $("override-weight").value = 0;
  $("override-weight-value").textContent = "0.00";
  for (const input of $("override-joints").querySelectorAll("input")) {
    input.value = 0;
    input.parentElement.querySelector("output").textContent = "0.00";
  }
  sendOverride();
}

// ---------------------------------------------------------------------------------------------
// Wiring

/** A slider: show its value in #<id>-value as it moves, and send it (if `send`), newest value first. */
function onRange(id, format, send = null) {
  const input = $(id);
  const output = $(`${id}-value`);
  const sender = send ? latestOnly(send) : null;
  input.addEventListener("input", () => {
    if (output) output.textContent = format(Number(input.value));
    if (sender) sender(Number(input.value));
  });
}

function debounce(fn, ms) {
  let timer;
  return (...args) => {
    clearTimeout(timer);
    timer = setTimeout(() => fn(...args), ms);
  };
}

function sendRandomPush() {
  const strength = $("random-push").checked ? Number($("random-strength").value) : 0;
  control("random_push", { strength, interval: Number($("random-interval").value) });
}

function bindControls() {
  $("policy-select").addEventListener("change", (ev) => switchPolicy(ev.target.value));
  $("policy-upload").addEventListener("click", uploadPolicy);
  $("ab-toggle").addEventListener("change", (ev) => {
    $("ab-box").hidden = !ev.target.checked;
    setAb(ev.target.checked);
  });
  $("ab-policy-select").addEventListener("change", () => {
    if ($("ab-toggle").checked) setAb(true);
  });
  const sendOffset = latestOnly(async (v) => {
    await control("ab_view", { offset: v });
  });
  $("ab-offset").addEventListener("input", () => {
    const v = Number($("ab-offset").value);
    $("ab-offset-value").textContent = `${v.toFixed(1)} m`;
    app.abOffsetMoving = true;
    clearTimeout(app.abOffsetTimer);
    app.abOffsetTimer = setTimeout(() => (app.abOffsetMoving = false), 1000);
    if (app.session && app.session.ab) sendOffset(v);
  });
  $("ab-show").addEventListener("change", (ev) => control("ab_view", { show: ev.target.value }));
  $("link-message").addEventListener("click", () => showLinkMessage(""));

  $("motion-search").addEventListener("input", debounce(loadMotions, 200));
  $("motion-category").addEventListener("change", loadMotions);
  $("motion-select").addEventListener("change", (ev) => switchMotion(ev.target.value));
  $("motion-upload").addEventListener("change", uploadMotion);
  $("summary-refresh").addEventListener("click", () => loadSummary());
  for (const [id, label] of [["download-run-csv", "run.csv"], ["download-run-json", "run.json"],
                             ["download-run-csv-b", "run-b.csv"]]) {
    $(id).addEventListener("click", (ev) => {
      ev.preventDefault();
      downloadWithProgress(ev.currentTarget, label);
    });
  }
  $("download-rrd").addEventListener("click", (ev) => {
    ev.preventDefault();
    downloadWithProgress(ev.currentTarget, "recording.rrd");
  });

  $("play").addEventListener("click", play);
  for (const action of ["pause", "step"]) $(action).addEventListener("click", () => control(action));
  $("reset").addEventListener("click", resetSession);
  $("start-here").addEventListener("click", () => control("start_here"));
  onRange("speed", (v) => `${v.toFixed(2)}×`, (v) => control("speed", { value: v }));
  $("loop").addEventListener("change", (ev) => control("loop", { value: ev.target.checked }));
  $("auto-reset").addEventListener("change", async (ev) => {
    const st = await control("auto_reset", { value: ev.target.checked });
    if (st && ev.target.checked && st.status === "failed") resetSession(); // already down: start over now
  });
  $("timeline").addEventListener("input", onTimelineInput);
  $("timeline").addEventListener("change", onTimelineChange);

  $("queue-add").addEventListener("click", addToQueue);
  $("queue-send").addEventListener("click", () => control("queue", { motion_ids: app.queue.map((m) => m.id) }));
  $("queue-clear").addEventListener("click", () => {
    app.queue = [];
    renderQueue();
    control("queue", { motion_ids: [] });
  });

  onRange("push-direction", (v) => `${v}°`);
  onRange("push-strength", (v) => `${v.toFixed(1)} m/s`);
  $("push").addEventListener("click", () =>
    control("push", { direction: Number($("push-direction").value), strength: Number($("push-strength").value) }),
  );
  for (const id of ["random-push", "random-strength", "random-interval"]) {
    $(id).addEventListener("change", sendRandomPush);
  }

  onRange("heading", (v) => `${v}°`, (v) => control("heading", { degrees: v }));
  onRange("override-weight", (v) => v.toFixed(2), () => sendOverride());
  $("override-reset").addEventListener("click", resetOverride);
  $("camera-follow").addEventListener("change", (ev) => control("camera", { follow: ev.target.checked }));
  $("ghost").addEventListener("change", (ev) => control("ghost", { visible: ev.target.checked }));

  $("torque-plot").addEventListener("mousemove", torqueTooltip);
  window.addEventListener("resize", () => {
    app.dirty = true;
  });
}

function main() {
  bindControls();
  requestAnimationFrame(frame);
  start();
}

main();
