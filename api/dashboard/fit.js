// One identification (a job of kind "identify"): the fitted parameters with their
// intervals, the held-back part of the log against the fitted model's run, the fitted file.
"use strict";

const JOB_ID = Number(window.location.pathname.split("/").filter(Boolean)[1]);
const POLL_MS = 2000;
let fittedToml = null;

function setMsg(text, kind) {
  const m = document.getElementById("msg");
  m.textContent = text;
  m.className = "msg " + (kind || "");
}

// Plotly is loaded async: the tables show at once, the charts when it is parsed.
function plotlyReady() {
  if (window.Plotly) return Promise.resolve();
  const s = document.getElementById("plotly-js");
  return new Promise((ok) => s.addEventListener("load", ok, { once: true }));
}

function facts(job) {
  const dl = document.getElementById("facts");
  dl.replaceChildren();
  const r = job.result && job.result.report;
  const items = [["state", stateBadge(job.state)], ["job", String(job.id)]];
  if (r) {
    items.push(
      ["fitted on", `${fmt(r.fitted_seconds, 4)} s of the log`],
      ["checked on", `the last ${fmt(r.held_out_seconds, 4)} s (held back)`],
      ["evaluations", `${r.evaluations} (${r.converged ? "converged" : "not converged"}: ${r.solver})`],
    );
  }
  if (job.error) items.push(["error", job.error]);
  for (const [k, v] of items) dl.append(el("dt", { text: k }), el("dd", {}, v));
}

function parameterTable(r) {
  const t = document.getElementById("parameters");
  t.replaceChildren(el("tr", {},
    ...["parameter", "value", "std error", "95 % interval", "start", "identified"].map(
      (h, i) => el("th", { class: i && i < 5 ? "num" : "", text: h }))));
  for (const p of r.parameters) {
    const [lo, hi] = p.interval_95;
    t.append(el("tr", { "data-name": p.name },
      el("td", { text: p.name }),
      el("td", { class: "num", text: fmt(p.value) }),
      el("td", { class: "num", text: fmt(p.std_error, 3) }),
      el("td", { class: "num", text: `[${fmt(lo)}, ${fmt(hi)}]` }),
      el("td", { class: "num", text: fmt(p.start) }),
      el("td", { text: p.identified ? "yes" : "no: see the warning" })));
  }
}

function channelTable(r) {
  const t = document.getElementById("channels");
  t.replaceChildren(el("tr", {},
    ...["channel", "noise", "held-back RMS", "RMS / noise", "NRMSE"].map(
      (h, i) => el("th", { class: i ? "num" : "", text: h }))));
  for (const c of r.channels) {
    t.append(el("tr", {},
      el("td", { text: `${c.name} (${c.unit})` }),
      el("td", { class: "num", text: fmt(c.noise, 3) }),
      el("td", { class: "num", text: fmt(c.held_out_rms, 3) }),
      el("td", { class: "num", text: fmt(c.held_out_rms_over_noise, 3) }),
      el("td", { class: "num", text: fmt(c.held_out_nrmse, 3) })));
  }
}

// Each parameter as its fitted value over the start's, with the interval on the same scale
// (a parameter whose start is 0 has no ratio: it is in the table only).
function ratioPlot(r) {
  const shown = r.parameters.filter((p) => p.start !== 0);
  const left = r.parameters.length - shown.length;
  document.getElementById("ratio-note").textContent = left
    ? `${left} parameter${left === 1 ? "" : "s"} whose start is 0 (no ratio): in the table below.` : "";
  const y = shown.map((p) => p.value / p.start);
  const err = shown.map((p) => (1.96 * p.std_error) / Math.abs(p.start));
  Plotly.newPlot("ratios", [{
    x: shown.map((p) => p.name), y, type: "scatter", mode: "markers", name: "fitted / start",
    error_y: { type: "data", array: err, visible: true },
    marker: { color: shown.map((p) => (p.identified ? "#1f6feb" : "#cf222e")) },
  }], layout({ yaxis: { title: "fitted / start" }, showlegend: false }), PLOT_CONFIG);
}

