// votabench view: the page's one script (inlined by votabench/report/viewer.py, allowed by its hash).
// Every value from the data goes into the page as text (textContent, createTextNode) or through
// setAttribute of a fixed attribute name; nothing is ever parsed as markup.
(function () {
  "use strict";
  var index = JSON.parse(document.getElementById("vb-index").textContent);
  var runs = index.runs, rows = index.rows, R = runs.length, GC = index.gc;
  var CATS = index.categories, TITLES = index.category_titles;
  var LETTERS = ["A", "B"];
  var IMAGE_PREFIX = "data:image/png;base64,";
  // Invisible and direction-changing characters (controls, zero-widths, bidi embeddings, overrides and
  // isolates, BOM): shown as a U+XXXX mark, so an answer cannot hide text or reorder what is shown.
  var CTL = /([\u0000-\u0008\u000b\u000c\u000e-\u001f\u007f-\u009f\u00ad\u061c\u180e\u200b-\u200f\u202a-\u202e\u2060-\u206f\ufeff\ufff9-\ufffb])/;
  var SHORT = { dependency: "dep.", affordance: "aff.", inefficient: "ineff.", other: "other" };
  var END_WORDS = {
    done: "done", step_limit: "step limit", first_step_invalid: "first step invalid", error: "error",
    timeout: "timeout", interrupted: "interrupted", parser_crash: "parser crash"
  };
  var state = { q: "", type: "", ok: [], cat: "", end: "", diff: false, sort: "", dir: 1, ep: null };
  var details = {}, shown = [], rowEls = {}, lastHash = null;  // rowEls: each row's element, made once

  // ------------------------------------------------------------------------------------- helpers
  function put(el, s) {
    var parts = String(s).split(CTL);
    for (var i = 0; i < parts.length; i++) {
      if (i % 2) {
        var m = document.createElement("span");
        m.className = "ctl";
        m.title = "an invisible or direction-changing character";
        m.textContent = "U+" + ("000" + parts[i].charCodeAt(0).toString(16).toUpperCase()).slice(-4);
        el.appendChild(m);
      } else if (parts[i]) {
        el.appendChild(document.createTextNode(parts[i]));
      }
    }
    return el;
  }
  function h(tag, cls, text) {
    var el = document.createElement(tag);
    if (cls) el.className = cls;
    if (text !== undefined && text !== null) put(el, text);
    return el;
  }
  function add(parent) {
    for (var i = 1; i < arguments.length; i++) if (arguments[i]) parent.appendChild(arguments[i]);
    return parent;
  }
  function seconds(x) { return x >= 1 ? x.toFixed(2) + " s" : x >= 0.001 ? Math.round(1000 * x) + " ms" : "<1 ms"; }
  function pctOf(x) { return x === null || x === undefined ? "–" : x.toFixed(1); }  // already a percentage
  function pct(x) { return x === null || x === undefined ? "–" : (100 * x).toFixed(1); }
  function endWord(e) { return END_WORDS[e] || String(e); }
  function catTitle(c) { return TITLES[c] || String(c); }

  // ------------------------------------------------------------------------------------- columns
  var cols = [
    { key: "i", label: "#", num: true, get: function (r) { return r.k + 1; } },
    { key: "id", label: "episode", get: function (r) { return r.id; } },
    { key: "t", label: "type", get: function (r) { return r.t; } },
  ];
  if (R === 1) cols.push({ key: "sc", label: "scene", num: true, get: function (r) { return r.sc; } });
  runs.forEach(function (run, k) {
    var p = "";  // two runs: a header row above names each run's columns
    function c(r) { return r.r[k]; }
    cols.push({ key: "ok" + k, label: p + "✓", title: (R > 1 ? "run " + LETTERS[k] + ": " : "") + "success", run: k, get: function (r) { return c(r) ? (c(r).ok ? 1 : 0) : null; } });
    cols.push({ key: "n" + k, label: p + "steps", num: true, run: k, get: function (r) { return c(r) ? c(r).n : null; } });
    if (GC) cols.push({ key: "gc" + k, label: p + "GC", title: (R > 1 ? "run " + LETTERS[k] + ": " : "") + "goal-condition success, %", num: true, run: k, get: function (r) { return c(r) && c(r).gc !== undefined ? c(r).gc : null; } });
    cols.push({ key: "cat" + k, label: p + "failure", run: k, get: function (r) { return c(r) ? c(r).cat.join(" ") + (c(r).end === "done" ? "" : " " + c(r).end) : null; } });
  });
  rows.forEach(function (r, k) { r.k = k; });

  // --------------------------------------------------------------------------------- page frame
  var body = document.body;
  var top = add(h("header", "top"), h("h1", null, "votabench view"));
  var cards = add(h("div", "runs"));
  runs.forEach(function (run, k) {
    var card = h("div", "run");
    var name = h("div", "run-name");
    if (R > 1) add(name, h("span", "letter", LETTERS[k]));
    add(name, h("span", "u", run.name));
    var facts = h("div", "run-facts", run.policy + " · " + run.split + " · observation " + run.observation +
      " · " + run.backend + " · rules " + run.rules);
    var score = h("div", "run-score", run.n + " episodes · " + run.n_success + " succeeded · SR " + pctOf(run.sr) +
      " · PL " + pctOf(run.pl) + (run.gc !== undefined ? " · GC " + pctOf(run.gc) : ""));
    add(card, name, facts, score);
    run.notes.forEach(function (n) { add(card, h("div", "note", n)); });
    add(cards, card);
  });
  add(top, cards);

  var bar = h("div", "bar");
  var search = h("input", "search");
  search.type = "search";
  search.placeholder = "search episode id, type or goal";
  search.setAttribute("aria-label", "search");
  function select(label, options, name) {
    var s = h("select");
    s.setAttribute("aria-label", label);
    s.name = name;
    options.forEach(function (o) { var op = h("option", null, o[1]); op.value = o[0]; s.appendChild(op); });
    return s;
  }
  var types = [];
  rows.forEach(function (r) { if (types.indexOf(r.t) < 0) types.push(r.t); });
  var typeSel = select("task type", [["", "all types"]].concat(types.map(function (t) { return [t, t]; })), "type");
  var okSels = runs.map(function (run, k) {
    var p = R > 1 ? LETTERS[k] + ": " : "";
    return select((R > 1 ? "run " + LETTERS[k] + " " : "") + "result",
      [["", p + "success or failure"], ["1", p + "succeeded"], ["0", p + "failed"]], "ok" + k);
  });
  var catSel = select("failure category", [["", "any failure category"]].concat(
    CATS.map(function (c) { return [c, catTitle(c)]; })), "cat");
  var ends = [];
  rows.forEach(function (r) { r.r.forEach(function (c) { if (c && ends.indexOf(c.end) < 0) ends.push(c.end); }); });
  var endSel = select("end reason", [["", "any end"]].concat(ends.map(function (e) { return [e, "ended: " + endWord(e)]; })), "end");
  var diffBox = null;
  add(bar, search, typeSel);
  okSels.forEach(function (s) { add(bar, s); });
  add(bar, catSel, endSel);
  if (R > 1) {
    var lab = h("label", "diff");
    diffBox = h("input");
    diffBox.type = "checkbox";
    diffBox.name = "diff";
    add(lab, diffBox, document.createTextNode(" results differ"));
    add(bar, lab);
  }
  var count = h("span", "count");
  count.setAttribute("aria-live", "polite");
  add(bar, count);

  var panes = h("div", "panes cols" + R);
  var list = h("section", "list");
  list.setAttribute("aria-label", "episodes");
  var table = h("table", "episodes");
  var thead = h("thead"), tbody = h("tbody");
  var headRow = h("tr");
  cols.forEach(function (c) {
    var th = h("th", c.num ? "num" : null);
    th.setAttribute("data-col", c.key);
    if (c.run !== undefined && R > 1) th.classList.add("run" + c.run);
    var b = h("button", "sort", c.label);
    b.type = "button";
    if (c.title) { b.title = c.title; b.setAttribute("aria-label", c.title); }
    b.addEventListener("click", function () {
      if (state.sort === c.key) state.dir = -state.dir; else { state.sort = c.key; state.dir = c.num || c.key.indexOf("ok") === 0 ? -1 : 1; }
      refresh();
    });
    add(headRow, add(th, b));
  });
  if (R > 1) {
    var groupRow = h("tr", "group");
    var lead = h("th");
    lead.colSpan = cols.filter(function (c) { return c.run === undefined; }).length;
    add(groupRow, lead);
    runs.forEach(function (run, k) {
      var th = h("th", "run" + k);
      th.colSpan = cols.filter(function (c) { return c.run === k; }).length;
      add(groupRow, add(th, h("span", "letter", LETTERS[k]), h("span", "u", run.name)));
    });
    add(thead, groupRow);
  }
  add(table, add(thead, headRow), tbody);
  add(list, table);
  var detail = h("section", "detail");
  detail.setAttribute("aria-label", "episode");
  detail.tabIndex = -1;
  add(panes, list, detail);
  add(body, top, bar, panes);

  // -------------------------------------------------------------------------------- the filter
  function matches(r) {
    if (state.type && r.t !== state.type) return false;
    if (state.q) {
      var q = state.q.toLowerCase();
      if (r.id.toLowerCase().indexOf(q) < 0 && r.t.toLowerCase().indexOf(q) < 0 && r.g.toLowerCase().indexOf(q) < 0) return false;
    }
    for (var k = 0; k < R; k++) {
      var want = state.ok[k];
      if (want === "1" || want === "0") {
        var c = r.r[k];
        if (!c || (c.ok ? "1" : "0") !== want) return false;
      }
    }
    if (state.cat && !r.r.some(function (c) { return c && c.cat.indexOf(state.cat) >= 0; })) return false;
    if (state.end && !r.r.some(function (c) { return c && c.end === state.end; })) return false;
    if (state.diff) {
      var a = r.r[0], b = r.r[1];
      if (!a || !b || a.ok === b.ok) return false;  // both ran it, with different results
    }
    return true;
  }
  function compare(a, b) {
    var col = null;
    for (var i = 0; i < cols.length; i++) if (cols[i].key === state.sort) col = cols[i];
    if (!col) return a.k - b.k;
    var x = col.get(a), y = col.get(b);
    if (x === y) return a.k - b.k;  // stable: ties keep the run's order
    if (x === null) return 1;  // an episode missing from a run sorts last either way
    if (y === null) return -1;
    return (x < y ? -1 : 1) * state.dir;
  }

  function cellFor(c, r) {
    var td = h("td", c.num ? "num" : null);
    td.setAttribute("data-col", c.key);
    if (c.run === undefined) {
      if (c.key === "id") {  // the common "trial_" prefix left out of the narrow column (not of search)
        td.classList.add("id");
        td.title = r.id;
        put(td, r.id.indexOf("trial_") === 0 ? r.id.slice(6) : r.id);
      }
      else if (c.key === "sc") put(td, r.sc === null || r.sc === undefined ? "" : String(r.sc));
      else if (c.key === "t") put(td, r.t.replace(" & ", "&"));  // the paper's column label
      else put(td, String(c.get(r)));
      return td;
    }
    if (R > 1) td.classList.add("run" + c.run);
    var cell = r.r[c.run];
    if (!cell) { td.classList.add("absent"); put(td, "–"); return td; }
    if (c.key.indexOf("ok") === 0) {
      var b = h("span", cell.ok ? "badge ok" : "badge fail", cell.ok ? "✓" : "✗");
      b.title = cell.ok ? "succeeded" : "failed";
      add(td, b);
    } else if (c.key.indexOf("n") === 0) {
      put(td, String(cell.n));
      if (cell.inv) add(td, h("span", "inv", " (" + cell.inv + " invalid)"));
    } else if (c.key.indexOf("gc") === 0) {
      put(td, cell.gc === undefined ? "–" : pct(cell.gc));
    } else {
      cell.cat.forEach(function (x) { var t = h("span", "tag cat-" + x, SHORT[x] || x); t.title = catTitle(x); add(td, t); });
      if (cell.end !== "done") { var e = h("span", "tag endr", endWord(cell.end)); e.title = "ended: " + endWord(cell.end); add(td, e); }
    }
    return td;
  }
  function rowFor(r) {
    var tr = h("tr");
    tr.setAttribute("data-k", String(r.k));
    tr.setAttribute("data-id", r.id);
    tr.tabIndex = 0;
    cols.forEach(function (c) { tr.appendChild(cellFor(c, r)); });
    tr.addEventListener("click", function () { open(r.k, true); });
    tr.addEventListener("keydown", function (e) { if (e.key === "Enter") open(r.k, true); });
    return tr;
  }

  function renderTable() {
    shown = rows.filter(matches).sort(compare);
    var frag = document.createDocumentFragment();
    shown.forEach(function (r) {  // a filter or a sort moves the rows' elements, made once
      var tr = rowEls[r.k] || (rowEls[r.k] = rowFor(r));
      tr.classList.toggle("sel", r.k === state.ep);
      frag.appendChild(tr);
    });
    tbody.textContent = "";
    tbody.appendChild(frag);
    if (!shown.length) {
      var empty = h("tr", "empty");
      var td = h("td", null, "no episode matches these filters");
      td.colSpan = cols.length;
      tbody.appendChild(add(empty, td));
    }
    count.textContent = shown.length + " of " + rows.length + " episodes";
    Array.prototype.forEach.call(headRow.children, function (th) {
      var key = th.getAttribute("data-col");
      if (key === state.sort) th.setAttribute("aria-sort", state.dir > 0 ? "ascending" : "descending");
      else th.removeAttribute("aria-sort");
    });
  }

  // ------------------------------------------------------------------------------ the URL hash
  function toHash() {
    var p = [];
    function set(k, v) { if (v) p.push(k + "=" + encodeURIComponent(v)); }
    set("q", state.q); set("type", state.type);
    state.ok.forEach(function (v, k) { set("ok" + k, v); });
    set("cat", state.cat); set("end", state.end);
    if (state.diff) p.push("diff=1");
    if (state.sort) set("sort", state.sort + ":" + (state.dir > 0 ? "asc" : "desc"));
    if (state.ep !== null) set("ep", rows[state.ep].id);
    return p.join("&");
  }
  function fromHash() {
    var s = { q: "", type: "", ok: [], cat: "", end: "", diff: false, sort: "", dir: 1, ep: null };
    location.hash.replace(/^#/, "").split("&").forEach(function (kv) {
      if (!kv) return;
      var i = kv.indexOf("="), k = i < 0 ? kv : kv.slice(0, i), v = "";
      try { v = decodeURIComponent(i < 0 ? "" : kv.slice(i + 1)); } catch (e) { return; }
      if (k === "q" || k === "type" || k === "cat" || k === "end") s[k] = v;
      else if (/^ok[0-9]$/.test(k)) s.ok[Number(k.slice(2))] = v;
      else if (k === "diff") s.diff = v === "1";
      else if (k === "sort") { var j = v.lastIndexOf(":"); s.sort = j < 0 ? v : v.slice(0, j); s.dir = v.slice(j + 1) === "desc" ? -1 : 1; }
      else if (k === "ep") { for (var n = 0; n < rows.length; n++) if (rows[n].id === v) s.ep = n; }
    });
    state = s;
    search.value = s.q; typeSel.value = s.type; catSel.value = s.cat; endSel.value = s.end;
    okSels.forEach(function (sel, k) { sel.value = s.ok[k] || ""; });
    if (diffBox) diffBox.checked = s.diff;
  }
  function writeHash() {
    var want = toHash();
    if (want === location.hash.replace(/^#/, "")) return;
    lastHash = want;
    history.replaceState(null, "", want ? "#" + want : location.pathname + location.search);
  }
  function refresh() { renderTable(); writeHash(); }

  search.addEventListener("input", function () { state.q = search.value.trim(); refresh(); });
  typeSel.addEventListener("change", function () { state.type = typeSel.value; refresh(); });
  okSels.forEach(function (sel, k) { sel.addEventListener("change", function () { state.ok[k] = sel.value; refresh(); }); });
  catSel.addEventListener("change", function () { state.cat = catSel.value; refresh(); });
  endSel.addEventListener("change", function () { state.end = endSel.value; refresh(); });
  if (diffBox) diffBox.addEventListener("change", function () { state.diff = diffBox.checked; refresh(); });
  window.addEventListener("hashchange", function () {
    if (location.hash.replace(/^#/, "") === lastHash) return;
    fromHash(); renderTable(); renderDetail();
  });

  // ---------------------------------------------------------------------------- episode detail
  function detailOf(k) {
    if (!details[k]) {
      var el = document.getElementById("ep-" + k);
      if (!el) return null;  // still being parsed (a very large page): shown once it is
      details[k] = JSON.parse(el.textContent);
    }
    return details[k];
  }
  function open(k, user) {
    state.ep = k;
    Array.prototype.forEach.call(tbody.querySelectorAll("tr.sel"), function (tr) { tr.classList.remove("sel"); });
    if (rowEls[k]) rowEls[k].classList.add("sel");
    renderDetail();
    writeHash();
    if (user && window.matchMedia("(max-width: 1099px)").matches) detail.scrollIntoView();
  }
  function move(by) {
    if (!shown.length) return;
    var at = -1;
    for (var i = 0; i < shown.length; i++) if (shown[i].k === state.ep) at = i;
    var next = shown[Math.max(0, Math.min(shown.length - 1, at + by))];
    open(next.k, false);
    if (rowEls[next.k]) rowEls[next.k].scrollIntoView({ block: "nearest" });
  }
  document.addEventListener("keydown", function (e) {
    var t = e.target && e.target.tagName;
    if (t === "INPUT" || t === "SELECT" || t === "TEXTAREA" || e.altKey || e.ctrlKey || e.metaKey) return;
    if (e.key === "j" || e.key === "ArrowDown") { move(1); e.preventDefault(); }
    else if (e.key === "k" || e.key === "ArrowUp") { move(-1); e.preventDefault(); }
  });

  function labelled(label, el) { return add(h("div", "field"), h("div", "label", label), el); }
  function pre(text, cls) { return h("pre", cls || null, text); }
  function image(uri, alt) {
    if (typeof uri !== "string" || uri.indexOf(IMAGE_PREFIX) !== 0) return null;
    var img = document.createElement("img");
    img.alt = alt;
    img.src = uri;
    return img;
  }
  function observation(o, what) {
    var box = h("div", "obs");
    if (o.obs !== undefined) add(box, pre(o.obs, "obs-text"));
    else if (o.same) add(box, h("div", "muted", "(text unchanged)"));
    if (o.img) add(box, image(o.img, what));
    return box.childNodes.length ? labelled(what, box) : null;
  }
  function stepCard(s, part) {
    var kind = s.kind === "done" ? "done" : s.kind === "invalid" ? "invalid" : s.ok ? "ok" : "fail";
    var card = h("div", "step " + kind);
    var head = add(h("div", "shead"), h("span", "idx", String(s.i + 1)));
    var word = { done: "done", invalid: "invalid", ok: "✓ success", fail: "✗ failed" }[kind];
    add(head, h("span", "badge " + kind, word));
    add(head, h("code", "act", s.step === "" ? "(no step)" : s.step));
    if (s.differs) add(head, h("span", "tag warn", "re-execution differs"));
    if (s.s !== undefined) add(head, h("span", "time", seconds(s.s)));
    add(card, head);
    add(card, observation(s, "observation before this step"));
    if (s.raw !== undefined) add(card, labelled("model answer", pre(s.raw, "raw")));
    else if (part.answers) add(card, labelled("model answer", h("div", "muted", "(none recorded)")));
    if (s.meta && (s.meta.action !== undefined || s.meta.object !== undefined)) {
      add(card, labelled("parsed", h("code", "parsed", "action: " + (s.meta.action || "–") + " · object: " + (s.meta.object || "–"))));
    }
    if (s.perr) add(card, labelled("policy error", h("div", "bad", s.perr)));
    if (kind !== "done") {
      var res = h("div", "result");
      if (s.msg) add(res, h("div", null, s.msg));
      if (s.reason) add(res, h("div", "muted", "why: " + s.reason + (s.cat ? " (" + s.cat + ")" : "")));
      if (res.childNodes.length) add(card, labelled("result", res));
      if (s.fb !== undefined) add(card, labelled("feedback to the next prompt", h("code", "fb", s.fb)));
    }
    if (s.err) {
      var errs = h("div", "errs");
      s.err.forEach(function (e) { add(errs, add(h("div"), h("span", "tag cat-" + e[0], catTitle(e[0])), h("span", null, " " + e[1]))); });
      add(card, errs);
    }
    if (s.meta && Object.keys(s.meta).length) {
      var d = add(h("details", "meta"), h("summary", null, "policy meta"));
      add(d, pre(JSON.stringify(s.meta, null, 1)));
      add(card, d);
    }
    return card;
  }
  function summaryCard(part, k) {
    var card = h("div", "summary");
    if (R > 1) add(card, add(h("div", "run-name"), h("span", "letter", LETTERS[k]), h("span", "u", runs[k].name)));
    if (!part) return add(card, h("div", "muted", "not in this run"));
    var line = add(h("div", "sline"), h("span", part.ok ? "badge ok" : "badge fail", part.ok ? "✓ success" : "✗ failed"));
    var facts = (part.seed !== detailOf(state.ep).seed ? "layout seed " + part.seed + " · " : "") + part.n + " outputs · L " + part.L + (part.Lx !== undefined ? " · expert L* " + part.Lx : "") +
      " · ended: " + endWord(part.end) + (part.gc !== undefined ? " · GC " + pct(part.gc) + (part.gc_replayed ? " (re-executed)" : "") : "");
    add(line, h("span", null, " " + facts));
    add(card, line);
    if (part.error) add(card, labelled("error" + (part.ek ? " (" + part.ek + ")" : ""), pre(part.error, "bad")));
    if (part.err) {
      var errs = h("div", "errs");
      part.err.forEach(function (e) { add(errs, add(h("div"), h("span", "tag cat-" + e[0], catTitle(e[0])), h("span", null, " " + e[1]))); });
      add(card, errs);
    }
    if (!part.answers && part.steps.length) add(card, h("div", "muted", "no model answers recorded: the policy gives its steps directly"));
    if (part.note) add(card, h("div", "note", part.note));
    return card;
  }
  function endCard(part) {
    var card = h("div", "end");
    if (!part) return card;
    if (part.final) add(card, observation(part.final, "observation at the end"));
    var conds = part.rconds || part.conds;
    if (conds) {
      var ul = h("ul", "conds");
      conds.forEach(function (c) { add(ul, add(h("li", c[1] ? "met" : "unmet"), h("span", "mark", c[1] ? "✓ " : "✗ "), h("span", null, c[0]))); });
      var met = conds.filter(function (c) { return c[1]; }).length;
      add(card, labelled("goal conditions at the end: " + met + " of " + conds.length + " met" +
        (part.rconds ? " (recorded)" : " (re-executed)"), ul));
    } else if (part.fail && part.fail.length) {
      var ul2 = h("ul", "conds");
      part.fail.forEach(function (c) { add(ul2, add(h("li", "unmet"), h("span", "mark", "✗ "), h("span", null, c))); });
      add(card, labelled("goal conditions not met (recorded)", ul2));
    }
    return card;
  }
  function renderDetail() {
    detail.textContent = "";
    if (state.ep === null) {
      add(detail, h("div", "placeholder", "Pick an episode in the table (↑/↓ or j/k move through the list)."));
      return;
    }
    var d = detailOf(state.ep);
    if (!d) { add(detail, h("div", "placeholder", "loading…")); return; }
    var r = rows[state.ep];
    var head = add(h("div", "dhead"), h("h2", "u", d.id));
    var nav = h("div", "nav");
    [["←", -1, "previous episode"], ["→", 1, "next episode"]].forEach(function (b) {
      var btn = h("button", null, b[0]);
      btn.type = "button";
      btn.title = b[2];
      btn.setAttribute("aria-label", b[2]);
      btn.addEventListener("click", function () { move(b[1]); });
      add(nav, btn);
    });
    add(head, nav);
    add(detail, head);
    add(detail, h("div", "muted", r.t + (r.sc !== null && r.sc !== undefined ? " · scene " + r.sc : "") + " · layout seed " + d.seed));
    add(detail, labelled("goal", h("p", "goal", d.goal || "(not available: the episode data is not built here)")));
    if (d.objects) {
      var ob = add(h("details", "objects"), h("summary", null, "Object List (" + d.objects.length + ")"));
      add(ob, h("div", "u", d.objects.join(", ")));
      add(detail, ob);
    }
    var grid = h("div", "grid cols" + R);
    d.runs.forEach(function (part, k) { add(grid, summaryCard(part, k)); });
    var n = 0;
    d.runs.forEach(function (part) { if (part) n = Math.max(n, part.steps.length); });
    for (var i = 0; i < n; i++) {
      d.runs.forEach(function (part) {
        var s = part && part.steps[i];
        add(grid, s ? stepCard(s, part) : h("div", "step none"));
      });
    }
    d.runs.forEach(function (part) { add(grid, endCard(part)); });
    add(detail, grid);
  }

  // ------------------------------------------------------------------------------------- start
  fromHash();
  renderTable();
  renderDetail();
  function ready() {
    if (state.ep !== null) renderDetail();
    if (state.ep !== null && rowEls[state.ep]) rowEls[state.ep].scrollIntoView({ block: "nearest" });
    // When the page was ready, in ms after navigation began: for `docs/viewer.md`'s load times.
    document.documentElement.setAttribute("data-ready-ms", String(Math.round(performance.now())));
  }
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", ready);
  else ready();
})();
