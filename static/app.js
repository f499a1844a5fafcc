// seamsim browser page: no build step, no external resources.
"use strict";

const $ = (sel) => document.querySelector(sel);
const PAGE = 10;
// fields with their own controls (catalogue selects, files); every other job option is built from
// GET /api/options into "More options"
const OWN = ["body", "fabric"];
const OPEN_GROUPS = ["job", "assembly"];
let offset = 0;
let pollTimer = null;
let viewing = null;

function esc(s) {
  return String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
}

async function getJSON(url) {
  const r = await fetch(url, { cache: "no-store" });
  if (!r.ok) throw new Error(`${url}: HTTP ${r.status}`);
  return r.json();
}

// ------------------------------------------------------------------ catalogue
async function loadCatalogue() {
  const [patterns, bodies, fabrics] = await Promise.all([
    getJSON("/api/patterns"), getJSON("/api/bodies"), getJSON("/api/fabrics")]);
  const pSel = $("#pattern-name");
  for (const p of patterns) {
    const o = document.createElement("option");
    o.value = p.name;
    o.textContent = p.valid ? `${p.name} — ${p.pieces} pieces, ${p.seams} seams` : `${p.name} (invalid)`;
    pSel.appendChild(o);
  }
  const bSel = $("#body");
  for (const b of bodies) {
    const o = document.createElement("option");
    o.value = b.name;
    o.textContent = b.name === "upload" ? "upload a mesh…" : b.name;
    o.dataset.description = b.description || "";
    bSel.appendChild(o);
  }
  bSel.value = "default";
  const fSel = $("#fabric");
  for (const f of fabrics) {
    const o = document.createElement("option");
    o.value = f.name;
    o.textContent = `${f.name} (${Math.round(f.areal_density_kg_m2 * 1000)} g/m²)`;
    o.dataset.description = f.description || "";
    fSel.appendChild(o);
  }
  onBodyChange();
  onFabricChange();
}

function onBodyChange() {
  const sel = $("#body");
  const opt = sel.selectedOptions[0];
  $("#body-mesh").hidden = sel.value !== "upload";
  $("#body-hint").textContent = opt ? opt.dataset.description : "";
}

function onFabricChange() {
  const opt = $("#fabric").selectedOptions[0];
  $("#fabric-hint").textContent = opt && opt.value ? opt.dataset.description : "";
}

// ------------------------------------------------------------------ options form
function optionId(name) {
  return name.replace(/_/g, "-");
}

function optionLabel(o) {
  const label = document.createElement("label");
  label.htmlFor = optionId(o.name);
  label.textContent = (o.unit === "s" ? o.name.replace(/_s$/, "") : o.name).replace(/_/g, " ");
  if (o.unit) {
    const u = document.createElement("span");
    u.className = "unit";
    u.textContent = ` (${o.unit})`;
    label.appendChild(u);
  }
  return label;
}

function defaultText(o) {
  if (o.default === null || o.default === undefined) return o.none || "default";
  if (o.type === "bool") return o.default ? "on" : "off";
  return String(o.default);
}

function optionControl(o) {
  let el;
  if (o.type === "bool" || o.choices.length) {
    el = document.createElement("select");
    const values = o.type === "bool" ? [["true", "on"], ["false", "off"]] : o.choices.map((c) => [c, c]);
    for (const [value, text] of [["", `default (${defaultText(o)})`]].concat(values)) {
      const opt = document.createElement("option");
      opt.value = value;
      opt.textContent = text;
      el.appendChild(opt);
    }
  } else {
    el = document.createElement("input");
    el.placeholder = defaultText(o);
    if (o.type === "int" || o.type === "float") {
      el.type = "number";
      el.step = o.type === "int" ? "1" : "any";
      if (o.lo !== null) el.min = String(o.lo);
      if (o.hi !== null) el.max = String(o.hi);
    } else {
      el.type = "text";
      el.maxLength = o.name === "name" ? 120 : 200;
    }
  }
  el.id = optionId(o.name);
  el.name = o.name;
  el.dataset.option = o.name;
  el.title = o.help;
  return el;
}

function optionField(o) {
  const div = document.createElement("div");
  div.className = "field";
  div.dataset.field = o.name;
  div.appendChild(optionLabel(o));
  div.appendChild(optionControl(o));
  const hint = document.createElement("div");
  hint.className = "hint";
  hint.textContent = o.help + (o.bounds && !o.choices.length ? ` — ${o.bounds}` : "");
  div.appendChild(hint);
  const ul = document.createElement("ul");
  ul.className = "errors";
  ul.id = `err-${o.name}`;
  div.appendChild(ul);
  return div;
}

