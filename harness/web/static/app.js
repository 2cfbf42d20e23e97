/* The operator station's page: renders the station's state (server-sent events, with a
 * 5 s poll as the fallback) and posts the operator's actions. No framework, no build step.
 *
 * Rules it keeps: the state with the highest version wins; inputs the operator types into are
 * created once and updated in place (a state update never loses typed text); every text shown
 * comes from i18n.json through t(); every fetch survives a network failure. */
"use strict";

(function () {
  const POLL_MS = 5000;
  const PLOT_MIN_INTERVAL_MS = 500;  // the live numbers are fetched at most twice a second
  const STATE_RETRY_MS = 2000;
  const LANG_KEY = "harness.station.lang";
  const DISMISSED_KEY = "harness.station.dismissedLot";
  const VERDICTS = ["PASS", "FAIL", "ERROR", "INCOMPLETE"];
  const SVG_NS = "http://www.w3.org/2000/svg";

  const app = {
    texts: null,           // {en: {...}, ru: {...}}
    lang: "en",
    state: null,           // the newest state rendered
    screen: null,
    selected: null,        // serial of the unit shown in the plot panel
    dismissedLot: null,    // "name|started_utc" of a finished lot the operator has left
    promptShownN: null,    // n of the prompt on screen (input reset and focus when it changes)
    promptSentN: null,     // n answered successfully: never sent again
    promptBusy: false,     // buttons disabled until the next state arrives
    offline: false,
    resync: false,         // after an outage the next state is taken whatever its version
    plot: {lastAt: 0, timer: null, inFlight: false, pending: false, version: -1,
           data: null, error: null, serial: null},
    keys: {},              // last rendered inputs of keyed lists, to skip needless rebuilds
  };

  // ---------------------------------------------------------------- translation

  /** The text of `key` in the current language with {name} placeholders filled. */
  function t(key, params) {
    const table = (app.texts && app.texts[app.lang]) || {};
    const fallback = (app.texts && app.texts.en) || {};
    let text = key in table ? table[key] : (key in fallback ? fallback[key] : key);
    if (params) {
      text = text.replace(/\{(\w+)\}/g, (m, name) => (name in params ? String(params[name]) : m));
    }
    return text;
  }

  /** A number in the page's language (decimal comma in Russian), `digits` after the point. */
  function num(x, digits) {
    if (typeof x !== "number" || !Number.isFinite(x)) return "—";
    return new Intl.NumberFormat(app.lang === "ru" ? "ru-RU" : "en-US", {
      minimumFractionDigits: digits, maximumFractionDigits: digits, useGrouping: false,
    }).format(x);
  }

  /** A number with about `sig` significant digits (axis ticks, fitted values). */
  function numSig(x, sig) {
    if (typeof x !== "number" || !Number.isFinite(x)) return "—";
    if (x === 0) return num(0, 0);
    const digits = Math.max(0, Math.min(8, sig - 1 - Math.floor(Math.log10(Math.abs(x)))));
    return num(x, digits);
  }

  /** A value rounded to the last digit its uncertainty `u` shows (u with two significant digits). */
  function numU(x, u) {
    if (typeof u !== "number" || !Number.isFinite(u) || u <= 0) return numSig(x, 4);
    return num(x, Math.max(0, Math.min(8, 1 - Math.floor(Math.log10(u)))));
  }

  /** A tick value with as many decimals as the tick step needs. */
  function numTick(v, step) {
    return num(v, Math.max(0, Math.min(8, -Math.floor(Math.log10(step) + 1e-9))));
  }

  /** Seconds as hh:mm:ss. */
  function hms(seconds_s) {
    if (typeof seconds_s !== "number" || !Number.isFinite(seconds_s) || seconds_s < 0) {
      return t("unknown");
    }
    const s = Math.round(seconds_s);
    const pad = (v) => String(v).padStart(2, "0");
    return `${pad(Math.floor(s / 3600))}:${pad(Math.floor((s % 3600) / 60))}:${pad(s % 60)}`;
  }

  /** A UTC timestamp in the station's local time, `withDate` or the time alone. */
  function localTime(utc, withDate) {
    const d = new Date(utc);
    if (Number.isNaN(d.getTime())) return utc || "—";
    const locale = app.lang === "ru" ? "ru-RU" : "en-GB";
    const opts = {hour: "2-digit", minute: "2-digit", second: "2-digit", hour12: false};
    if (withDate) Object.assign(opts, {year: "numeric", month: "2-digit", day: "2-digit"});
    return d.toLocaleString(locale, opts);
  }

  function stateWord(state) {
    switch (state) {
      case "waiting": return t("state_waiting");
      case "running": return t("state_running");
      case "PASS": return t("state_PASS");
      case "FAIL": return t("state_FAIL");
      case "ERROR": return t("state_ERROR");
      case "INCOMPLETE": return t("state_INCOMPLETE");
      default: return String(state);
    }
  }

  function lotStateWord(state) {
    switch (state) {
      case "starting": return t("lot_starting");
      case "running": return t("lot_running");
      case "aborting": return t("lot_aborting");
      case "done": return t("lot_done");
      default: return String(state);
    }
  }

  function eventKindWord(kind) {
    switch (kind) {
      case "retry": return t("event_retry");
      case "fault": return t("event_fault");
      case "abort": return t("event_abort");
      case "resume": return t("event_resume");
      case "remount": return t("event_remount");
      case "info": return t("event_info");
      default: return String(kind);
    }
  }

  function exitMeaning(code) {
    switch (code) {
      case 0: return t("exit_0");
      case 1: return t("exit_1");
      case 2: return t("exit_2");
      default: return t("exit_unknown");
    }
  }

  function applyStaticTexts() {
    document.documentElement.lang = app.lang;
    document.querySelectorAll("[data-i18n]").forEach((el) => {
      el.textContent = t(el.dataset.i18n);
    });
    document.querySelectorAll("[data-i18n-label]").forEach((el) => {
      el.setAttribute("aria-label", t(el.dataset.i18nLabel));
    });
    document.querySelectorAll(".lang-btn").forEach((b) => {
      b.setAttribute("aria-pressed", String(b.dataset.lang === app.lang));
    });
  }

  function setLang(lang) {
    app.lang = lang === "ru" ? "ru" : "en";
    try { localStorage.setItem(LANG_KEY, app.lang); } catch (e) { /* private mode: keep it for this page */ }
    app.keys = {};  // every list is rebuilt in the new language
    applyStaticTexts();
    render();
    drawPlot();
  }

  function initialLang() {
    let stored = null;
    try { stored = localStorage.getItem(LANG_KEY); } catch (e) { stored = null; }
    if (stored === "en" || stored === "ru") return stored;
    return (navigator.language || "").toLowerCase().startsWith("ru") ? "ru" : "en";
  }

  // ---------------------------------------------------------------- small DOM helpers

  const $ = (id) => document.getElementById(id);

  function el(tag, attrs, text) {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (v === null || v === undefined || v === false) continue;
      node.setAttribute(k, v === true ? "" : String(v));
    }
    if (text !== undefined && text !== null) node.textContent = String(text);
    return node;
  }

  function svg(tag, attrs, text) {
    const node = document.createElementNS(SVG_NS, tag);
    for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, String(v));
    if (text !== undefined && text !== null) node.textContent = String(text);
    return node;
  }

  function setText(node, text) {
    if (node.textContent !== text) node.textContent = text;
  }

  function show(node, visible) {
    if (node.hidden === visible) node.hidden = !visible;
  }

  /** Rebuilds a list only when what it shows changed (keeps focus and avoids flicker). */
  function changed(name, value) {
    const key = JSON.stringify([app.lang, value]);
    if (app.keys[name] === key) return false;
    app.keys[name] = key;
    return true;
  }

  /** A link to a report page, or nothing when the server has none. */
  function docLink(href, label) {
    if (typeof href !== "string" || !href.startsWith("/")) return null;
    return el("a", {href: href, target: "_blank", rel: "noopener"}, label);
  }

  // ---------------------------------------------------------------- messages

  /** Shows the one error line in the message area of `area` (next to the control). */
  function showError(area, text) {
    const box = document.querySelector(`.msg[data-msg="${area}"]`);
    const err = $("error");
    if (box && err.parentElement !== box) box.appendChild(err);
    err.textContent = text;
    err.hidden = false;
  }

  function clearError() {
    const err = $("error");
    err.hidden = true;
    err.textContent = "";
  }

  function setOffline(offline) {
    // a station that was away may have restarted and counts its versions from 1 again
    if (offline) app.resync = true;
    app.offline = offline;
    show($("offline"), offline);
  }

  // ---------------------------------------------------------------- talking to the server

  /** POSTs `body` as JSON; on failure shows the error line in `area`. Returns the reply or null. */
  async function post(url, body, area) {
    let resp;
    try {
      resp = await fetch(url, {
        method: "POST", headers: {"Content-Type": "application/json"},
        credentials: "same-origin", body: JSON.stringify(body),
      });
    } catch (e) {
      setOffline(true);
      showError(area, t("offline"));
      return {ok: false, network: true};
    }
    let data = null;
    try { data = await resp.json(); } catch (e) { data = null; }
    if (!resp.ok) {
      const line = data && typeof data.error === "string" ? data.error : t("http_error", {status: resp.status});
      showError(area, line);
      return {ok: false, status: resp.status};
    }
    setOffline(false);
    clearError();
    if (data && typeof data.version === "number" && data.station) accept(data);
    fetchState();
    return {ok: true, data: data};
  }

  /** Takes a state from any source; renders it only if it is newer than the one shown. */
  function accept(state) {
    if (!state || typeof state.version !== "number") return;
    if (app.state && state.version <= app.state.version && !app.resync) return;
    app.resync = false;
    app.state = state;
    app.promptBusy = false;
    render();
    schedulePlot();
  }

  let stateTimer = null;
  async function fetchState() {
    try {
      const resp = await fetch("/api/state", {credentials: "same-origin", cache: "no-store"});
      if (!resp.ok) throw new Error(`HTTP ${resp.status}`);
      const state = await resp.json();
      setOffline(false);
      accept(state);
    } catch (e) {
      setOffline(true);
      // keep trying sooner than the regular poll while the station is away
      clearTimeout(stateTimer);
      stateTimer = setTimeout(fetchState, STATE_RETRY_MS);
    }
  }

  function connectEvents() {
    if (typeof EventSource === "undefined") return;
    const source = new EventSource("/api/events");
    source.addEventListener("state", (ev) => {
      let state = null;
      try { state = JSON.parse(ev.data); } catch (e) { return; }
      setOffline(false);
      accept(state);
    });
    // EventSource reconnects by itself after a network error, but not after an HTTP error
    // answer (a restarting server): then open a new one a little later
    source.addEventListener("error", () => {
      if (source.readyState === EventSource.CLOSED) setTimeout(connectEvents, STATE_RETRY_MS);
    });
  }

  async function loadTexts() {
    for (;;) {
      try {
        const resp = await fetch("/static/i18n.json", {credentials: "same-origin"});
        if (!resp.ok) throw new Error(`HTTP ${resp.status}`);
        app.texts = await resp.json();
        return;
      } catch (e) {
        setOffline(true);
        await new Promise((r) => setTimeout(r, STATE_RETRY_MS));
      }
    }
  }

  // ---------------------------------------------------------------- choosing the screen

  function lotKey(lot) {
    return lot ? `${lot.name}|${lot.started_utc}` : null;
  }

  function pickScreen(s) {
    const lot = s.lot;
    if (lot && lot.state !== "done") return "live";
    if (lot && lot.state === "done" && lotKey(lot) !== app.dismissedLot && s.operator) return "done";
    if (!s.operator) return "signin";
    return "plate";
  }

  function render() {
    const s = app.state;
    if (!s || !app.texts) return;
    show($("loading"), false);
    renderHeader(s);
    const screen = pickScreen(s);
    const entering = screen !== app.screen;
    app.screen = screen;
    show($("screen-signin"), screen === "signin");
    show($("screen-plate"), screen === "plate");
    show($("screen-live"), screen === "live" || screen === "done");
    if (screen === "signin") renderSignin(entering);
    if (screen === "plate") renderPlate(s, entering);
    if (screen === "live" || screen === "done") renderLive(s, screen === "done", entering);
    renderPrompt(s);
  }

  function renderHeader(s) {
    const st = s.station || {};
    setText($("station-id"), st.id || "—");
    const mode = $("station-mode");
    show(mode, st.mode === "sim");
    setText(mode, t("mode_sim"));
    setText($("header-operator"), s.operator || t("nobody"));
  }

  // ---------------------------------------------------------------- 1. sign-in

  function renderSignin(entering) {
    if (entering) $("operator-name").focus();
  }

  function onSignIn(ev) {
    ev.preventDefault();
    const name = $("operator-name").value.trim();
    withBusy($("sign-in"), async () => {
      const r = await post("/api/sign-in", {operator: name}, "signin");
      if (r.ok) $("operator-name").value = "";
    });
  }

  /** Disables `button` while `action` runs, so one click posts once. */
  async function withBusy(button, action) {
    if (button.disabled) return;
    button.disabled = true;
    try { await action(); } finally { button.disabled = false; }
  }

  // ---------------------------------------------------------------- 2. plate

  function renderPlate(s, entering) {
    const st = s.station || {};
    setText($("plate-operator"), s.operator || "");
    setText($("fact-product"), st.product || "—");
    const spec = $("fact-spec");
    const sha = typeof st.spec_sha256 === "string" ? st.spec_sha256 : "";
    setText(spec, sha ? sha.slice(0, 12) : "—");
    if (spec.title !== sha) spec.title = sha;
    setText($("fact-stage"), st.stage || "—");
    setText($("fact-runs"), typeof st.runs === "number" ? String(st.runs) : "—");
    renderSlots(typeof st.slots === "number" ? st.slots : 0);
    renderResumable(s.resumable || []);
    renderRecent(s.recent_lots || []);
    if (entering) {
      const first = $("slot-serial-1");
      if (first) first.focus();
    }
  }

  /** One input per slot; existing inputs are kept as they are (the operator's typing). */
  function renderSlots(n) {
    const box = $("slots");
    let rows = box.querySelectorAll(".slot");
    for (let i = rows.length + 1; i <= n; i++) {
      const id = `slot-serial-${i}`;
      const row = el("div", {class: "slot"});
      const label = el("label", {for: id, class: "slot-label"});
      label.append(el("span", {class: "slot-word"}), el("span", {class: "slot-num"}, String(i)));
      const input = el("input", {id: id, "data-testid": id, "data-slot": i, type: "text",
                                 autocomplete: "off", autocapitalize: "characters",
                                 spellcheck: "false", enterkeyhint: "next"});
      input.addEventListener("keydown", onSlotKey);
      row.append(label, input);
      box.append(row);
    }
    rows = box.querySelectorAll(".slot");
    for (let i = rows.length; i > n; i--) rows[i - 1].remove();
    box.querySelectorAll(".slot-word").forEach((w) => setText(w, t("slot")));
    box.querySelectorAll(".slot input").forEach((inp, i, all) => {
      inp.setAttribute("enterkeyhint", i === all.length - 1 ? "done" : "next");
    });
  }

  /** A scanner sends Enter after each code: go to the next slot, never start the lot. */
  function onSlotKey(ev) {
    if (ev.key !== "Enter") return;
    ev.preventDefault();
    const next = $(`slot-serial-${Number(ev.target.dataset.slot) + 1}`);
    if (next) { next.focus(); next.select(); }
  }

  function slotInputs() {
    return Array.from($("slots").querySelectorAll(".slot input"));
  }

  function onStart() {
    const serials = slotInputs().map((inp) => inp.value.trim());
    withBusy($("start-lot"), () => post("/api/start", {serials: serials}, "start"));
  }

  function renderResumable(list) {
    show($("resumable-area"), list.length > 0);
    if (!changed("resumable", list)) return;
    const ul = $("resumable");
    ul.replaceChildren();
    for (const item of list) {
      const li = el("li", {class: "resumable-item"});
      const units = Array.isArray(item.units) ? item.units.join(", ") : "";
      li.append(el("span", {class: "lot-id"}, item.lot),
                el("span", {class: "units"}, t("units_list", {units: units})));
      const b = el("button", {type: "button", class: "primary", "data-testid": "resume-lot",
                              "data-lot": item.lot}, t("resume_lot"));
      b.addEventListener("click", () => withBusy(b, () => post("/api/resume", {lot: item.lot}, "resume")));
      li.append(b);
      ul.append(li);
    }
  }

  function renderRecent(list) {
    show($("recent-empty"), list.length === 0);
    if (!changed("recent", list)) return;
    const body = $("recent-body");
    body.replaceChildren();
    for (const r of list) {
      const tr = el("tr");
      tr.append(el("td", {class: "lot-id"}, r.lot), el("td", {}, localTime(r.started_utc, true)));
      for (const [k, cls] of [["units", ""], ["pass", "PASS"], ["fail", "FAIL"],
                              ["error", "ERROR"], ["incomplete", "INCOMPLETE"]]) {
        const v = typeof r[k] === "number" ? r[k] : 0;
        tr.append(el("td", {class: `num ${v > 0 && cls ? "count-" + cls : ""}`}, String(v)));
      }
      const td = el("td");
      const a = docLink(r.page, t("lot_page"));
      td.append(a || document.createTextNode("—"));
      tr.append(td);
      body.append(tr);
    }
  }

  // ---------------------------------------------------------------- 3. live, 5. done

  function renderLive(s, done, entering) {
    const lot = s.lot || {};
    setText($("lot-name"), lot.name || "");
    const ls = $("lot-state");
    setText(ls, lotStateWord(lot.state) + (lot.resume ? ` · ${t("resumed")}` : ""));
    ls.dataset.state = lot.state || "";
    show($("abort-area"), !done && lot.state !== "aborting");
    if (done || entering) show($("abort-ask"), false);
    show($("progress-area"), !done);
    renderProgress(s.progress, lot.state);
    renderTiles(s.units || []);
    show($("done-area"), done);
    if (done) renderDone(lot, s.units || []);
    renderEvents(s.events || []);
    const units = s.units || [];
    if (!units.some((u) => u.serial === app.selected)) {
      app.selected = units.length ? units[0].serial : null;
      markSelected();
      drawPlot();
    }
  }

  function renderProgress(p, lotState) {
    const bar = $("progress");
    const fraction = p && typeof p.fraction === "number" ? Math.min(1, Math.max(0, p.fraction)) : 0;
    bar.setAttribute("aria-valuenow", String(Math.round(fraction * 100)));
    bar.dataset.fraction = String(fraction);
    bar.classList.toggle("indeterminate", !p);
    $("progress-fill").style.width = `${(fraction * 100).toFixed(2)}%`;
    let text;
    if (!p) {
      text = lotState === "aborting" ? t("lot_aborting") : t("progress_starting");
    } else {
      text = t("progress_text", {
        run: p.run, runs: p.runs, position: p.position, positions: p.positions,
        angle: num(p.angle_deg, 1), mounting: p.mounting || "—", eta: hms(p.remaining_s),
      });
    }
    setText($("progress-text"), text);
    bar.setAttribute("aria-valuetext", text);
  }

  function renderTiles(units) {
    const box = $("tiles");
    const want = new Set(units.map((u) => u.serial));
    box.querySelectorAll(".tile").forEach((tile) => {
      if (!want.has(tile.dataset.serial)) tile.remove();
    });
    units.forEach((u, i) => {
      let tile = box.querySelector(`.tile[data-serial="${CSS.escape(u.serial)}"]`);
      if (!tile) {
        tile = el("button", {type: "button", class: "tile", "data-testid": `unit-tile-${u.serial}`,
                             "data-serial": u.serial, "aria-pressed": "false"});
        tile.append(el("span", {class: "tile-top"}), el("span", {class: "tile-word"}),
                    el("span", {class: "tile-word2"}), el("span", {class: "tile-reason"}));
        tile.addEventListener("click", () => selectUnit(u.serial));
      }
      if (box.children[i] !== tile) box.insertBefore(tile, box.children[i] || null);
      if (tile.dataset.state !== u.state) tile.dataset.state = u.state;
      setText(tile.querySelector(".tile-top"), `${t("slot")} ${u.slot} · ${u.serial}`);
      const verdict = VERDICTS.includes(u.state);
      const word = verdict ? u.state : stateWord(u.state);
      const word2 = verdict && stateWord(u.state) !== u.state ? stateWord(u.state) : "";
      setText(tile.querySelector(".tile-word"), word);
      const w2 = tile.querySelector(".tile-word2");
      setText(w2, word2);
      show(w2, word2 !== "");
      setText(tile.querySelector(".tile-reason"), u.reason || "");
      tile.setAttribute("aria-label", `${t("slot")} ${u.slot}, ${u.serial}: ${word}${word2 ? " — " + word2 : ""}`);
    });
    markSelected();
  }

  function markSelected() {
    $("tiles").querySelectorAll(".tile").forEach((tile) => {
      const on = tile.dataset.serial === app.selected;
      tile.classList.toggle("selected", on);
      tile.setAttribute("aria-pressed", String(on));
    });
    setText($("plot-serial"), app.selected || "");
  }

  function selectUnit(serial) {
    if (app.selected === serial) return;
    app.selected = serial;
    app.plot.data = null;
    app.plot.error = null;
    markSelected();
    drawPlot();
    schedulePlot(true);
  }

  function renderDone(lot, units) {
    const code = lot.exit_code;
    const meaning = $("exit-meaning");
    setText(meaning, exitMeaning(code));
    meaning.dataset.exitCode = code === null || code === undefined ? "" : String(code);
    const msg = $("exit-message");
    show(msg, !!lot.message);
    setText(msg, lot.message || "");
    if (!changed("verdicts", units)) return;
    const body = $("verdict-body");
    body.replaceChildren();
    for (const u of units) {
      const tr = el("tr", {"data-serial": u.serial});
      const verdict = el("td", {class: "verdict", "data-state": u.state});
      verdict.append(el("span", {class: "verdict-word"}, VERDICTS.includes(u.state) ? u.state : stateWord(u.state)));
      if (VERDICTS.includes(u.state) && stateWord(u.state) !== u.state) {
        verdict.append(el("span", {class: "verdict-word2"}, stateWord(u.state)));
      }
      const docs = el("td", {class: "docs"});
      for (const a of [docLink(u.page, t("unit_page")), docLink(u.passport, t("passport"))]) {
        if (a) docs.append(a);
      }
      if (!docs.children.length) docs.textContent = "—";
      tr.append(el("td", {class: "num"}, String(u.slot)), el("td", {class: "serial"}, u.serial),
                verdict, el("td", {class: "reason"}, u.reason || ""), docs);
      body.append(tr);
    }
  }

  function renderEvents(events) {
    show($("events-empty"), events.length === 0);
    if (!changed("events", events)) return;
    const ol = $("events");
    ol.replaceChildren();
    for (const e of events.slice().reverse()) {  // newest on top
      const li = el("li", {class: "event", "data-kind": e.kind});
      li.append(el("time", {datetime: e.t_utc}, localTime(e.t_utc, false)),
                el("span", {class: "kind"}, eventKindWord(e.kind)));
      if (e.unit) li.append(el("span", {class: "unit"}, e.unit));
      li.append(el("span", {class: "text", lang: "en"}, e.text));
      ol.append(li);
    }
  }

  function onAbortAsk() {
    show($("abort-ask"), true);
    show($("abort-lot"), false);
    $("abort-confirm").focus();
  }

  function onAbortCancel() {
    show($("abort-ask"), false);
    show($("abort-lot"), true);
    $("abort-lot").focus();
  }

  function onAbortConfirm() {
    withBusy($("abort-confirm"), async () => {
      const r = await post("/api/abort", {}, "abort");
      if (r.ok) { show($("abort-ask"), false); show($("abort-lot"), true); }
    });
  }

  function onNewLot() {
    const s = app.state;
    app.dismissedLot = s && s.lot ? lotKey(s.lot) : null;
    try { sessionStorage.setItem(DISMISSED_KEY, app.dismissedLot || ""); } catch (e) { /* keep in memory */ }
    slotInputs().forEach((inp) => { inp.value = ""; });
    clearError();
    app.keys = {};
    render();
  }

  // ---------------------------------------------------------------- 4. prompt

  function promptTexts(p) {
    const params = p.params || {};
    const readBack = p.expect === "float";
    switch (p.id) {
      case "set_angle": {
        const deg = num(Number(params.deg), 3);
        return {instruction: t("prompt_set_angle", {deg: deg}) + (readBack ? ", " + t("prompt_then_read") : ""),
                target: t("target_angle", {deg: deg}), translated: true};
      }
      case "home":
        return {instruction: t("prompt_home", {deg: num(0, 3)}) + (readBack ? ", " + t("prompt_then_read") : ""),
                target: t("target_angle", {deg: num(0, 3)}), translated: true};
      case "remount":
        return {instruction: t("prompt_remount", {mounting: params.mounting}),
                target: t("target_mounting", {mounting: params.mounting}), translated: true};
      default:
        return {instruction: p.text || "", target: "", translated: false};
    }
  }

  function renderPrompt(s) {
    const p = s.prompt;
    const layer = $("prompt-layer");
    const open = !!p;
    show(layer, open);
    $("main").inert = open;
    if (!p) { app.promptShownN = null; return; }
    const box = $("prompt");
    box.dataset.promptId = p.id;
    box.dataset.n = String(p.n);
    const texts = promptTexts(p);
    setText($("prompt-instruction"), texts.instruction);
    setText($("prompt-target"), texts.target);
    show($("prompt-target"), texts.target !== "");
    const server = $("prompt-server-text");
    setText(server, texts.translated ? p.text || "" : "");
    show(server, texts.translated && !!p.text);
    const wantsInput = p.expect === "float" || p.expect === "text";
    show($("prompt-input-row"), wantsInput);
    const input = $("prompt-answer");
    input.inputMode = p.expect === "float" ? "decimal" : "text";
    setText($("prompt-answer-label"), p.expect === "float" ? t("answer_float") : t("answer_text"));
    setText($("prompt-confirm"), wantsInput ? t("prompt_send") : t("prompt_confirm"));
    const fresh = app.promptShownN !== p.n;
    app.promptShownN = p.n;
    if (fresh) {
      input.value = "";
      if (app.promptSentN !== p.n) clearErrorIn("prompt");
    }
    const locked = app.promptBusy || app.promptSentN === p.n;
    $("prompt-confirm").disabled = locked;
    $("prompt-abort").disabled = locked;
    input.disabled = locked;
    if (fresh && !locked) (wantsInput ? input : $("prompt-confirm")).focus();
  }

  function clearErrorIn(area) {
    const err = $("error");
    if (err.parentElement && err.parentElement.dataset.msg === area) clearError();
  }

  async function answerPrompt(answer) {
    const p = app.state && app.state.prompt;
    if (!p || app.promptBusy || app.promptSentN === p.n) return;
    app.promptBusy = true;
    renderPrompt(app.state);
    const r = await post("/api/answer", {n: p.n, answer: answer}, "prompt");
    if (r.ok) {
      app.promptSentN = p.n;
    } else if (!r.network) {
      // the server refused this answer: the operator may correct it and send again
      app.promptBusy = false;
    }
    // after a network failure the buttons stay disabled until the next state arrives
    if (app.state) renderPrompt(app.state);
  }

  function onPromptSubmit(ev) {
    ev.preventDefault();
    const p = app.state && app.state.prompt;
    if (!p) return;
    if (p.expect === "confirm") { answerPrompt("ok"); return; }
    let answer = $("prompt-answer").value.trim();
    if (answer === "") {
      // an empty Enter would spend one of the driver's attempts: ask here instead
      showError("prompt", p.expect === "float" ? t("answer_float_empty") : t("answer_text_empty"));
      $("prompt-answer").focus();
      return;
    }
    if (p.expect === "float") answer = answer.replace(",", ".");  // a decimal comma typed in Russian
    answerPrompt(answer);
  }

  // ---------------------------------------------------------------- plot panel

  /** Fetches the selected unit's live numbers at most every PLOT_MIN_INTERVAL_MS. */
  function schedulePlot(now) {
    const s = app.state;
    if (!s || !s.lot || !app.selected || (app.screen !== "live" && app.screen !== "done")) return;
    if (!now && app.plot.version === s.version && app.plot.serial === app.selected) return;
    if (app.plot.inFlight) { app.plot.pending = true; return; }
    if (app.plot.timer) return;
    const wait = Math.max(0, app.plot.lastAt + PLOT_MIN_INTERVAL_MS - Date.now());
    app.plot.timer = setTimeout(fetchPlot, wait);
  }

  async function fetchPlot() {
    app.plot.timer = null;
    const serial = app.selected;
    const version = app.state ? app.state.version : -1;
    if (!serial) return;
    app.plot.inFlight = true;
    app.plot.lastAt = Date.now();
    try {
      const resp = await fetch(`/api/unit/${encodeURIComponent(serial)}/live`,
                               {credentials: "same-origin", cache: "no-store"});
      let data = null;
      try { data = await resp.json(); } catch (e) { data = null; }
      if (serial === app.selected) {
        app.plot.serial = serial;
        app.plot.version = version;
        if (resp.ok && data && data.axes) {
          app.plot.data = data;
          app.plot.error = null;
        } else {
          app.plot.data = null;
          app.plot.error = data && typeof data.error === "string" ? data.error : t("http_error", {status: resp.status});
        }
        drawPlot();
      }
    } catch (e) {
      if (serial === app.selected) { app.plot.error = t("offline"); drawPlot(); }
    } finally {
      app.plot.inFlight = false;
      if (app.plot.pending) { app.plot.pending = false; schedulePlot(); }
    }
  }

  function drawPlot() {
    const box = $("unit-plot");
    const data = app.plot.data;
    box.replaceChildren();
    if (!app.selected) { box.append(el("p", {class: "hint"}, t("plot_none"))); return; }
    if (app.plot.error) { box.append(el("p", {class: "plot-error"}, app.plot.error)); return; }
    if (!data || data.serial !== app.selected) { box.append(el("p", {class: "hint"}, t("plot_loading"))); return; }
    const axes = Object.keys(data.axes || {}).sort();
    if (!axes.length) { box.append(el("p", {class: "hint"}, t("plot_empty"))); return; }
    for (const axis of axes) box.append(axisBlock(axis, data.axes[axis] || {}));
  }

  function axisBlock(axis, a) {
    const block = el("div", {class: "axis", "data-axis": axis});
    block.append(el("h3", {}, t("axis", {axis: axis})));
    const runs = Array.isArray(a.runs) ? a.runs : [];
    const last = runs.length ? runs[runs.length - 1] : null;
    if (last) {
      block.append(el("p", {class: "axis-summary"}, t("axis_summary", {
        run: last.run,
        bias: numU(last.bias_mps2, last.bias_mps2_u), bias_u: numSig(last.bias_mps2_u, 2),
        scale: numU(last.scale_error_ppm, last.scale_error_ppm_u), scale_u: numSig(last.scale_error_ppm_u, 2),
        mis: numU(last.misalignment_deg, last.misalignment_deg_u), mis_u: numSig(last.misalignment_deg_u, 2),
      })));
    }
    const charts = el("div", {class: "charts"});
    const conv = runs.filter((r) => Number.isFinite(r.bias_mps2)).map((r) => ({
      x: r.run, y: r.bias_mps2, u: Number.isFinite(r.bias_mps2_u) ? r.bias_mps2_u : 0}));
    charts.append(chart({
      title: t("chart_bias"), xlabel: t("chart_run"), ylabel: t("chart_bias_unit"),
      points: conv, errorBars: true, line: true, integerX: true,
      empty: t("chart_no_runs"), label: `${axis} ${t("chart_bias")}`,
    }));
    const cur = a.current && Array.isArray(a.current.points) ? a.current : null;
    const res = cur ? cur.points.filter((q) => Number.isFinite(q.angle_deg) && Number.isFinite(q.residual_mps2))
      .map((q) => ({x: q.angle_deg, y: q.residual_mps2})) : [];
    charts.append(chart({
      title: cur ? t("chart_residuals_run", {run: cur.run}) : t("chart_residuals"),
      xlabel: t("chart_angle"), ylabel: t("chart_residual_unit"),
      points: res, zeroLine: true, empty: runs.length ? t("chart_no_points") : t("chart_no_fit"),
      label: `${axis} ${t("chart_residuals")}`,
    }));
    block.append(charts);
    return block;
  }

  /** Round tick values covering [lo, hi]. */
  function ticks(lo, hi, count) {
    if (!(hi > lo)) { const d = Math.abs(lo) * 0.1 || 1; lo -= d; hi += d; }
    const raw = (hi - lo) / count;
    const mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw) || 10 * mag;
    const out = [];
    for (let v = Math.floor(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(+v.toPrecision(12));
    if (out[out.length - 1] < hi) out.push(+(out[out.length - 1] + step).toPrecision(12));
    return {values: out, lo: Math.min(out[0], lo), hi: Math.max(out[out.length - 1], hi), step: step};
  }

  /** One small chart as inline SVG: points (x, y[, u]) with axes, ticks and labels. */
  function chart(o) {
    const W = 360, H = 220, L = 64, R = 22, T = 28, B = 44;
    const root = svg("svg", {viewBox: `0 0 ${W} ${H}`, class: "chart", role: "img", "aria-label": o.label});
    root.append(svg("text", {x: L, y: 16, class: "chart-title"}, o.title));
    if (!o.points.length) {
      root.append(svg("rect", {x: L, y: T, width: W - L - R, height: H - T - B, class: "frame"}));
      root.append(svg("text", {x: (L + W - R) / 2, y: (T + H - B) / 2, class: "chart-empty",
                               "text-anchor": "middle"}, o.empty));
      return root;
    }
    const xs = o.points.map((p) => p.x);
    const ys = o.points.flatMap((p) => (o.errorBars ? [p.y - p.u, p.y + p.u] : [p.y]));
    if (o.zeroLine) ys.push(0);
    let xlo = Math.min(...xs), xhi = Math.max(...xs);
    if (o.integerX) { xlo = Math.min(xlo, 1) - 0.5; xhi = xhi + 0.5; }
    const xt = o.integerX ? {values: xs, lo: xlo, hi: xhi} : ticks(xlo, xhi, 5);
    const yt = ticks(Math.min(...ys), Math.max(...ys), 4);
    const sx = (x) => L + (x - xt.lo) / (xt.hi - xt.lo || 1) * (W - L - R);
    const sy = (y) => H - B - (y - yt.lo) / (yt.hi - yt.lo || 1) * (H - T - B);
    const g = svg("g", {class: "grid"});
    for (const v of yt.values) {
      g.append(svg("line", {x1: L, x2: W - R, y1: sy(v), y2: sy(v)}));
      root.append(svg("text", {x: L - 6, y: sy(v) + 4, class: "tick", "text-anchor": "end"}, numTick(v, yt.step)));
    }
    for (const v of xt.values) {
      root.append(svg("text", {x: sx(v), y: H - B + 16, class: "tick", "text-anchor": "middle"},
                           o.integerX ? String(v) : numTick(v, xt.step)));
    }
    root.append(g);
    root.append(svg("rect", {x: L, y: T, width: W - L - R, height: H - T - B, class: "frame"}));
    if (o.zeroLine) root.append(svg("line", {x1: L, x2: W - R, y1: sy(0), y2: sy(0), class: "zero"}));
    root.append(svg("text", {x: (L + W - R) / 2, y: H - 6, class: "axis-label", "text-anchor": "middle"}, o.xlabel));
    root.append(svg("text", {x: 12, y: (T + H - B) / 2, class: "axis-label", "text-anchor": "middle",
                             transform: `rotate(-90 12 ${(T + H - B) / 2})`}, o.ylabel));
    const sorted = o.points.slice().sort((a, b) => a.x - b.x);
    if (o.line && sorted.length > 1) {
      root.append(svg("polyline", {class: "series", points: sorted.map((p) => `${sx(p.x)},${sy(p.y)}`).join(" ")}));
    }
    for (const p of sorted) {
      if (o.errorBars && p.u > 0) {
        const x = sx(p.x);
        root.append(svg("path", {class: "errbar",
          d: `M${x},${sy(p.y - p.u)}V${sy(p.y + p.u)}M${x - 5},${sy(p.y - p.u)}h10M${x - 5},${sy(p.y + p.u)}h10`}));
      }
      root.append(svg("circle", {cx: sx(p.x), cy: sy(p.y), r: o.errorBars ? 4.5 : 3, class: "dot"}));
    }
    return root;
  }

  // ---------------------------------------------------------------- start

  function wire() {
    document.querySelectorAll(".lang-btn").forEach((b) => b.addEventListener("click", () => setLang(b.dataset.lang)));
    $("signin-form").addEventListener("submit", onSignIn);
    $("sign-out").addEventListener("click", (ev) => withBusy(ev.currentTarget, () => post("/api/sign-out", {}, "signout")));
    $("start-lot").addEventListener("click", onStart);
    $("abort-lot").addEventListener("click", onAbortAsk);
    $("abort-cancel").addEventListener("click", onAbortCancel);
    $("abort-confirm").addEventListener("click", onAbortConfirm);
    $("new-lot").addEventListener("click", onNewLot);
    $("prompt-form").addEventListener("submit", onPromptSubmit);
    $("prompt-abort").addEventListener("click", () => answerPrompt("abort"));
  }

  async function main() {
    app.lang = initialLang();
    try { app.dismissedLot = sessionStorage.getItem(DISMISSED_KEY) || null; } catch (e) { app.dismissedLot = null; }
    wire();
    await loadTexts();
    setOffline(false);
    applyStaticTexts();
    connectEvents();
    await fetchState();
    setInterval(fetchState, POLL_MS);
  }

  document.addEventListener("DOMContentLoaded", main);
})();