function channelPlot(r) {
  const cs = r.channels.filter((c) => c.held_out_rms_over_noise !== null);
  Plotly.newPlot("channel-fit", [{
    // The bundle has no bar trace (core, box, parcoords): markers.
    x: cs.map((c) => c.name), y: cs.map((c) => c.held_out_rms_over_noise), type: "scatter",
    mode: "markers", marker: { color: "#1f6feb", size: 10 },
  }], layout({ yaxis: { title: "RMS / noise", rangemode: "tozero" }, showlegend: false,
    shapes: [{ type: "line", xref: "paper", x0: 0, x1: 1, y0: 1, y1: 1,
      line: { dash: "dot", color: "#5d6b7a" } }] }), PLOT_CONFIG);
}

function tracePlots(r) {
  const box = document.getElementById("traces");
  const shown = r.channels.filter((c) => {
    const tr = r.held_out_trace[c.name];
    return tr && tr.t.length;
  });
  // Every cell in the grid first: a chart drawn before the grid is laid out takes the
  // wrong width.
  box.replaceChildren(...shown.map((c) => el("div", { class: "plot trace", id: "trace-" + c.name })));
  for (const c of shown) {
    const tr = r.held_out_trace[c.name];
    Plotly.newPlot("trace-" + c.name, [
      { x: tr.t, y: tr.logged, type: "scatter", mode: "markers", name: "logged",
        marker: { size: 3, color: "#5d6b7a" } },
      { x: tr.t, y: tr.simulated, type: "scatter", mode: "lines", name: "fitted model",
        line: { color: "#1f6feb" } },
    ], layout({ title: { text: `${c.name} (${c.unit})`, font: { size: 13 } },
      xaxis: { title: "t (s)" }, height: 280 }), PLOT_CONFIG);
  }
}

function fileActions(job) {
  fittedToml = job.result.vehicle_toml;
  const name = job.result.report.vehicle;
  const link = document.getElementById("toml-link");
  link.href = URL.createObjectURL(new Blob([fittedToml], { type: "application/toml" }));
  link.download = name + ".toml";
  document.getElementById("file-actions").hidden = false;
}

async function addVehicle() {
  const b = document.getElementById("add-vehicle");
  b.disabled = true;
  try {
    const v = await api("/vehicles", { method: "POST", body: JSON.stringify({ toml: fittedToml }) });
    setMsg(`Added: vehicle ${v.name} (${v.hash.slice(0, 12)}); studies can fly it by name.`, "ok");
  } catch (e) {
    setMsg("Not added: " + e.message, "error");
    b.disabled = false;
  }
}

async function show(job) {
  const r = job.result.report;
  document.getElementById("title").textContent = `Fit of ${r.vehicle}`;
  document.title = `sdre-tune · fit of ${r.vehicle}`;
  const w = document.getElementById("warnings");
  w.replaceChildren(...r.warnings.map((text) => el("li", { class: "warn", text })));
  parameterTable(r);
  channelTable(r);
  fileActions(job);
  document.getElementById("result").hidden = false;
  await plotlyReady();
  ratioPlot(r);
  channelPlot(r);
  tracePlots(r);
}

async function poll() {
  let job;
  try {
    job = await api(`/jobs/${JOB_ID}`);
  } catch (e) {
    setMsg(e.status === 404 ? `No job ${JOB_ID}.` : "Could not read the job: " + e.message, "error");
    return;
  }
  if (job.kind !== "identify") {
    setMsg(`Job ${JOB_ID} is a ${job.kind} job, not an identification.`, "error");
    return;
  }
  facts(job);
  if (job.state === "queued" || job.state === "running") {
    setMsg("The fit is " + job.state + "; this page follows it.", "");
    setTimeout(poll, POLL_MS);
    return;
  }
  if (job.state !== "completed") {
    setMsg(`The fit ${job.state}: ${job.error || "no result"}.`, "error");
    return;
  }
  setMsg("", "");
  await show(job);
  document.body.dataset.ready = "1";
}

showHealth();
document.getElementById("add-vehicle").addEventListener("click", addVehicle);
poll();
