// One study: history, weights, Pareto front, best gains and the best run against the paper's.
"use strict";

const STUDY_ID = Number(window.location.pathname.split("/").filter(Boolean)[1]);
// The candidate's entries come with the study (`entries`: the 18 gains, then
// "<group>.<entry>" of each parameter group it tunes), in the order of a line's `weights`.
function entries() { return (study && study.entries) || []; }
// A trial's value of entry i: the gains from Q and R, a group's entry from `groups`.
function entryValue(t, i) {
  if (!t || !t.Q) return null;
  const nq = NAMES.states.length;
  if (i < nq) return t.Q[i];
  if (i < nq + NAMES.forces.length) return t.R[i - nq];
  const [g, e] = entries()[i].split(".");
  return t.groups && t.groups[g] ? t.groups[g][e] : null;
}
// The names of the axes, states (Q's entries) and forces (R's), from the server (/meta,
// sim_core.names): the page keeps no copy of them.
let NAMES = null;
const namesReady = api("/meta").then((m) => { NAMES = m.names; });
// Above this many trials the page warns about optuna-dashboard's size (its study request
// measured 649 MB at 100,000 trials, 6.5 kB a trial: README, Studies of 100,000 trials).
const OPTUNA_DASHBOARD_WARN = 5000;
const OPTUNA_KB_PER_TRIAL = 6.5;
const seen = { done: -1, best: undefined, scenario: undefined };
let study = null;

// What the page holds of the study's finished trials: the server's bounded sample
// (/summary), kept across polls. Each poll asks only for what was counted since the last one
// (`seq`) and thins what it holds when the sample thins (a trial stays while its number is a
// multiple of the stride, and every improvement and the paper's trial stay for good), so a
// 100,000-trial study costs the page what a 2,000-trial one does.
const S = { seq: 0, points: new Map(), lines: new Map(), top: [], front: null,
  history: null, linesInfo: null, paperTrial: null, paper: null, bestTrial: null };

// The number of trailing zero bits of a trial number (the server's sampling level).
function level(n) {
  if (n <= 0) return 31;
  let k = 0;
  while (n % 2 === 0) { n /= 2; k++; }
  return k;
}

async function pollSummary() {
  const s = await api(`/studies/${STUDY_ID}/summary?since=${S.seq}`);
  const hl = s.history_sample.level, ll = s.lines_sample.level;
  for (const [n, p] of S.points) if (level(n) < hl && !p.improved && !p.paper) S.points.delete(n);
  for (const p of s.history) S.points.set(p.number, p);
  for (const n of S.lines.keys()) if (level(n) < ll) S.lines.delete(n);
  for (const p of s.lines) S.lines.set(p.number, p);
  S.top = s.top;
  S.front = s.front;
  S.history = s.history_sample;
  S.linesInfo = s.lines_sample;
  S.bestTrial = s.best_trial;
  S.paperTrial = s.paper_trial;
  S.seq = s.seq;
  if (S.paperTrial !== null && (!S.paper || S.paper.number !== S.paperTrial)) {
    S.paper = await api(`/studies/${STUDY_ID}/trials/${S.paperTrial}`);
  }
  return s;
}

function sortedPoints() { return [...S.points.values()].sort((a, b) => a.number - b.number); }

// "every improvement and 1 in 8 of the other 100,000 trials": what a sampled chart shows.
function sampleNote(info, what) {
  if (!info || !info.sampled) return "";
  return `sampled: ${what} and 1 in ${info.stride} of the ${info.population.toLocaleString("en")} finished trials`;
}

// The study's baseline gains: the paper's for its scenarios, a mission's own otherwise.
function baseName() { return study && study.missions && study.missions.length ? "baseline" : "paper"; }