async function loadOptions() {
  const options = await getJSON("/api/options");
  const box = $("#more-options");
  box.innerHTML = "";
  const groups = new Map();
  for (const o of options) {
    if (OWN.includes(o.name)) continue;
    if (!groups.has(o.group)) {  // one fold per group; the job's and the assembly's open
      const fold = document.createElement("details");
      fold.className = "group";
      fold.dataset.group = o.group;
      fold.open = OPEN_GROUPS.includes(o.group);
      const summary = document.createElement("summary");
      summary.textContent = `${o.group} options`;
      fold.appendChild(summary);
      box.appendChild(fold);
      groups.set(o.group, fold);
    }
    groups.get(o.group).appendChild(optionField(o));
  }
}

// ------------------------------------------------------------------ form
function clearProblems() {
  document.querySelectorAll("ul.errors").forEach((ul) => { ul.innerHTML = ""; });
  $("#pattern-summary").textContent = "";
  document.querySelectorAll(".field.has-error").forEach((el) => el.classList.remove("has-error"));
  $("#form-message").textContent = "";
  $("#form-message").className = "message";
}

function showProblems(problems) {
  for (const p of problems) {
    const ul = $(`#err-${p.field}`) || $("#err-general");
    const li = document.createElement("li");
    li.className = p.level;
    li.textContent = p.text;
    ul.appendChild(li);
    if (p.level === "error") {
      const field = ul.closest(".field");
      if (field) field.classList.add("has-error");
      for (let det = ul.closest("details"); det; det = det.parentElement.closest("details")) det.open = true;
    }
  }
}

function message(text, kind) {
  const m = $("#form-message");
  m.textContent = text;
  m.className = `message ${kind || ""}`;
}

function formData() {
  const fd = new FormData();
  const file = $("#pattern-file").files[0];
  if (file) fd.append("pattern", file, file.name);
  else if ($("#pattern-name").value) fd.append("pattern_name", $("#pattern-name").value);
  const body = $("#body").value;
  fd.append("body", body);
  if (body === "upload" && $("#body-mesh").files[0]) {
    const m = $("#body-mesh").files[0];
    fd.append("body_mesh", m, m.name);
  }
  const fabric = $("#fabric").value;
  if (fabric !== "") fd.append("fabric", fabric);
  // every option the user set, under its JobOptions name (left empty: the default)
  document.querySelectorAll("[data-option]").forEach((el) => {
    const v = el.value.trim();
    if (v !== "") fd.append(el.dataset.option, v);
  });
  return fd;
}

async function send(url) {
  clearProblems();
  const fd = formData();
  if (!fd.has("pattern") && !fd.has("pattern_name")) {
    showProblems([{ level: "error", field: "pattern", text: "choose a pattern file or a bundled pattern" }]);
    return null;
  }
  let r;
  try {
    r = await fetch(url, { method: "POST", body: fd });
  } catch (e) {
    message(`cannot reach the service: ${e}`, "error");
    return null;
  }
  let data = {};
  try { data = await r.json(); } catch (e) { /* not JSON */ }
  if (r.status === 422) {
    showProblems(data.problems || [{ level: "error", field: "general", text: JSON.stringify(data.detail) }]);
    const n = (data.problems || []).filter((p) => p.level === "error").length;
    message(`${n} problem${n === 1 ? "" : "s"} — see the fields above`, "error");
    return null;
  }
  if (r.status === 429) {
    const after = r.headers.get("Retry-After");
    message(`${data.detail || "the queue is full"} (Retry-After: ${after} s)`, "error");
    return null;
  }
  if (!r.ok) {
    message(`${r.status}: ${typeof data.detail === "string" ? data.detail : JSON.stringify(data.detail || data)}`, "error");
    return null;
  }
  return { status: r.status, data };
}

async function onSubmit(ev) {
  ev.preventDefault();
  const btn = $("#submit");
  btn.disabled = true;
  try {
    const res = await send("/api/jobs");
    if (res) {
      if (res.data.warnings && res.data.warnings.length) showProblems(res.data.warnings);
      message(`job ${res.data.id} queued`, "ok");
      offset = 0;
      await refreshJobs();
    }
  } finally {
    btn.disabled = false;
  }
}

async function onValidate() {
  const res = await send("/api/validate");
  if (res) {
    showProblems(res.data.problems || []);
    $("#pattern-summary").textContent = res.data.summary || "";
    message(`valid — about ${res.data.particles_estimate.toLocaleString()} particles`, "ok");
  }
}

// ------------------------------------------------------------------ jobs
function fmt(v, digits, unit) {
  if (v === null || v === undefined) return "–";
  return `${Number(v).toFixed(digits)}${unit || ""}`;
}

