// The index page's vehicle fits: the identification jobs with links to their pages, and a
// form that uploads a log to POST /identify.
"use strict";

const FITS_POLL_MS = 5000;

async function refreshFits() {
  const body = document.querySelector("#fit-jobs tbody");
  try {
    const page = await api("/jobs?kind=identify&limit=50");
    body.replaceChildren(...page.items.map((j) => el("tr", { "data-job": String(j.id) },
      el("td", { text: String(j.id) }),
      el("td", {}, stateBadge(j.state)),
      el("td", { text: new Date(j.created_at).toLocaleString() }),
      el("td", { class: "muted", text: j.error || "" }),
      el("td", {}, el("a", { href: `/fits/${j.id}`, text: "open" })))));
    document.getElementById("fits-empty").hidden = page.items.length > 0;
  } catch (e) {
    document.getElementById("identify-msg").textContent = "Could not list the fits: " + e.message;
  }
}

async function fillVehicles() {
  const select = document.querySelector("#identify-form select[name=vehicle]");
  const lib = await api("/vehicles");
  select.replaceChildren(...lib.items.map((v) => el("option", {
    value: v.bundled ? v.name : v.hash, text: v.bundled ? v.name : `${v.name} (uploaded)` })));
  const blue = lib.items.find((v) => v.name === "bluerov2-heavy-box");
  if (blue) select.value = blue.name;
}

async function submitFit(ev) {
  ev.preventDefault();
  const form = ev.target;
  const msg = document.getElementById("identify-msg");
  const file = form.log.files[0];
  const body = {
    log: await file.text(),
    vehicle: form.vehicle.value,
    fit: form.fit.value.trim() || "all",
    hold_out: Number(form.hold_out.value),
  };
  // Not form.name: that is the form's own attribute.
  const name = form.elements.namedItem("vehicle_name").value.trim();
  if (name) body.name = name;
  try {
    const job = await api("/identify", { method: "POST", body: JSON.stringify(body) });
    window.location.href = `/fits/${job.id}`;
  } catch (e) {
    msg.textContent = "Not queued: " + e.message;
    msg.className = "msg error";
  }
}

document.getElementById("identify-form").addEventListener("submit", submitFit);
fillVehicles();
refreshFits();
setInterval(refreshFits, FITS_POLL_MS);