function facts(s) {
  const dl = document.getElementById("facts");
  const items = [
    ["state", stateBadge(s.state)],
    ["progress", progressBar(s.n_done, s.n_trials)],
    ["scenarios", s.scenarios.join(", ")],
    ...(s.missions.length ? [["missions", s.missions.map((m) => `${m.name} (${m.hash.slice(0, 8)})`).join(", ")]] : []),
    ...(s.vehicle ? [["vehicle", `${s.vehicle.name} (${s.vehicle.hash.slice(0, 8)})`]] : []),
    ["sampler · objective · seed", `${s.sampler} · ${s.objective} · ${s.seed ?? "none"}`],
    ["trials", `${s.n_complete} complete, ${s.n_pruned} pruned, ${s.n_failed} failed, ${s.n_running} running, ${s.n_lost} lost`],
    ["best value", `${fmt(s.best_value)} (trial ${s.best_trial ?? "–"}); ${baseName()}'s gains ${fmt(s.paper_value)}` +
      (s.improvement ? `; ×${fmt(s.improvement, 3)} better` : "")],
    ["elapsed · ETA", `${duration(s.elapsed_s)} · ${duration(s.eta_s)}`],
  ];
  if (s.error) items.push(["error", s.error]);
  dl.replaceChildren(...items.flatMap(([k, v]) => [el("dt", { text: k }), el("dd", {}, v)]));
  document.getElementById("title").textContent = `Study ${s.id}: ${s.name}`;
  document.title = `sdre-tune · ${s.name}`;
  document.getElementById("yaml-link").href = `${API}/studies/${s.id}/export?format=yaml`;
  document.getElementById("ros2-link").href = `${API}/studies/${s.id}/export?format=ros2`;
  document.getElementById("json-link").href = `${API}/studies/${s.id}/export?format=json`;
  settingsTable(s.spec);
  addedTable(s);
  if (s.optuna_study_id !== null) {
    document.getElementById("optuna-link").href = `/dashboard/studies/${s.optuna_study_id}`;
  }
  // optuna-dashboard reads every trial of a study in one request (README: Studies of
  // 100,000 trials): say so before a user opens a large study there.
  const note = document.getElementById("optuna-note");
  note.hidden = s.n_done < OPTUNA_DASHBOARD_WARN;
  note.textContent = `optuna-dashboard loads all ${s.n_done.toLocaleString("en")} trials of this study in one ` +
    `request (about ${Math.round(s.n_done * OPTUNA_KB_PER_TRIAL / 1000)} MB, measured at ${OPTUNA_KB_PER_TRIAL} kB a trial) and slows ` +
    "down with them; the charts on this page are sampled and stay fast, and every trial is " +
    "in the paged trials API (GET /api/v1/studies/{id}/trials?offset=...&limit=500).";
  const cancel = document.getElementById("cancel");
  cancel.hidden = !["queued", "running"].includes(s.state);
}

// An adversarial study's found conditions (GET /studies/{id}: added_conditions), one row
// each: when it was found, against which trial, how bad it was for that trial, the search's
// cost, and what the condition is (its largest factor moves and its current).
let addedSeen = -1; // n_done when the conditions were last read
async function addedTable(s) {
  const card = document.getElementById("added-card");
  const adv = s.spec.conditions && s.spec.conditions.adversarial;
  card.hidden = !adv;
  if (!adv || s.n_done === addedSeen) return;
  addedSeen = s.n_done;
  // Not in the polled summary (kept small): the study itself, once per new trial.
  const found = (await api(`/studies/${STUDY_ID}`)).added_conditions || [];
  document.getElementById("added-note").textContent =
    `Every ${adv.every} trials a search of ${adv.budget} runs looks for the condition under which the current best does worst; ` +
    `each one found joins the set every later trial flies (${found.length} of at most ${adv.max_added} so far). ` +
    "The best is chosen among the trials that flew the largest set.";
  const moves = (c) => Object.entries(c.perturb).map(([k, f]) => [k, f - 1])
    .sort((a, b) => Math.abs(b[1]) - Math.abs(a[1])).slice(0, 4)
    .map(([k, d]) => `${k} ${d >= 0 ? "+" : ""}${(100 * d).toFixed(0)} %`).join(", ");
  document.getElementById("added-table").replaceChildren(
    el("thead", {}, el("tr", {}, ...["#", "at trial", "against", "score", "runs", "largest moves", "current, m/s"].map((t) => el("th", { text: t })))),
    el("tbody", {}, ...found.map((f, i) => el("tr", { "data-added": String(i + 1) },
      el("td", { class: "num", text: String(i + 1) }), el("td", { class: "num", text: String(f.trial) }),
      el("td", { class: "num", text: String(f.against) }),
      el("td", { class: "num", text: f.diverged ? "diverged" : fmt(f.score) }),
      el("td", { class: "num", text: String(f.runs) }), el("td", { text: moves(f.condition) }),
      el("td", { text: f.condition.current.map((c) => c.toFixed(2)).join(", ") })))));
}

