// Station: the bays and their vans, the battery slots with each pack's state of charge, the forks,
// the swap jobs; an operator registers an arriving van (and starts its swap), cancels a job, resumes
// or aborts an interrupted one. A battery's SOC over robot time, swap history per van and battery.
// Everything shown comes from the server (GET /api/inventory, /api/swaps), polled once a second:
// the page never guesses a state the server has not confirmed.
import { get, post } from "../api.js";
import { createSvg, drawSocPlot } from "../socplot.js";
import { act, badge, clear, fmt, h, toast } from "../ui.js";

let timer = 0;
const chosen = { battery: null, van: null }; // kept across visits to the view
const ACTIVE = ["queued", "waiting_battery", "running", "interrupted"];
const CANCELABLE = ["queued", "waiting_battery", "running"];

const words = (s) => (s ? String(s).replaceAll("_", " ") : "—");
const enc = encodeURIComponent;
/** A duration in robot seconds, compact ("45 s", "12 min", "1 h 05 min"). */
function dur(sec) {
  if (sec === null || sec === undefined || !Number.isFinite(sec)) return "—";
  const v = Math.max(0, sec);
  if (v < 90) return `${Math.round(v)} s`;
  if (v < 3600) return `${Math.round(v / 60)} min`;
  const hrs = Math.floor(v / 3600);
  return `${hrs} h ${String(Math.round((v - 3600 * hrs) / 60)).padStart(2, "0")} min`;
}
const pct = (v) => (v === null || v === undefined ? "—" : `${Number(v).toFixed(0)} %`); // SOC and health are percent

/** A SOC (percent, 0..100) as a bar with its figure; colour by charge. */
function socBar(soc) {
  if (soc === null || soc === undefined) return h("span.muted", "—");
  const pct = Math.max(0, Math.min(100, soc));
  const colour = pct >= 80 ? "var(--ok)" : pct >= 40 ? "var(--warn)" : "var(--bad)";
  return h("span.socbar", { title: `state of charge ${soc.toFixed(1)} %` },
    h("span.track", h("i", { style: { width: `${pct}%`, background: colour } })),
    h("span.soc-value", `${soc.toFixed(0)} %`));
}

function chargeNote(b) {
  if (!b) return null;
  if (b.charging) return h("span.charging", { title: "charging in its slot" }, "⚡ charging", b.eta_full_s !== null && b.eta_full_s !== undefined ? ` · full in ${dur(b.eta_full_s)}` : "");
  if (b.location?.kind === "slot" && b.soc >= 99.95) return h("span.muted", "full");
  return null;
}

function where(loc) {
  if (!loc) return "—";
  return loc.kind === "forks" ? "on the forks" : `${loc.kind} ${loc.name}`;
}

