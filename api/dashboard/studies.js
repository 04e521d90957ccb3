// The studies list: live progress without reloads, the launch form and cancel buttons.
"use strict";

async function cancelStudy(id, button) {
  button.disabled = true;
  try {
    await api(`/studies/${id}/cancel`, { method: "POST" });
  } catch (e) {
    document.getElementById("launch-msg").textContent = e.message;
    document.getElementById("launch-msg").className = "msg error";
  }
  refresh();
}

function row(s) {
  const link = el("a", { href: `/studies/${s.id}`, text: s.name });
  const cancel = ["queued", "running"].includes(s.state)
    ? el("button", { class: "secondary", text: "cancel", onclick: (ev) => cancelStudy(s.id, ev.target) })
    : "";
  const cells = [
    el("td", { class: "num", text: String(s.id) }),
    el("td", {}, link),
    el("td", {}, stateBadge(s.state)),
    el("td", { text: s.sampler }),
    el("td", { text: s.scenarios.join(", ") }),
    el("td", {}, progressBar(s.n_done, s.n_trials)),
    el("td", { class: "num", text: fmt(s.best_value) }),
    el("td", { class: "num", text: fmt(s.paper_value) }),
    el("td", { class: "num", text: s.improvement ? "×" + fmt(s.improvement, 3) : "–" }),
    el("td", { class: "num", text: duration(s.elapsed_s) }),
    el("td", { class: "num", text: duration(s.eta_s) }),
    el("td", {}, cancel),
  ];
  const tr = el("tr", { "data-study": String(s.id) });
  tr.append(...cells);
  return tr;
}

async function refresh() {
  try {
    const page = await api("/studies?limit=100");
    const body = document.querySelector("#studies tbody");
    body.replaceChildren(...page.items.map(row));
    document.getElementById("studies-empty").hidden = page.items.length > 0;
  } catch (e) {
    document.getElementById("launch-msg").textContent = "cannot load studies: " + e.message;
  }
}