// Every setting of the study's spec, one row per leaf (conditions.alpha, loop.delay, ...),
// in the launch form's sections, with the unit the service's schema gives it.
let specSchema = null;
const SETTING_SECTIONS = { tune: "what to tune", search: "how to search", robust: "robustness", objective: "objective" };
async function settingsTable(spec) {
  const table = document.getElementById("settings");
  if (!spec || table.dataset.done) return;
  if (!specSchema) specSchema = await fetch("/openapi.json").then((r) => r.json());
  const root = specSchema;
  const deref = (x) => {
    while (x && x.$ref) x = root.components.schemas[x.$ref.split("/").pop()];
    if (x && x.anyOf) { const xs = x.anyOf.filter((y) => y.type !== "null"); if (xs.length === 1) return Object.assign({}, x, deref(xs[0])); }
    return x || {};
  };
  const rows = [];
  const walk = (schema, value, prefix, group) => {
    for (const [key, raw] of Object.entries(schema.properties)) {
      const s = deref(raw);
      const path = prefix + key;
      const g = group || raw["x-group"] || "tune";
      const v = value ? value[key] : undefined;
      if (s.type === "object" && s.properties && v !== null && v !== undefined) { walk(s, v, path + ".", g); continue; }
      const shown = v === undefined || v === null ? "unset" : typeof v === "object" ? JSON.stringify(v) : String(v);
      rows.push([g, path, shown, s["x-unit"] || raw["x-unit"] || "", raw.description || s.description || ""]);
    }
  };
  walk(deref(root.components.schemas.StudyIn), spec, "", null);
  const order = Object.keys(SETTING_SECTIONS);
  rows.sort((a, b) => order.indexOf(a[0]) - order.indexOf(b[0]));
  table.replaceChildren(
    el("thead", {}, el("tr", {}, ...["section", "setting", "value", "unit"].map((t) => el("th", { text: t })))),
    el("tbody", {}, ...rows.map(([g, path, v, unit, help]) => el("tr", { "data-setting": path, title: help },
      el("td", { text: SETTING_SECTIONS[g] || g }), el("td", {}, el("code", { text: path })),
      el("td", { class: "num", text: v }), el("td", { text: unit })))));
  // Say where the search started and, for a robust study, why its space is narrower.
  const notes = [];
  if (spec.conditions) notes.push("A robust study: its space defaults to factor 10 around the baseline and a Q scale in [0.1, 1000] (the nominal default, x/÷1000, is mostly candidates too stiff on some condition); the values above are the ones it searched.");
  if (spec.warm_start) notes.push(`Warm-started from ${spec.warm_start}: that study's best candidates were enqueued after the baseline (weights carried relative to each study's baseline).`);
  const cap = el("caption", { id: "settings-note", text: notes.join(" ") });
  cap.hidden = notes.length === 0;
  table.prepend(cap);
  table.dataset.done = "1";
}

// Completed trials that ran (a failed candidate is counted "fail" even if Optuna has it complete).
function ran(t) { return t.state === "complete" && t.values; }

function historyPlot() {
  const done = sortedPoints().filter(ran);
  const x = done.map((t) => t.number);
  const y = done.map((t) => t.values[0]);
  const bestX = [], bestY = [];
  let best = Infinity;
  for (const t of done) {
    if (t.values[0] < best) best = t.values[0];
    bestX.push(t.number);
    bestY.push(best);
  }
  const paper = done.filter((t) => t.paper);
  const data = [
    { x, y, mode: "markers", type: "scatter", name: "trial", marker: { size: 5, color: "#7a8ca3" } },
    { x: bestX, y: bestY, mode: "lines", type: "scatter", name: "best so far", line: { color: "#1f6feb", width: 2, shape: "hv" } },
    { x: paper.map((t) => t.number), y: paper.map((t) => t.values[0]), mode: "markers", type: "scatter",
      name: `${baseName()}'s gains`, marker: { size: 11, symbol: "star", color: "#cf222e" } },
  ];
  const note = sampleNote(S.history, "every improvement");
  document.getElementById("history-note").textContent = note;
  Plotly.react("history", data, layout({
    xaxis: { title: { text: "trial" } },
    yaxis: { title: { text: study.objective === "multi" ? "tracking error (÷ paper)" : "objective" }, type: "log" },
    annotations: [{ xref: "paper", yref: "paper", x: 1, y: 1.08, showarrow: false,
      text: `${study.n_pruned} pruned, ${study.n_failed} failed (not drawn)`, font: { size: 11, color: "#5d6b7a" } }],
  }), PLOT_CONFIG);
}

