// Shared helpers of the dashboard pages: API calls, formatting, the token, the health line.
"use strict";

const API = "/api/v1";

function token() {
  return window.localStorage.getItem("sdre-tune-token") || "";
}

async function api(path, options = {}) {
  const headers = Object.assign({}, options.headers || {});
  if (options.body !== undefined) headers["Content-Type"] = "application/json";
  if (token()) headers["Authorization"] = "Bearer " + token();
  const r = await fetch(API + path, Object.assign({}, options, { headers }));
  let body = null;
  try { body = await r.json(); } catch (e) { body = null; }
  if (!r.ok) {
    const detail = body && body.detail ? body.detail : r.status + " " + r.statusText;
    const err = new Error(detail);
    err.status = r.status;
    throw err;
  }
  return body;
}

function fmt(v, digits = 4) {
  if (v === null || v === undefined || Number.isNaN(v)) return "–";
  if (typeof v !== "number") return String(v);
  if (v !== 0 && (Math.abs(v) >= 1e5 || Math.abs(v) < 1e-3)) return v.toExponential(2);
  return Number(v.toPrecision(digits)).toString();
}

function duration(s) {
  if (s === null || s === undefined) return "–";
  s = Math.round(s);
  const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), sec = s % 60;
  return (h ? h + "h " : "") + (h || m ? m + "m " : "") + sec + "s";
}

function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
}

function stateBadge(state) {
  return el("span", { class: "state " + state, text: state });
}

function progressBar(done, total) {
  const pct = total ? Math.min(100, (100 * done) / total) : 0;
  const bar = el("div", {
    class: "progress", role: "progressbar", "aria-valuemin": "0",
    "aria-valuemax": String(total), "aria-valuenow": String(done),
  });
  const fill = el("span");
  fill.style.width = pct.toFixed(1) + "%";
  bar.append(fill, el("em", { text: done + " / " + total }));
  return bar;
}

async function showHealth() {
  const box = document.getElementById("health");
  if (!box) return;
  try {
    const h = await fetch("/healthz").then((r) => r.json());
    box.textContent = `${h.database} · ${h.workers} worker${h.workers === 1 ? "" : "s"} · v${h.version}`;
  } catch (e) {
    box.textContent = "service unreachable";
  }
}

const PLOT_CONFIG = { displaylogo: false, responsive: true };
const PLOT_LAYOUT = {
  margin: { l: 60, r: 20, t: 30, b: 45 },
  font: { size: 12 },
  legend: { orientation: "h", y: -0.2 },
  paper_bgcolor: "#fff",
  plot_bgcolor: "#fff",
};

function layout(extra) {
  return Object.assign({}, PLOT_LAYOUT, extra);
}