export function mount(el, ctx) {
  const canRun = ctx.can("operator");
  const problem = h("div.station-problem#station-problem", { role: "alert", hidden: true });
  const bays = h("div.bays#bays");
  const slots = h("div.slots#slots");
  const forks = h("div#forks");
  const jobs = h("table.list#jobs");
  const batteries = h("table.list#batteries");
  const plot = createSvg();
  plot.id = "soc-plot";
  plot.classList.add("socplot");
  const batterySelect = h("select#battery-select", { onchange: (ev) => selectBattery(ev.target.value || null) });
  const batteryInfo = h("dl.kv#battery-info");
  const batteryHistory = h("table.list#battery-history");
  const vanSelect = h("select#van-select", { onchange: (ev) => selectVan(ev.target.value || null) });
  const vanHistory = h("table.list#van-history");
  const clock = h("span.muted#station-clock");

  const form = canRun ? vanForm() : null;
  el.append(
    h("div.page-head", h("h2", "Station"), h("span.spacer"), clock),
    problem,
    h("div.station-top",
      h("div.card", h("h3", "Bays"), bays),
      h("div.card", h("h3", "Charging slots"), slots),
      h("div.col",
        h("div.card", h("h3", "Forks"), forks),
        form ? h("div.card", h("h3", "Van arrived"), form.el)
          : h("div.locked-note", "Viewing only: registering vans and running swaps needs the operator role."))),
    h("div.card", { style: { marginTop: "14px" } }, h("h3", "Swap jobs"), h("div.scroll.jobs-scroll", jobs)),
    h("div.station-bottom",
      h("div.card",
        h("div.row", h("h3", { style: { flex: 1, margin: 0 } }, "Battery"), batterySelect),
        batteryInfo, plot, h("h3", { style: { marginTop: "12px" } }, "Swaps of this battery"), batteryHistory),
      h("div.col",
        h("div.card", h("h3", "Batteries"), h("div.scroll", { style: { maxHeight: "300px" } }, batteries)),
        h("div.card",
          h("div.row", h("h3", { style: { flex: 1, margin: 0 } }, "Van"), vanSelect),
          h("h3", { style: { marginTop: "12px" } }, "Swaps of this van"), vanHistory))));

  let inv = null;
  let swaps = [];
  const sigs = {};
  /** Re-render a section only when what it shows changed (keeps buttons and selections steady). */
  function section(name, data, render) {
    const sig = JSON.stringify(data);
    if (sigs[name] === sig) return;
    sigs[name] = sig;
    render();
  }

  /** An error the operator must read: kept on the page (not only a toast) until the next success. */
  function showProblem(message) {
    if (!message) { problem.hidden = true; problem.textContent = ""; return; }
    clear(problem, h("b", "The station refused: "), message,
      h("button.close", { type: "button", title: "dismiss", onclick: () => showProblem(null) }, "✕"));
    problem.hidden = false;
  }

  /** Run an operator action: the button is disabled meanwhile; a refusal is shown with its reason. */
  async function operate(button, fn, okMessage) {
    if (button) button.disabled = true;
    try {
      const r = await fn();
      showProblem(null);
      if (okMessage) toast(typeof okMessage === "function" ? okMessage(r) : okMessage, "ok");
      await refresh();
      return r;
    } catch (e) {
      showProblem(e.message || String(e));
      toast(e.message || String(e), "bad");
      await refresh();
      return undefined;
    } finally {
      if (button) button.disabled = false;
    }
  }

  function vanForm() {
    const plate = h("input#van-plate", { placeholder: "e.g. G-AB 123", required: true, autocomplete: "off" });
    const bay = h("select#van-bay", { required: true });
    const soc = h("input#van-soc", { type: "number", min: "0", max: "100", step: "1", placeholder: "from the configured range" });
    const submit = h("button.btn.primary#btn-van-arrived", { type: "submit", dataset: { action: "van-arrived" } }, "Register van and start swap");
    const f = h("form.col#van-form", {
      autocomplete: "off",
      onsubmit: (ev) => {
        ev.preventDefault();
        const body = { plate: plate.value.trim(), bay: bay.value };
        if (soc.value !== "") body.soc = Number(soc.value);
        operate(submit, () => arrive(body, plate));
      },
    },
    h("label", { for: "van-plate" }, "plate"), plate,
    h("label", { for: "van-bay" }, "bay"), bay,
    h("label", { for: "van-soc" }, "its battery's state of charge, % (optional)"), soc,
    submit,
    h("p.hint", "Registers the van with its pack at the bay, then queues the battery swap."));
    return { el: f, bay };
  }

  /** POST /api/vans, then POST /api/swaps; a refused swap leaves the van registered (said so). */
  async function arrive(body, plateInput) {
    await post("/api/vans", body);
    let job;
    try {
      job = await post("/api/swaps", { bay: body.bay, van: body.plate });
    } catch (e) {
      e.message = `van ${body.plate} is registered at ${body.bay}, but its swap was refused: ${e.message}`;
      throw e;
    }
    plateInput.value = "";
    form.bay.value = "";  // the next van: the first free bay (chosen when the bays are drawn)
    toast(`Van ${body.plate} at ${body.bay}: swap #${job.id} ${words(job.status)}`, "ok");
    return job;
  }

  function bayOptions(list) {
    if (!form) return;
    const keep = form.bay.value;
    clear(form.bay, list.map((b) => h("option", { value: b.name, selected: b.name === keep },
      b.van ? `${b.name} (van ${b.van})` : `${b.name} (free)`)));
    if (!list.some((b) => b.name === keep)) {
      const free = list.find((b) => !b.van);
      if (free) form.bay.value = free.name;
    }
  }

  function jobOf(id) { return swaps.find((j) => j.id === id) || null; }

  function renderBays() {
    bayOptions(inv.bays);
    clear(bays, inv.bays.length ? inv.bays.map((b) => {
      const job = b.job_id !== null && b.job_id !== undefined ? jobOf(b.job_id) : null;
      const actions = [];
      if (canRun && b.van && (!job || !ACTIVE.includes(job.status))) {
        actions.push(h("button.btn.small", {
          type: "button", dataset: { action: "start-swap" },
          onclick: (ev) => operate(ev.currentTarget, () => post("/api/swaps", { bay: b.name, van: b.van }), (j) => `Swap #${j.id} ${words(j.status)}`),
        }, "Start swap"));
        actions.push(h("button.btn.small", {
          type: "button", dataset: { action: "depart" }, title: "the van has left the bay",
          onclick: (ev) => operate(ev.currentTarget, () => post(`/api/vans/${enc(b.van)}/depart`), `Van ${b.van} departed`),
        }, "Van departed"));
      }
      return h("div.bay", { class: `bay${b.van ? " occupied" : ""}`, dataset: { bay: b.name, van: b.van || "", phase: job?.phase || "", status: job?.status || "" } },
        h("div.row", h("b", b.name), h("span.spacer"), job ? badge(words(job.status), job.status) : null),
        h("div.bay-van", b.van ? h("a.van-link", { href: "#/station", onclick: (ev) => { ev.preventDefault(); selectVan(b.van); } }, `van ${b.van}`) : h("span.muted", "no van")),
        job ? h("div.bay-phase", `#${job.id} · ${job.phase ? words(job.phase) : words(job.status)}`) : null,
        actions.length ? h("div.row.tight", actions) : null);
    }) : h("div.empty", "The map has no bays."));
  }

  function renderSlots() {
    const byId = new Map(inv.batteries.map((b) => [b.id, b]));
    clear(slots, inv.slots.length ? inv.slots.map((s) => {
      const b = s.battery_id ? byId.get(s.battery_id) : null;
      return h("div.slot", {
        class: `slot${b ? " click" : " free"}${b && b.id === chosen.battery ? " sel" : ""}`,
        dataset: { slot: s.name, battery: s.battery_id || "" },
        onclick: b ? () => selectBattery(b.id) : undefined,
      },
      h("span.slot-name", s.name),
      h("span.slot-battery", s.battery_id || h("span.muted", "empty")),
      b ? socBar(b.soc) : h("span"),
      h("span.slot-note", chargeNote(b)));
    }) : h("div.empty", "The map has no racks or shelves."));
  }

  // the inventory follows the load sensor one confirmation later: a mismatch is flagged only when
  // it outlasts a pick or drop (MISMATCH_POLLS reads in a row)
  const MISMATCH_POLLS = 3;
  let mismatchPolls = 0;

  function renderForks(mismatch) {
    const f = inv.forks || {};
    clear(forks,
      h("div.row", { dataset: { battery: f.battery_id || "", load: String(!!f.load_detected) } },
        h("b", f.battery_id ? `battery ${f.battery_id}` : "empty"), h("span.spacer"),
        badge(f.load_detected ? "load sensed" : "no load", f.load_detected ? "info" : "")),
      mismatch ? h("div.locked-note#forks-mismatch", { style: { marginTop: "8px", marginBottom: 0 } },
        f.battery_id ? `The inventory has ${f.battery_id} on the forks but the lift senses no load.`
          : "The lift senses a load but the inventory has no pack on the forks.") : null);
  }

  function jobActions(j) {
    if (!canRun) return [];
    const action = (verb, label, cls = "") => h(`button.btn.small${cls}`, {
      type: "button", dataset: { action: verb },
      onclick: (ev) => operate(ev.currentTarget, () => post(`/api/swaps/${j.id}/${verb}`), `Swap #${j.id}: ${verb} sent`),
    }, label);
    const out = [];
    if (CANCELABLE.includes(j.status)) out.push(action("cancel", "✕ Cancel", ".danger"));
    if (j.status === "interrupted") {
      out.push(action("resume", "▶ Resume"));
      out.push(h("span", { title: "set the pack down in a free slot and end the job" }, action("abort", "■ Abort to safe state", ".danger")));
    }
    return out;
  }

  function phaseChips(j) {
    return h("div.phases", (j.phases || []).map((p) => h("span.phase", {
      class: `phase ${p.status}`, dataset: { phase: p.name, status: p.status },
      title: `${words(p.name)}: ${p.status}${p.robot_t0 !== null && p.robot_t0 !== undefined && p.robot_t1 !== null && p.robot_t1 !== undefined ? ` · ${dur(p.robot_t1 - p.robot_t0)}` : ""}`,
    }, words(p.name))));
  }

  function phaseCount(j) {
    const list = j.phases || [];
    const i = list.findIndex((p) => p.name === j.phase && ["running", "failed"].includes(p.status));
    return ACTIVE.includes(j.status) && list.length && i >= 0 ? h("span.muted", ` (${i + 1}/${list.length})`) : null;
  }

  function renderJobs() {
    const active = swaps.filter((j) => ACTIVE.includes(j.status)).sort((a, b) => a.id - b.id);
    const done = swaps.filter((j) => !ACTIVE.includes(j.status)).sort((a, b) => b.id - a.id).slice(0, 10);
    const row = (j) => [
      h("tr", { class: `job ${j.status}`, dataset: { id: j.id, status: j.status, phase: j.phase || "" } },
        h("td", `#${j.id}`), h("td", j.bay), h("td", j.van),
        h("td", badge(words(j.status), j.status)), h("td.job-phase", words(j.phase), phaseCount(j)),
        h("td.mono.job-eta", { dataset: { eta: j.id } }, ""),
        h("td", j.depleted_battery_id ? `${j.depleted_battery_id} → ${j.depleted_slot || "?"}` : "—"),
        h("td", j.charged_battery_id ? `${j.charged_battery_id} ← ${j.charged_slot || "?"}` : "—"),
        h("td.muted", fmt.short(j.created_at)),
        h("td", h("div.row.tight", jobActions(j)))),
      j.reason || ACTIVE.includes(j.status) ? h("tr.job-detail", { dataset: { for: j.id } },
        h("td"), h("td", { colSpan: 9 }, ACTIVE.includes(j.status) ? phaseChips(j) : null,
          j.reason ? h("div.job-reason", { class: `job-reason ${j.status}` }, j.reason) : null)) : null,
    ];
    clear(jobs,
      h("tr", h("th", "job"), h("th", "bay"), h("th", "van"), h("th", "status"), h("th", "phase"), h("th", "ETA"),
        h("th", "depleted pack → slot"), h("th", "charged pack ← slot"), h("th", "created"), h("th", "")),
      active.length || done.length ? [active.map(row), done.map(row)] : h("tr", h("td.empty", { colSpan: 10 }, "No swap jobs yet.")));
  }

  /** ETAs change every second: written in place, so the rows (and their buttons) stay. The ETA
   * is the server's (a waiting job: when a charged pack is ready); a queued job names the one it
   * waits for; a running one shows how long it has run (robot clock). */
  function updateEtas() {
    const open = swaps.filter((j) => ACTIVE.includes(j.status)).sort((a, b) => a.id - b.id);
    for (const td of jobs.querySelectorAll("td[data-eta]")) {
      const j = jobOf(Number(td.dataset.eta));
      let text = "—";
      if (j && ACTIVE.includes(j.status)) {
        const eta = j.eta_s;
        const t0 = (j.phases || []).find((p) => p.robot_t0 !== null && p.robot_t0 !== undefined)?.robot_t0;
        if (j.status === "waiting_battery") text = eta === null || eta === undefined ? "no pack charging" : `charged pack in ${dur(eta)}`;
        else if (eta !== null && eta !== undefined) text = dur(eta);
        else if (j.status === "queued") { const ahead = open.filter((x) => x.id < j.id); text = ahead.length ? `after #${ahead[ahead.length - 1].id}` : "next"; }
        else if (j.status === "running" && t0 !== undefined && inv?.robot_time !== undefined) text = `running ${dur(inv.robot_time - t0)}`;
      }
      td.textContent = text;
    }
  }

  function renderBatteries() {
    clear(batteries,
      h("tr", h("th", "battery"), h("th", "where"), h("th", "SOC"), h("th", ""), h("th", "cycles"), h("th", "health")),
      inv.batteries.map((b) => h("tr.click", {
        class: `click${b.id === chosen.battery ? " sel" : ""}`, dataset: { battery: b.id }, onclick: () => selectBattery(b.id),
      }, h("td", { title: `serial ${b.serial}` }, h("b", b.id)), h("td", where(b.location)), h("td", socBar(b.soc)),
      h("td", chargeNote(b)), h("td", Number(b.charge_cycles).toFixed(1)), h("td", pct(b.health)))));
    const keepB = chosen.battery;
    clear(batterySelect, h("option", { value: "" }, "— battery —"),
      inv.batteries.map((b) => h("option", { value: b.id, selected: b.id === keepB }, `${b.id} (${where(b.location)})`)));
  }

  function renderVans() {
    const plates = [...new Set(inv.vans.map((v) => v.plate))];
    if (chosen.van && !plates.includes(chosen.van)) plates.push(chosen.van);
    clear(vanSelect, h("option", { value: "" }, "— van —"),
      plates.map((p) => {
        const v = inv.vans.find((x) => x.plate === p);
        const note = v ? (v.departed_at ? "departed" : `at ${v.bay}`) : "";
        return h("option", { value: p, selected: p === chosen.van }, note ? `${p} (${note})` : p);
      }));
  }

  function historyTable(table, list, who) {
    clear(table,
      h("tr", h("th", "job"), h("th", "status"), who === "van" ? h("th", "bay") : h("th", "van"),
        h("th", who === "van" ? "pack out" : "role"), h("th", who === "van" ? "pack in" : "slot"),
        h("th", "created"), h("th", "took"), h("th", "reason")),
      list.length ? list.sort((a, b) => b.id - a.id).map((j) => {
        const took = j.ended_at && j.created_at ? (Date.parse(j.ended_at) - Date.parse(j.created_at)) / 1000 : null;
        const out = j.depleted_battery_id === chosen.battery;
        return h("tr", { dataset: { id: j.id, status: j.status } },
          h("td", `#${j.id}`), h("td", badge(words(j.status), j.status)),
          h("td", who === "van" ? j.bay : j.van),
          h("td", who === "van" ? (j.depleted_battery_id || "—") : out ? "taken out of the van" : "put into the van"),
          h("td", who === "van" ? (j.charged_battery_id || "—") : (out ? j.depleted_slot : j.charged_slot) || "—"),
          h("td.muted", fmt.short(j.created_at)), h("td", took === null ? "—" : dur(took)), h("td.muted", j.reason || ""));
      }) : h("tr", h("td.empty", { colSpan: 8 }, who === "van" ? "No swaps of this van." : "No swaps of this battery.")));
  }

  async function refreshBattery() {
    const id = chosen.battery;
    if (!id) {
      clear(batteryInfo, h("dt", ""), h("dd.muted", "Choose a battery (a slot, a row of the table, or the list) to see its charge over time."));
      drawSocPlot(plot, []);
      historyTable(batteryHistory, [], "battery");
      return;
    }
    const b = inv?.batteries.find((x) => x.id === id);
    if (b) {
      clear(batteryInfo,
        h("dt", "battery"), h("dd", `${b.id} · serial ${b.serial} · ${b.capacity_kwh} kWh`),
        h("dt", "where"), h("dd", where(b.location)),
        h("dt", "charge"), h("dd", socBar(b.soc), " ", chargeNote(b)),
        h("dt", "cycles"), h("dd", `${Number(b.charge_cycles).toFixed(1)} · health ${pct(b.health)}`));
    }
    try {
      const [soc, hist] = await Promise.all([get(`/api/batteries/${enc(id)}/soc`), get(`/api/swaps?battery=${enc(id)}`)]);
      if (chosen.battery !== id) return; // another battery was chosen meanwhile
      plot.dataset.battery = id;
      drawSocPlot(plot, soc.points || []);
      historyTable(batteryHistory, hist, "battery");
    } catch (e) { showProblem(`battery ${id}: ${e.message}`); }
  }

  async function refreshVan() {
    const plate = chosen.van;
    if (!plate) { historyTable(vanHistory, [], "van"); return; }
    try {
      const hist = await get(`/api/swaps?van=${enc(plate)}`);
      if (chosen.van === plate) historyTable(vanHistory, hist, "van");
    } catch (e) { showProblem(`van ${plate}: ${e.message}`); }
  }

  function selectBattery(id) {
    chosen.battery = id;
    batterySelect.value = id || "";
    for (const n of el.querySelectorAll("[data-battery].click, .slot[data-battery]")) n.classList.toggle("sel", !!id && n.dataset.battery === id);
    refreshBattery();
  }

  function selectVan(plate) {
    chosen.van = plate;
    if (inv) renderVans();
    vanSelect.value = plate || "";
    refreshVan();
  }

  let offline = false;
  let tick = 0;
  async function refresh() {
    let i, s;
    try {
      [i, s] = await Promise.all([get("/api/inventory"), get("/api/swaps?limit=50")]);
    } catch (e) {
      offline = true;
      clock.textContent = "";
      clear(problem, h("b", "The station's state cannot be read: "), e.status === 404 ? `this server has no station API (${e.message}).` : e.message);
      problem.hidden = false;
      return;
    }
    if (offline) { offline = false; showProblem(null); }
    inv = i;
    swaps = s;
    clock.textContent = inv.robot_time !== undefined && inv.robot_time !== null ? `robot clock ${inv.robot_time.toFixed(1)} s` : "";
    const jobView = swaps.map((j) => ({ ...j, eta_s: undefined }));
    section("bays", [inv.bays, jobView.filter((j) => inv.bays.some((b) => b.job_id === j.id)).map((j) => [j.id, j.status, j.phase])], renderBays);
    section("slots", [inv.slots, inv.batteries], renderSlots);
    const f = inv.forks || {};
    mismatchPolls = !!f.battery_id !== !!f.load_detected ? mismatchPolls + 1 : 0;
    const flagged = mismatchPolls >= MISMATCH_POLLS;
    section("forks", [f, flagged], () => renderForks(flagged));
    section("jobs", jobView, renderJobs);
    updateEtas();
    section("batteries", inv.batteries, renderBatteries);
    section("vans", inv.vans, renderVans);
    // the SOC plot and histories follow more slowly (a sample a few seconds apart is enough)
    if (tick++ % 3 === 0) { refreshBattery(); refreshVan(); }
  }

  refresh().then(() => {
    if (!chosen.battery && inv?.batteries.length) selectBattery(inv.batteries[0].id);
  });
  refreshBattery();
  refreshVan();
  timer = setInterval(refresh, 1000);
}

export function unmount() {
  clearInterval(timer);
}