function weightsPlot() {
  const byNumber = new Map([...S.lines.values()].map((t) => [t.number, t]));
  for (const t of S.top) byNumber.set(t.number, t);
  const done = [...byNumber.values()].filter((t) => ran(t) && t.weights);
  if (!done.length) return;
  const vals = done.map((t) => t.values[0]);
  // log10 of the gains (they span decades); a group's entries as they are (any sign).
  const nGains = NAMES.states.length + NAMES.forces.length;
  const dims = entries().map((name, i) => ({
    label: name,
    values: done.map((t) => (i < nGains ? Math.log10(t.weights[i]) : t.weights[i])),
  }));
  // log10 of the objective: one poor trial would otherwise wash every other colour out.
  const logVals = vals.map((v) => Math.log10(Math.max(v, 1e-12)));
  dims.push({ label: "log10 objective", values: logVals });
  const note = sampleNote(S.linesInfo, `the ${S.top.length} best`);
  document.getElementById("weights-note").textContent = note;
  Plotly.react("weights", [{
    type: "parcoords",
    line: { color: logVals, colorscale: "Viridis", reversescale: true, showscale: true,
      colorbar: { title: { text: "log10 value" } } },
    dimensions: dims,
    labelangle: -30,
    labelfont: { size: 11 },
    tickfont: { size: 9 },
  }], layout({ margin: { l: 50, r: 70, t: 70, b: 20 } }), PLOT_CONFIG);
}

function paretoPlot() {
  if (study.objective !== "multi") return;
  document.getElementById("pareto-card").hidden = false;
  const front = new Set((S.front || []).map((p) => p.number));
  const done = sortedPoints().filter((t) => ran(t) && t.values.length === 2 && !front.has(t.number));
  const trace = (ts, name, marker) => ({
    x: ts.map((t) => t.values[0]), y: ts.map((t) => t.values[1]), text: ts.map((t) => "trial " + t.number),
    mode: "markers", type: "scatter", name, marker,
  });
  const members = S.front || [];
  Plotly.react("pareto", [
    trace(done.filter((t) => !t.paper), "trial", { size: 5, color: "#9fb0c3" }),
    trace(members.filter((t) => !t.paper), "Pareto front", { size: 8, color: "#1f6feb" }),
    trace([...done, ...members].filter((t) => t.paper), `${baseName()}'s gains`, { size: 13, symbol: "star", color: "#cf222e" }),
  ], layout({
    xaxis: { title: { text: "tracking error (÷ paper)" }, type: "log" },
    yaxis: { title: { text: "control energy (÷ paper)" }, type: "log" },
    annotations: [{ xref: "paper", yref: "paper", x: 1, y: 1.08, showarrow: false,
      text: sampleNote(S.history, "the whole front"), font: { size: 11, color: "#5d6b7a" } }],
  }), PLOT_CONFIG);
}

function gainsTable(best) {
  const box = document.getElementById("gains");
  if (!best) {
    box.replaceChildren(el("p", { class: "muted", text: "No completed trial yet." }));
    return;
  }
  const paper = S.paper && S.paper.Q ? S.paper : null;
  const head = el("tr", {}, el("th", { text: "entry" }), el("th", { class: "num", text: "best (trial " + best.trial + ")" }),
    el("th", { class: "num", text: baseName() }));
  const rows = entries().map((name, i) => {
    const v = entryValue(best, i);
    const p = paper ? entryValue(paper, i) : null;
    return el("tr", {}, el("td", { text: name }), el("td", { class: "num", text: fmt(v, 4) }),
      el("td", { class: "num", text: fmt(p, 4) }));
  });
  const table = el("table", { id: "gains-table" }, el("thead", {}, head), el("tbody", {}, ...rows));
  box.replaceChildren(table);
}