// The launch form is made from the service's schema of a study (StudyIn in /openapi.json):
// every setting of the spec, in the sections its "x-group" names, with its unit ("x-unit")
// and its description as help, so a setting added to the spec appears here with no edit
// (tests/dashboard/test_launch_form.py compares the two). An empty field keeps the default
// it shows: the body holds only what the user set.
const SECTIONS = [
  ["tune", "What to tune", "Scenarios or missions, the vehicle, the loop and the parameter groups."],
  ["search", "How to search", "The sampler, its budget and seed, the search space, the pruner."],
  ["robust", "Robustness", "Conditions every candidate flies, and how their values become one."],
  ["objective", "Objective", "What a candidate scores: the terms, their weights, the failure value."],
];
function deref(root, s) {
  while (s && s.$ref) s = root.components.schemas[s.$ref.split("/").pop()];
  return s || {};
}
// {anyOf: [X, null]} is an optional X.
function unwrap(root, s) {
  s = deref(root, s);
  if (s.anyOf) {
    const xs = s.anyOf.filter((x) => x.type !== "null");
    if (xs.length === 1) return Object.assign({}, s, deref(root, xs[0]), { anyOf: undefined, optional: true });
  }
  return s;
}
function isModel(s) { return s.type === "object" && s.properties; }
function fieldLabel(path, s, input) {
  const name = path.split(".").pop().replaceAll("_", " ");
  const unit = s["x-unit"];
  return el("label", { class: "field", "data-path": path },
    el("span", { class: "head" }, el("span", { class: "fname", text: name }),
      unit ? el("span", { class: "unit", text: ` [${unit}]` }) : ""),
    input,
    el("small", { class: "help", text: (s.description || "") }));
}
function shown(v) { return typeof v === "string" ? v : JSON.stringify(v); }
function leafInput(path, s) {
  const def = s.default !== undefined && s.default !== null ? "default: " + shown(s.default) : "unset";
  if (s.enum) {
    const sel = el("select", { name: path, "data-kind": "enum" });
    sel.append(el("option", { value: "", text: `(${def})` }));
    for (const v of s.enum) sel.append(el("option", { value: v, text: v }));
    return sel;
  }
  if (s.type === "integer" || s.type === "number") {
    return el("input", { name: path, type: "number", step: s.type === "integer" ? "1" : "any",
      "data-kind": s.type, placeholder: def });
  }
  if (s.type === "string") return el("input", { name: path, "data-kind": "string", placeholder: def });
  // Lists, mappings and unions: JSON, with the default (or an example) to start from.
  return el("input", { name: path, "data-kind": "json", class: "json", placeholder: def + " (JSON)" });
}
function buildFields(root, schema, prefix, meta) {
  const out = [];
  for (const [key, raw] of Object.entries(schema.properties)) {
    const path = prefix ? `${prefix}.${key}` : key;
    const s = unwrap(root, raw);
    if (isModel(s)) {
      const fs = el("fieldset", { class: "sub", "data-path": path },
        el("legend", { text: key.replaceAll("_", " ") }),
        el("small", { class: "help", text: raw.description || s.description || "" }));
      fs.append(...buildFields(root, s, path, meta));
      out.push(fs);
      continue;
    }
    const special = SPECIAL[path];
    const input = special ? null : leafInput(path, s);
    if (input && s["x-robust-default"] !== undefined) {
      input.dataset.nominal = input.placeholder;
      input.dataset.robust = "robust study's default: " + shown(s["x-robust-default"]);
    }
    out.push(special ? special(path, s, meta) : fieldLabel(path, s, input));
  }
  return out;
}
// Settings whose choices the service lists (/meta), or that take an upload.
const SPECIAL = {
  name: (path, s) => fieldLabel(path, s, el("input", { name: path, required: "", pattern: "[A-Za-z0-9][A-Za-z0-9._\\-]{0,99}",
    title: "1-100 letters, digits, '.', '_' or '-', starting with a letter or digit", placeholder: "spiral-path-ga" })),
  scenarios: (path, s, meta) => {
    const sel = el("select", { name: path, multiple: "", size: String(Math.min(meta.scenarios.length, 12)) });
    for (const x of meta.scenarios) sel.append(el("option", { value: x.name, text: x.name, title: x.description }));
    sel.value = meta.scenarios[0].name;
    const f = fieldLabel(path, s, sel);
    f.querySelector(".help").textContent += " Ctrl- or Cmd-click to choose several.";
    return f;
  },
  missions: (path, s, meta) => {
    const sel = el("select", { name: path, "data-kind": "mission" }, el("option", { value: "", text: "none" }));
    for (const m of meta.missions) sel.append(el("option", { value: m.hash, text: `${m.name} (${m.hash.slice(0, 8)})`, title: m.description }));
    const f = fieldLabel(path, s, sel);
    f.append(el("input", { name: "mission_file", type: "file", accept: ".yaml,.yml" }));
    f.querySelector(".help").textContent = "An uploaded mission, or a mission file (YAML) to upload; a study of a mission flies it alone.";
    return f;
  },
  vehicle: (path, s, meta) => {
    const sel = el("select", { name: path }, el("option", { value: "", text: "each scenario's own" }));
    for (const v of meta.vehicles) sel.append(el("option", { value: v.bundled ? v.name : v.hash, text: v.bundled ? v.name : `${v.name} (${v.hash.slice(0, 8)})` }));
    const f = fieldLabel(path, s, sel);
    f.append(el("input", { name: "vehicle_file", type: "file", accept: ".toml" }));
    f.querySelector(".help").textContent += " Or a vehicle file (TOML) to upload.";
    return f;
  },
  sampler: (path, s, meta) => {
    const sel = el("select", { name: path }, el("option", { value: "", text: `(default: ${s.default})` }));
    for (const x of meta.samplers) sel.append(el("option", { value: x, text: x }));
    return fieldLabel(path, s, sel);
  },
  groups: (path, s, meta) => {
    const box = el("span", { class: "checks" });
    for (const g of meta.groups.filter((g) => g.name !== "gains")) {
      box.append(el("label", { class: "check", title: g.title },
        el("input", { type: "checkbox", name: path, value: g.name }), " " + g.name));
    }
    return fieldLabel(path, s, box);
  },
};
function setPath(body, path, value) {
  const keys = path.split(".");
  let o = body;
  for (const k of keys.slice(0, -1)) o = o[k] = o[k] || {};
  o[keys[keys.length - 1]] = value;
}
// The body: every field the user set, at its place in the spec; nothing else.
function formBody(form) {
  const body = {};
  for (const f of form.querySelectorAll("#launch-fields [name]")) {
    const path = f.name;
    if (f.type === "file" || f.type === "checkbox") continue;
    if (path === "scenarios") { setPath(body, path, Array.from(f.selectedOptions).map((o) => o.value)); continue; }
    if (f.value === "") continue;
    const kind = f.dataset.kind;
    let v = f.value;
    if (kind === "integer" || kind === "number") v = Number(v);
    else if (kind === "json") {
      try { v = JSON.parse(v); } catch (e) { throw new Error(`${path}: not JSON (${e.message})`); }
    }
    setPath(body, path, kind === "mission" ? [v] : v);
  }
  const groups = Array.from(form.querySelectorAll("#launch-fields input[name=groups]:checked")).map((c) => c.value);
  if (groups.length) body.groups = groups;
  // A study of a mission flies the mission alone (the scenarios' list holds its name).
  if (body.missions) body.scenarios = [];
  return body;
}
async function setupForm() {
  const [meta, root] = await Promise.all([api("/meta"), fetch("/openapi.json").then((r) => r.json())]);
  const schema = deref(root, root.components.schemas.StudyIn);
  const form = document.getElementById("launch");
  const fields = buildFields(root, schema, "", meta);
  const holder = document.getElementById("launch-fields");
  for (const [group, title, help] of SECTIONS) {
    const fs = el("fieldset", { class: "section", "data-group": group }, el("legend", { text: title }),
      el("p", { class: "help", text: help }));
    const grid = el("div", { class: "grid" });
    grid.append(...fields.filter((f) => (schema.properties[f.dataset.path.split(".")[0]]["x-group"] || "tune") === group));
    fs.append(grid);
    holder.append(fs);
  }
  // A robust study (any robustness setting given) searches a narrower space by default
  // (tuner.space.ROBUST_SPACE): the fields that default otherwise for it say so.
  const robust = holder.querySelector('fieldset[data-group="robust"]');
  const showSpaceDefaults = () => {
    const isRobust = Array.from(robust.querySelectorAll("[name]")).some((f) => f.value !== "");
    for (const f of holder.querySelectorAll("[data-robust]")) {
      f.placeholder = isRobust ? f.dataset.robust : f.dataset.nominal;
    }
    document.getElementById("launch-kind").textContent = isRobust
      ? "A robust study: the search space defaults to x/÷10 around the baseline with a Q scale in 0.1 .. 1000."
      : "A nominal study: the search space defaults to x/÷1000 around the baseline.";
  };
  robust.addEventListener("input", showSpaceDefaults);
  robust.addEventListener("change", showSpaceDefaults);
  showSpaceDefaults();
  form.elements.token.value = token();
  form.addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const msg = document.getElementById("launch-msg");
    window.localStorage.setItem("sdre-tune-token", form.elements.token.value);
    let body;
    try {
      body = formBody(form);
      // A chosen file is uploaded first (validated and stored by hash); the study names it.
      const vfile = form.elements.vehicle_file.files[0];
      if (vfile) {
        const v = await api("/vehicles", { method: "POST", body: JSON.stringify({ toml: await vfile.text() }) });
        body.vehicle = v.hash;
      }
      const mfile = form.elements.mission_file.files[0];
      if (mfile) {
        const m = await api("/missions", { method: "POST", body: JSON.stringify({ yaml: await mfile.text() }) });
        body.missions = [m.hash];
        body.scenarios = [];
      }
      const s = await api("/studies", { method: "POST", body: JSON.stringify(body) });
      msg.className = "msg ok";
      msg.replaceChildren("queued ", el("a", { href: `/studies/${s.id}`, text: s.name }));
      refresh();
    } catch (e) {
      msg.className = "msg error";
      msg.textContent = e.message;
    }
  });
}
showHealth();
setupForm();
refresh();
setInterval(refresh, 2000);
setInterval(showHealth, 10000);
