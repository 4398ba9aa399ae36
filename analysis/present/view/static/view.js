// racebound view: polls the viewer's JSON API and redraws with Plotly.react (the camera
// and zoom survive updates through layout.uirevision). No other library, no network.
"use strict";
(function () {
  const FILTERS = ["scenario", "planner", "metric", "rules"];
  const POLL_MS = 500;
  const params = new URLSearchParams(location.search);
  const state = {
    filters: Object.fromEntries(FILTERS.map(f => [f, params.get(f) || ""])),
    exploration: params.get("exploration") || null,
    sample: params.get("sample") || null,
    shownSamples: -1, shownVersion: -1, compareVersion: -1, busy: false, drawing: false,
  };
  window.racebound = state; // for tests and the curious

  const $ = id => document.getElementById(id);
  const esc = s => String(s ?? "").replace(/[&<>"']/g, c => ({"&": "&amp;", "<": "&lt;",
    ">": "&gt;", '"': "&quot;", "'": "&#39;"}[c]));
  const fmt = (v, d = 3) => v === null || v === undefined ? "–" : Number(v).toFixed(d);

  const errors = {};  // kind (store, view, sample) -> message
  function setError(kind, message) {
    if (message) errors[kind] = message; else delete errors[kind];
    const box = $("error"), text = Object.values(errors).join(" · ");
    box.textContent = text; box.style.display = text ? "block" : "none";
  }

  async function getJSON(path) {
    const response = await fetch(path, {cache: "no-store"});
    let body;
    try { body = await response.json(); } catch (e) {
      throw new Error(`${path}: the viewer answered ${response.status} without JSON`);
    }
    if (!response.ok) {
      const err = new Error(body.message || `${path}: ${response.status}`);
      err.code = body.error; throw err;
    }
    return body;
  }

  function query(extra) {
    const q = new URLSearchParams();
    for (const f of FILTERS) if (state.filters[f]) q.set(f, state.filters[f]);
    for (const [k, v] of Object.entries(extra || {})) if (v) q.set(k, v);
    return q.toString();
  }

  function remember() {
    const q = query({exploration: state.exploration, sample: state.sample});
    history.replaceState(null, "", location.pathname + (q ? "?" + q : ""));
  }

  async function draw(id, fig, stamp) {
    const div = $(id);
    if (!div) return;
    if (!fig) { Plotly.purge(div); div.dataset.painted = ""; return; }
    await Plotly.react(div, fig.data, fig.layout, {responsive: true, displaylogo: false});
    if (fig.frames && fig.frames.length) await Plotly.addFrames(div, fig.frames);
    div.dataset.painted = String(stamp);
  }

  function renderFilters(options) {
    const box = $("filters");
    if (!box.dataset.built) {
      box.innerHTML = FILTERS.map(f => `<label>${f} <select id="filter-${f}"></select></label>`)
        .join("");
      for (const f of FILTERS) $(`filter-${f}`).addEventListener("change", e => {
        state.filters[f] = e.target.value; state.shownVersion = -1; state.compareVersion = -1;
        remember(); tick(true);
      });
      box.dataset.built = "1";
    }
    for (const f of FILTERS) {
      const sel = $(`filter-${f}`);
      const values = options[f] || [];
      const want = ["", ...values];
      if (sel.options.length !== want.length || want.some((v, i) => sel.options[i].value !== v)) {
        sel.innerHTML = want.map(v => `<option value="${esc(v)}">${v ? esc(v) : "all"}</option>`)
          .join("");
      }
      sel.value = state.filters[f];
    }
  }

  function renderHeader(ov) {
    $("store-url").textContent = ov.store.url;
    $("total-samples").textContent = ov.samples;
    const notes = [];
    if (ov.rules_note) notes.push(ov.rules_note);
    for (const [path, problem] of Object.entries(ov.record_problems || {}))
      notes.push(`record ${path} not read: ${problem}`);
    $("notes").textContent = notes.join(" · ");
    setError("store", ov.store.ok ? null : ov.store.message);
  }

  function renderList(ov) {
    const body = $("explorations").querySelector("tbody");
    body.innerHTML = ov.explorations.map(e => `<tr data-id="${esc(e.id)}" class="${
      e.id === state.exploration ? "selected" : ""}"><td title="${esc(
      `${e.scenario}, ${e.planner}, ${e.metric}, rules ${e.rules}`)}">${esc(e.id)}</td><td>${
      e.samples}</td><td>${e.successes}</td><td>${fmt(e.volume)}</td></tr>`).join("") ||
      `<tr><td colspan="4">no explorations${ov.samples ? " match the filters" : " yet"}</td></tr>`;
    for (const tr of body.querySelectorAll("tr[data-id]")) tr.addEventListener("click", () => {
      state.exploration = tr.dataset.id; state.shownSamples = -1; remember(); tick(true);
    });
  }

  function attachClicks(id) {
    const div = $(id);
    if (div.dataset.clicks) return;
    div.on("plotly_click", ev => {
      const p = ev.points && ev.points[0];
      if (p && typeof p.customdata === "string") showSample(p.customdata);
    });
    div.dataset.clicks = "1";
  }

  async function loadExploration() {
    const ex = await getJSON(`/api/exploration?${query({id: state.exploration,
      highlight: state.sample})}`);
    $("exp-title").textContent = ex.title;
    const v = ex.volume, phases = Object.entries(ex.phases)
      .map(([p, [s, f]]) => `${p} ${s + f}`).join(", ");
    const rec = ex.record, recPhases = rec ? Object.entries(rec.phases)
      .map(([p, n]) => `${p} ${n}`).join(", ") : "";
    // The log holds every answer; the record (what racebound explore counts) only those
    // the exploration used: say both when they differ.
    const counted = rec ? (rec.samples === ex.samples ? "" :
      `; the exploration record counts <b id="record-samples">${rec.samples}</b> ` +
      `(${esc(recPhases)}): the other ${ex.samples - rec.samples} answered requests it no ` +
      `longer needed (the rest of a global-search batch, or in flight when it ended)`) : "";
    const stated = v.stated !== null ? `SEMBAS estimate <b>${fmt(v.stated)}</b>` +
      (v.stated_phase ? ` (record phase ${esc(v.stated_phase)})` : "") :
      (v.not_estimated ? `SEMBAS estimate ${esc(v.not_estimated)}` : `SEMBAS estimate <b>–</b>`);
    $("exp-facts").innerHTML =
      `<b id="exp-samples">${ex.samples}</b> samples in the log (${esc(phases)})${counted}, ` +
      `${ex.successes} successes; ` +
      `boundary points <b>${ex.boundary_points}</b> (${esc(ex.boundary_source)}); ` +
      `volume: ${stated}, ` +
      `1-NN over samples <b>${fmt(v.knn)}</b>, GS success share <b>${fmt(v.gs_share)}</b> (n=${v.gs_samples})` +
      (ex.downsampled ? `<br><span id="downsampled">Drawing ${ex.drawn} of ${ex.samples} samples ` +
        `(a stable subset chosen server-side); counts and estimates use all of them.</span>` : "");
    const stamp = ex.samples;
    await Promise.all(["space3d", "projections", "phases", "volume"].map(
      id => draw(id, ex.figures[id], stamp)));
    attachClicks("space3d"); attachClicks("projections");
    // Time from navigation start to the first complete drawing (bench/view.py reads it).
    if (state.firstPaintMs === undefined) state.firstPaintMs = performance.now();
    state.shownSamples = ex.samples;
    document.body.dataset.samples = String(ex.samples);
  }

  function roundsTable(rounds) {
    return `<table><tr><th>round</th><th>attacker action</th><th>defender action</th><th>ahead</th><th>vector adjusted</th></tr>${
      rounds.map(r => `<tr><td>${r.round}</td><td>${r.attacker}: ${esc(r.attacker_action)}</td><td>${
        r.defender}: ${esc(r.defender_action)}</td><td>${r.attacker_ahead ? "yes" : ""}</td><td>${
        r.adjusted ? "yes" : ""}</td></tr>`).join("")}</table>`;
  }

  function facts(s, role) {
    const agree = s.agrees ? `<span class="ok">replay agrees with the log</span>`
      : `<span class="bad">replay disagrees with the log (${s.same_model ? "same model" : "the model changed since"})</span>`;
    const events = s.events.map(e => `${esc(e.label)} in round ${e.round}`).join(", ") || "no pass, no exit, no collision";
    return `<b>${role}</b>: sample <code>${esc(s.id)}</code>, <b class="${s.class === "success" ? "ok" : "bad"}">${
      s.class}</b> (${esc(s.metric)}), phase ${esc(s.phase)}, θ = ${s.weights.map(w => fmt(w, 4)).join(", ")}<br>` +
      `${esc(s.scenario)}, ${esc(s.planner)}${s.solver ? " / " + esc(s.solver) : ""}, rules ${esc(s.rules)}; ${events}; ` +
      `min distance ${fmt(s.outcome.min_distance_m, 2)} m; ${agree}`;
  }

  async function showSample(id) {
    state.sample = id; remember();
    $("sample-panel").hidden = false;
    $("sample-title").textContent = `replaying sample ${id}…`;
    let s;
    try { s = await getJSON(`/api/sample?id=${encodeURIComponent(id)}`); }
    catch (e) {
      $("sample-title").textContent = `sample ${id}`;
      $("sample-facts").textContent = e.message; setError("sample", e.message);
      for (const id of ["replay-this", "replay-other"]) draw(id, null);
      return;
    }
    setError("sample", null);
    $("sample-title").textContent = `sample ${s.id}: its race replayed`;
    $("sample-facts").innerHTML = s.other ? `nearest sample of the other class: <code>${esc(s.other.id)}</code>, ` +
      `${fmt(s.distance, 4)} apart (normalised weights)` + (s.divergence ? `; the races first differ in round ${
      s.divergence.round}: ${esc(s.divergence.this)} vs ${esc(s.divergence.other)}` : "; identical actions")
      : "no sample of the other class in this exploration";
    $("this-facts").innerHTML = facts(s.this, "this sample");
    $("this-rounds").innerHTML = roundsTable(s.this.rounds);
    await draw("replay-this", s.this.figure, s.id);
    if (s.other) {
      $("other-facts").innerHTML = facts(s.other, "nearest of the other class");
      $("other-rounds").innerHTML = roundsTable(s.other.rounds);
      await draw("replay-other", s.other.figure, s.other.id);
    } else { $("other-facts").textContent = ""; $("other-rounds").textContent = ""; draw("replay-other", null); }
    $("differences").innerHTML = s.differences.length ? `<table><tr><th>feature</th><th>this sample</th><th>other</th><th>difference / family spread</th></tr>${
      s.differences.map(d => `<tr><td>${esc(d.name)}</td><td>${fmt(d.this, 4)}</td><td>${fmt(d.other, 4)}</td><td>${fmt(d.score, 2)}</td></tr>`).join("")}</table>`
      : "–";
    if (s.exploration && s.exploration !== state.exploration) {
      state.exploration = s.exploration; state.shownSamples = -1; remember(); tick(true);
    }
    $("sample-panel").dataset.sample = s.id;
    $("sample-panel").scrollIntoView({behavior: "instant", block: "start"});
  }

  async function tickExplorations(ov) {
    renderList(ov);
    if (!state.exploration && ov.explorations.length) state.exploration = ov.explorations[0].id;
    if (!state.exploration) return;
    const mine = ov.explorations.find(e => e.id === state.exploration);
    if (!mine && ov.samples && !ov.explorations.length) return;
    if (state.drawing) return;  // the counts above stay live while plots redraw
    if (!mine || mine.samples !== state.shownSamples || ov.version !== state.shownVersion) {
      state.drawing = true;
      loadExploration().then(() => { state.shownVersion = ov.version; setError("view", null); })
        .catch(e => setError("view", e.message)).finally(() => { state.drawing = false; });
    }
  }

  function table(columns, rows) {
    return `<table><tr>${columns.map(c => `<th>${esc(c)}</th>`).join("")}</tr>${
      rows.map(r => `<tr>${r.map(v => `<td>${esc(v)}</td>`).join("")}</tr>`).join("")}</table>`;
  }

  async function tickCompare(ov) {
    if (ov.version === state.compareVersion) return;
    const c = await getJSON(`/api/compare?${query()}`);
    $("volumes").innerHTML = c.explorations.length ? table(
      ["exploration", "scenario", "planner", "metric", "rules", "samples", "volume", "from", "paper"],
      c.explorations.map(e => [e.exploration, e.scenario, e.planner, e.metric, e.rules, e.samples,
        fmt(e.volume), e.source, fmt(e.paper)])) : "no explorations";
    $("envelopes").innerHTML = c.envelopes.length ? table(
      ["scenario", "metric", "rules", "both succeed", "only scalar", "only vector", "neither", "from"],
      c.envelopes.map(e => [e.scenario, e.metric, e.rules, fmt(e.both), fmt(e.only_scalar),
        fmt(e.only_vector), fmt(e.neither), e.method]))
      : "no scenario and metric explored with both planners (under one rule set) yet";
    $("rules").innerHTML = c.by_rules.length ? table(
      ["scenario", "planner", "metric", ...c.rules.map(r => `volume, rules ${r}`)],
      c.by_rules.map(r => [r.scenario, r.planner, r.metric, ...c.rules.map(x => fmt(r.volumes[x]))]))
      : "–";
    for (const [box, figs, prefix] of [["envelope-plots", c.figures.envelopes, "env"],
                                       ["rules-plots", c.figures.rules || [], "rules"]]) {
      const holder = $(box);
      while (holder.children.length > figs.length) holder.lastChild.remove();
      for (let i = 0; i < figs.length; i++) {
        let div = $(`${prefix}-${i}`);
        if (!div) {
          div = document.createElement("div"); div.className = "plot"; div.id = `${prefix}-${i}`;
          div.style.height = "420px"; holder.appendChild(div);
        }
        await draw(div.id, figs[i], ov.version);
      }
    }
    state.compareVersion = ov.version;
  }

  async function tick(now) {
    if (state.busy && !now) return;
    state.busy = true;
    try {
      const ov = await getJSON(`/api/overview?${query()}`);
      renderFilters(ov.options); renderHeader(ov);
      if (document.body.dataset.page === "compare") {
        if (!state.drawing) {
          state.drawing = true;
          tickCompare(ov).then(() => setError("view", null))
            .catch(e => setError("view", e.message)).finally(() => { state.drawing = false; });
        }
      } else await tickExplorations(ov);
      $("live").textContent = ov.store.ok ? "● live" : "○ waiting for the store";
    } catch (e) {
      setError("store", e.message); $("live").textContent = "○ " + (e.code || "error");
    } finally { state.busy = false; }
  }

  async function loop() {
    await tick();
    setTimeout(loop, POLL_MS);
  }

  document.addEventListener("DOMContentLoaded", async () => {
    if ($("sample-button")) {
      $("sample-button").addEventListener("click", () => {
        const id = $("sample-id").value.trim(); if (id) showSample(id);
      });
      $("sample-id").addEventListener("keydown", e => { if (e.key === "Enter") $("sample-button").click(); });
    }
    await tick(true);
    if (state.sample && document.body.dataset.page !== "compare") await showSample(state.sample);
    setTimeout(loop, POLL_MS);
  });
})();