async function trajectory(number, scenario) {
  let r = await api(`/studies/${STUDY_ID}/trials/${number}/trajectory?scenario=${encodeURIComponent(scenario)}`);
  // A run over the inline budget is a job (202): its result is the same answer, once done.
  while (r && r.url && (r.state === "queued" || r.state === "running")) {
    await new Promise((res) => setTimeout(res, 1000));
    r = await api(`/jobs/${r.id}`);
  }
  if (r && r.url && r.kind === "simulate") {
    if (r.state !== "completed") throw new Error(`job ${r.id} ${r.state}${r.error ? ": " + r.error : ""}`);
    r = r.result;
  }
  return r.scenarios[scenario];
}

function col(rows, j) { return rows.map((r) => r[j]); }

async function runPlots(best) {
  const select = document.getElementById("scenario");
  if (!select.options.length) {
    for (const s of study.scenarios) select.append(el("option", { value: s, text: s }));
    select.addEventListener("change", () => runPlots(currentBest));
  }
  const scenario = select.value;
  const paper = S.paper && S.paper.state === "complete" ? S.paper : null;
  if (!best || !paper) return;
  const [b, p] = await Promise.all([trajectory(best.trial, scenario), trajectory(paper.number, scenario)]);
  const runs = [["best", b, "#1f6feb"], [baseName(), p, "#cf222e"]];
  Plotly.react("path", [
    { x: col(b.eta_ref, 0), y: col(b.eta_ref, 1), mode: "lines", name: "reference", line: { color: "#111", dash: "dash" } },
    ...runs.map(([name, r, c]) => ({ x: col(r.eta, 0), y: col(r.eta, 1), mode: "lines", name, line: { color: c } })),
  ], layout({ title: { text: "x-y path" }, xaxis: { title: { text: "x (m)" } },
    yaxis: { title: { text: "y (m)" }, scaleanchor: "x" } }), PLOT_CONFIG);
  // Depth over time (z down, so the axis runs downwards).
  Plotly.react("depth", [
    { x: b.t, y: col(b.eta_ref, 2), mode: "lines", name: "reference", line: { color: "#111", dash: "dash" } },
    ...runs.map(([name, r, c]) => ({ x: r.t, y: col(r.eta, 2), mode: "lines", name, line: { color: c } })),
  ], layout({ title: { text: "depth" }, xaxis: { title: { text: "t (s)" } },
    yaxis: { title: { text: "z (m, down)" }, autorange: "reversed" } }), PLOT_CONFIG);
  const err = (r, j) => r.eta.map((e, i) => e[j] - r.eta_ref[i][j]);
  const errTraces = (axes) => runs.flatMap(([name, r, c]) => axes.map(([j, label, dash]) => ({
    x: r.t, y: err(r, j), mode: "lines", name: `${label} ${name}`, line: { color: c, dash },
  })));
  const dashes = ["solid", "dot", "dash"];
  Plotly.react("pos-errors", errTraces([0, 1, 2].map((j) => [j, NAMES.axes[j], dashes[j]])),
    layout({ title: { text: "position errors" }, xaxis: { title: { text: "t (s)" } }, yaxis: { title: { text: "m" } } }), PLOT_CONFIG);
  Plotly.react("ang-errors", errTraces([3, 4, 5].map((j) => [j, NAMES.axes[j], dashes[j - 3]])),
    layout({ title: { text: "angle errors" }, xaxis: { title: { text: "t (s)" } }, yaxis: { title: { text: "rad" } } }), PLOT_CONFIG);
  const effort = (idx, labels, unit, id, title) => {
    const traces = runs.flatMap(([name, r, c]) => idx.map((j, k) => ({
      x: r.t, y: col(r.tau, j), mode: "lines", name: `${labels[k]} ${name}`, line: { color: c, dash: dashes[k] },
    })));
    const shapes = idx.flatMap((j, k) => [1, -1].map((sgn) => ({
      type: "line", xref: "paper", x0: 0, x1: 1, y0: sgn * b.tau_max[j], y1: sgn * b.tau_max[j],
      line: { color: "#9a6700", width: 1, dash: dashes[k] },
    })));
    Plotly.react(id, traces, layout({ title: { text: title + " (thruster limits in amber)" }, shapes,
      xaxis: { title: { text: "t (s)" } }, yaxis: { title: { text: unit } } }), PLOT_CONFIG);
  };
  effort([0, 1, 2], NAMES.forces.slice(0, 3), "N", "forces", "forces");
  effort([3, 4, 5], NAMES.forces.slice(3), "N m", "moments", "moments");
  errorTable(best, paper, scenario);
}