function jobRow(j) {
  const pct = Math.round(100 * (j.progress || 0));
  const state = j.paused ? "paused" : j.state;
  const links = [];
  links.push(`<button type="button" class="secondary small" data-view="${esc(j.id)}" data-name="${esc(j.name)}">view</button>`);
  if (j.state === "done") {
    links.push(`<a href="${j.urls.result_glb}" download>GLB</a>`, `<a href="${j.urls.result_obj}" download>OBJ</a>`,
      `<a href="${j.urls.result_ply}" download>PLY</a>`, `<a href="${j.urls.metrics}" target="_blank">metrics</a>`);
  }
  if (j.state === "queued" || j.state === "running") {
    links.push(`<button type="button" class="secondary small" data-cancel="${esc(j.id)}">cancel</button>`);
  }
  const sps = j.state === "running" || j.state === "done" ? Math.round(j.steps_per_s).toLocaleString() : "–";
  const extra = j.state === "queued" && j.queue_position !== null ? ` #${j.queue_position + 1}` : "";
  return `<tr data-job="${esc(j.id)}" data-state="${esc(j.state)}">
    <td><div class="job-name">${esc(j.name)}</div><div class="job-id">${esc(j.id)}</div>
      ${j.error ? `<div class="job-error">${esc(j.error)}</div>` : ""}</td>
    <td><span class="state ${esc(j.state)}">${esc(state)}${extra}</span>${j.stage && j.state === "running" ? `<div class="hint">${esc(j.stage)}</div>` : ""}</td>
    <td><div class="bar ${esc(j.state)}" role="progressbar" aria-valuenow="${pct}" aria-valuemin="0" aria-valuemax="100"><span style="width:${pct}%"></span><em>${pct} %</em></div></td>
    <td class="num">${fmt(j.sim_time_s, 2, " s")}</td>
    <td class="num">${sps}</td>
    <td class="num">${fmt(j.seam_gap_mm, 2, " mm")}</td>
    <td class="links">${links.join(" ")}</td></tr>`;
}

async function refreshJobs() {
  let data;
  try {
    data = await getJSON(`/api/jobs?offset=${offset}&limit=${PAGE}`);
  } catch (e) {
    schedule(3000);
    return;
  }
  const tbody = $("#job-rows");
  tbody.innerHTML = data.items.length ? data.items.map(jobRow).join("") :
    '<tr class="empty"><td colspan="7">no jobs yet</td></tr>';
  $("#prev").disabled = offset === 0;
  $("#next").disabled = !data.next;
  const last = Math.min(data.total, offset + data.items.length);
  $("#page-info").textContent = data.total ? `${offset + 1}–${last} of ${data.total}` : "";
  const active = data.items.some((j) => j.state === "running" || j.state === "queued");
  schedule(active ? 1000 : 4000);
}

function schedule(ms) {
  clearTimeout(pollTimer);
  pollTimer = setTimeout(refreshJobs, ms);
}

async function onJobsClick(ev) {
  const v = ev.target.closest("[data-view]");
  if (v) {
    openViewer(v.dataset.view, v.dataset.name);
    return;
  }
  const c = ev.target.closest("[data-cancel]");
  if (c) {
    c.disabled = true;
    await fetch(`/api/jobs/${c.dataset.cancel}`, { method: "DELETE" });
    refreshJobs();
  }
}

function openViewer(id, name) {
  const url = `/view/${id}/`;
  viewing = id;
  $("#viewer").hidden = false;
  $("#viewer-title").textContent = `Live view — ${name || id}`;
  $("#viewer-open").href = url;
  const frame = $("#viewer-frame");
  if (!frame.src.endsWith(url)) frame.src = url;
  $("#viewer").scrollIntoView({ behavior: "smooth", block: "start" });
}

function closeViewer() {
  viewing = null;
  $("#viewer-frame").src = "about:blank";
  $("#viewer").hidden = true;
}

// ------------------------------------------------------------------ start
window.addEventListener("DOMContentLoaded", () => {
  $("#job-form").addEventListener("submit", onSubmit);
  $("#validate").addEventListener("click", onValidate);
  $("#body").addEventListener("change", onBodyChange);
  $("#fabric").addEventListener("change", onFabricChange);
  $("#pattern-file").addEventListener("change", () => {
    if ($("#pattern-file").files.length) { $("#pattern-name").value = ""; onValidate(); }
  });
  $("#pattern-name").addEventListener("change", () => {
    if ($("#pattern-name").value) { $("#pattern-file").value = ""; onValidate(); }
  });
  $("#job-rows").addEventListener("click", onJobsClick);
  $("#prev").addEventListener("click", () => { offset = Math.max(0, offset - PAGE); refreshJobs(); });
  $("#next").addEventListener("click", () => { offset += PAGE; refreshJobs(); });
  $("#viewer-close").addEventListener("click", closeViewer);
  loadCatalogue().catch((e) => message(`cannot load the catalogue: ${e}`, "error"));
  loadOptions().catch((e) => message(`cannot load the options: ${e}`, "error"));
  refreshJobs();
});