function errorTable(best, paper, scenario) {
  const mb = best.metrics && best.metrics[scenario];
  const mp = paper.metrics && paper.metrics[scenario];
  const table = document.getElementById("error-table");
  if (!mb || !mp) return;
  const head = el("tr", {}, el("th", { text: `max steady-state error, window ${mb.window.map((w) => w + " s").join("–")}` }),
    el("th", { class: "num", text: "best" }), el("th", { class: "num", text: `${baseName()}'s gains` }),
    el("th", { class: "num", text: `best ÷ ${baseName()}`, title: `The best trial's figure over the ${baseName()}'s gains' (below 1: better)` }));
  const rows = NAMES.axes.map((a) => {
    const unit = NAMES.position_axes.includes(a) ? " m" : " rad";
    return el("tr", {}, el("td", { text: a + unit }), el("td", { class: "num", text: fmt(mb.max_error[a]) }),
      el("td", { class: "num", text: fmt(mp.max_error[a]) }),
      el("td", { class: "num", text: mp.max_error[a] ? fmt(mb.max_error[a] / mp.max_error[a], 3) : "–" }));
  });
  const extra = [["control energy ∫τᵀτ dt (N² s)", mb.energy, mp.energy],
    ["peak |τ| X, Y, Z (N)", Math.max(...mb.peak_tau.slice(0, 3)), Math.max(...mp.peak_tau.slice(0, 3))],
    [`saturated steps (%), ${mb.saturation_counts === "thrusters" ? "any thruster at its limit" : "command axes at the box"}`,
      100 * mb.saturated_fraction, 100 * mp.saturated_fraction]].map(([k, x, y]) =>
    el("tr", {}, el("td", { text: k }), el("td", { class: "num", text: fmt(x) }), el("td", { class: "num", text: fmt(y) }),
      el("td", { class: "num", text: y ? fmt(x / y, 3) : "–" })));
  table.replaceChildren(el("thead", {}, head), el("tbody", {}, ...rows, ...extra));
  thrusterTable(mb, mp);
}

// Where the loop flies the vehicle's thrusters (allocation scale or lsq): per thruster, the
// share of steps the allocation held it at its limit and its peak thrust, best against the
// baseline. Hidden for a box loop, which has no thrusters to show.
function thrusterTable(mb, mp) {
  const table = document.getElementById("thruster-table");
  const tb = mb.thrusters, tp = mp.thrusters;
  table.hidden = !tb;
  if (!tb) { table.replaceChildren(); return; }
  const cap = el("caption", { text: `The best trial's thrusters: ${fmt(100 * tb.saturated_fraction)} % of steps with some thruster at its limit` +
    (tp ? ` (${baseName()}'s gains ${fmt(100 * tp.saturated_fraction)} %)` : "") });
  const head = el("tr", {}, el("th", { text: "thruster" }),
    el("th", { class: "num", text: "at its limit, best (%)" }), el("th", { class: "num", text: `at its limit, ${baseName()} (%)` }),
    el("th", { class: "num", text: "peak, best (N)" }), el("th", { class: "num", text: `peak, ${baseName()} (N)` }));
  const rows = tb.names.map((n, i) => el("tr", {}, el("td", { text: n }),
    el("td", { class: "num", text: fmt(100 * tb.saturated[i]) }),
    el("td", { class: "num", text: tp ? fmt(100 * tp.saturated[i]) : "–" }),
    el("td", { class: "num", text: fmt(tb.peak[i]) }),
    el("td", { class: "num", text: tp ? fmt(tp.peak[i]) : "–" })));
  table.replaceChildren(cap, el("thead", {}, head), el("tbody", {}, ...rows));
}

// Robust studies: per-condition distributions (box plots) of the best trial against the
// paper's gains, the worst condition, and the certification once it exists.
function robustPlots(best) {
  const card = document.getElementById("robust-card");
  const scenario = study.scenarios[0];
  const mb = best && best.metrics && best.metrics[scenario];
  const paper = S.paper && S.paper.metrics ? S.paper : null;
  const mp = paper && paper.metrics[scenario];
  if (!mb || !mb.conditions || !mp || !mp.conditions) { card.hidden = true; return; }
  card.hidden = false;
  const agg = mb.aggregate || {};
  document.getElementById("robust-note").textContent =
    `${mb.conditions.length} conditions of ${scenario}, aggregated by ${agg.kind}` +
    (agg.kind === "cvar" ? ` at ${agg.alpha}` : "") +
    `; the best trial's worst condition is #${mb.worst_condition} (its run is the one plotted below).`;
  const box = (id, key, title, unit, scale) => {
    const trace = (m, name, color) => ({
      y: m.conditions.map((c) => c[key] * scale), type: "box", name, boxpoints: "all",
      jitter: 0.4, pointpos: 0, marker: { color, size: 4 }, line: { color },
    });
    Plotly.react(id, [trace(mb, `trial ${best.trial}`, "#0969da"), trace(mp, "paper", "#6e7781")],
      layout({ title: { text: title }, yaxis: { title: { text: unit } }, showlegend: false }), PLOT_CONFIG);
  };
  box("cond-position", "position", "max position error per condition", "m", 1);
  box("cond-yaw", "yaw", "yaw error per condition", "rad", 1);
  box("cond-variation", "variation", "command variation per condition", "kN/s", 1e-3);
  const table = document.getElementById("cert-table");
  const cert = best.certification;
  certifyControl(best);
  if (!cert) {
    table.replaceChildren(el("caption", { text: "no certification yet: certify the best trial below (or sdre-tune studies certify)" }));
    return;
  }
  const labels = Object.keys(cert.gains);
  const head = el("tr", {}, el("th", { text: `certified on ${cert.conditions} held-out conditions (seed ${cert.seed})` }),
    ...labels.map((l) => el("th", { class: "num", text: l })));
  const rows = [];
  // kN/s as in the box plots above: one unit per quantity on the page.
  for (const [metric, unit, scale] of [["position", "m", 1], ["yaw", "rad", 1], ["variation", "kN/s", 1e-3]]) {
    for (const q of ["median", "p99"]) {
      rows.push(el("tr", {}, el("td", { text: `${metric} ${q} (${unit})` }),
        ...labels.map((l) => el("td", { class: "num", text: fmt(cert.gains[l].metrics[metric][q] * scale) }))));
    }
  }
  if (labels.every((l) => cert.gains[l].worst_case)) {
    // The worst case a search found within the ranges (tuner.adversary), beside the percentiles.
    for (const [metric, unit] of [["position", "m"], ["yaw", "rad"]]) {
      rows.push(el("tr", { "data-worst": metric }, el("td", { text: `${metric} worst case found (${unit}; ${cert.gains[labels[0]].worst_case.runs} runs)` }),
        ...labels.map((l) => { const w = cert.gains[l].worst_case; return el("td", { class: "num", text: w.diverged ? "diverged" : fmt(w[metric]) }); })));
    }
  }
  if (cert.spec && Object.keys(cert.spec).length) {
    rows.push(el("tr", {}, el("td", { text: "meets " + Object.entries(cert.spec).map(([k, v]) => `${k} ≤ ${v}`).join(", ") }),
      ...labels.map((l) => el("td", { class: "num", text: fmt(100 * cert.gains[l].meets_spec, 3) + " %" }))));
    rows.push(el("tr", {}, el("td", { text: `violation probability ≤ (${Math.round(100 * cert.confidence)} % confidence)` }),
      ...labels.map((l) => el("td", { class: "num", text: fmt(cert.gains[l].violation_bound, 3) }))));
  }
  table.replaceChildren(el("thead", {}, head), el("tbody", {}, ...rows));
}

// The certify control: queues a certification of the best trial as a job (the service's
// workers run it in chunks) and follows its progress; the table is redrawn when it is done.
let certifying = null; // the job being followed, if any
function certifyControl(best) {
  const form = document.getElementById("certify-form");
  form.hidden = false;
  form.dataset.trial = String(best.trial);
  if (form.dataset.ready) return;
  form.dataset.ready = "1";
  const status = document.getElementById("certify-status");
  const button = document.getElementById("certify-run");
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    if (certifying) return;
    const n = Number(document.getElementById("certify-n").value);
    const spec = {};
    for (const part of document.getElementById("certify-spec").value.split(",")) {
      const [k, v] = part.split("<=").map((x) => x.trim());
      if (k && v) spec[k] = Number(v);
    }
    const trial = Number(form.dataset.trial);
    button.disabled = true;
    try {
      let job = await api(`/studies/${STUDY_ID}/trials/${trial}/certify`, {
        method: "POST", body: JSON.stringify({ conditions: n, spec, worst_case: Number(document.getElementById("certify-worst").value || 0) }),
      });
      certifying = job;
      while (job.state === "queued" || job.state === "running") {
        status.replaceChildren(`job ${job.id} ${job.state}: ${job.progress.done} of ${job.progress.total} conditions `,
          progressBar(job.progress.done, job.progress.total));
        await new Promise((r) => setTimeout(r, 1000));
        job = await api(`/jobs/${job.id}`);
      }
      if (job.state !== "completed") throw new Error(`job ${job.id} ${job.state}${job.error ? ": " + job.error : ""}`);
      status.textContent = `job ${job.id} completed: ${job.progress.total} conditions`;
      const fresh = await api(`/studies/${STUDY_ID}/best?trial=${trial}`);
      robustPlots(fresh);
    } catch (e) {
      status.textContent = `certification not run: ${e.message}`;
    } finally {
      certifying = null;
      button.disabled = false;
    }
  });
}

// Plotly loads after this script (study.html: async), so that the facts and the best gains
// need not wait for its parse; every chart waits for it.
const plotlyReady = new Promise((resolve, reject) => {
  if (window.Plotly) { resolve(); return; }
  const tag = document.getElementById("plotly-js");
  tag.addEventListener("load", () => resolve());
  tag.addEventListener("error", () => reject(new Error("the chart library (/assets/plotly.min.js) did not load")));
});

// The parallel coordinates are drawn only while they are on screen (or nearly): a WebGL
// chart, the page's costliest draw (3.3-4.2 s of the main thread at 100,000 trials in the
// software-rendered Chromium of the README's Intel machine, against 0.5 s for the history),
// and it sits below the fold, so a page that drew it at once was frozen until it had.
let weightsInView = false;
let weightsStale = false;

function drawWeights() {
  weightsStale = false;
  weightsPlot();
}

new IntersectionObserver((entries) => {
  weightsInView = entries.some((e) => e.isIntersecting);
  if (weightsInView && weightsStale && weightsNearView()) plotlyReady.then(drawWeights, () => {});
}, { rootMargin: "200px" }).observe(document.getElementById("weights"));

// Whether the chart is on screen or within the observer's margin now, from the layout
// itself. Why not the observer's flag alone: before the other charts are drawn the chart
// sits at the top of an empty page, in view, and the observer's word that it has been
// pushed below the fold can come after the first draw asks (a CI run drew it at load).
function weightsNearView() {
  const r = document.getElementById("weights").getBoundingClientRect();
  return r.top < window.innerHeight + 200 && r.bottom > -200;
}

let currentBest = null;
let polling = false; // a poll never starts while the last one is still running

async function refresh() {
  if (polling) return;
  polling = true;
  const msg = document.getElementById("msg");
  try {
    await namesReady;
    const s = await pollSummary();
    study = s.study;
    facts(study);
    if (study.n_done === seen.done && seen.best !== undefined) return;
    seen.done = study.n_done;
    // Only ask for the best trial once there is one (a 409 would show in the console);
    // asked before the charts are drawn, so that the server works while the browser draws.
    // The best gains are a table, drawn as soon as they arrive, Plotly or not.
    const bestP = (S.bestTrial !== null ? api(`/studies/${STUDY_ID}/best`) : Promise.resolve(null))
      .then((b) => { gainsTable(b); return b; });
    await plotlyReady;
    historyPlot();
    paretoPlot();
    const best = await bestP;
    currentBest = best;
    robustPlots(best);
    const key = best ? best.trial : null;
    if (key !== seen.best) {
      seen.best = key;
      await runPlots(best);
    }
    weightsStale = true;
    if (weightsInView) {
      // A frame first, so that what is drawn so far is painted before it blocks the main thread.
      await new Promise((r) => requestAnimationFrame(() => setTimeout(r, 0)));
      if (weightsNearView()) drawWeights(); // else the observer draws it when scrolled to
    }
    msg.textContent = "";
  } catch (e) {
    msg.className = "msg error";
    msg.textContent = e.message;
  } finally {
    polling = false;
  }
}

document.getElementById("cancel").addEventListener("click", async () => {
  try { await api(`/studies/${STUDY_ID}/cancel`, { method: "POST" }); } catch (e) {
    document.getElementById("msg").textContent = e.message;
  }
  refresh();
});

showHealth();
refresh();
setInterval(refresh, 2000);
