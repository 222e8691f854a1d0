/* SIEVE report: draws the figures and the per-episode table. No network, no libraries
 * other than the plotly.js embedded above this script. */
(function () {
  "use strict";
  var report = (window.sieveReport = window.sieveReport || {});
  report.timings = {};

  var LABELS = {
    episode_index: "episode", pattern: "pattern", num_segments: "segments", bucket: "bucket", bucket_size: "bucket size",
    bucket_budget: "bucket budget", rank: "rank", distance: "distance", score: "score",
    selected: "kept"
  };
  // Short names accepted in queries ("ep:12", "budget>0", "kept:no").
  var ALIASES = {
    ep: "episode_index", episode: "episode_index", pattern: "pattern", pat: "pattern",
    bucket: "bucket", size: "bucket_size", bucket_size: "bucket_size", budget: "bucket_budget",
    bucket_budget: "bucket_budget", rank: "rank", dist: "distance", distance: "distance",
    score: "score", kept: "selected", selected: "selected"
  };

  // Own properties only: a column named "constructor" or "__proto__" is just a column.
  function own(obj, key) { return Object.prototype.hasOwnProperty.call(obj, key); }
  // An element holding ``text`` as text (never parsed as HTML).
  function el(tag, text) {
    var node = document.createElement(tag);
    if (text != null) { node.textContent = text; }
    return node;
  }

  function fmtInt(v) { return v == null ? "" : Number(v).toLocaleString("en-US"); }
  function fmtFloat(v) {
    var a = Math.abs(v);
    if (a < 1e-9) { return "0"; }
    if (a >= 1e5 || a < 1e-3) { return v.toExponential(2); }
    return String(Number(v.toPrecision(4)));
  }

  // plotly.js sits in the page as an inert <script type="text/plain"> and is started only
  // after the table is on screen: the browser then compiles it off the main thread.
  function loadPlotly() {
    if (typeof window.Plotly !== "undefined") { return Promise.resolve(); }
    var src = document.getElementById("plotly-js");
    if (!src) { return Promise.reject(new Error("plotly.js is missing from this page")); }
    return new Promise(function (resolve, reject) {
      var url = URL.createObjectURL(new Blob([src.textContent], { type: "text/javascript" }));
      var tag = document.createElement("script");
      tag.src = url;  // the page's CSP allows blob: scripts, which only this page can make
      tag.addEventListener("load", function () { URL.revokeObjectURL(url); resolve(); });
      tag.addEventListener("error", function () { reject(new Error("plotly.js could not be started")); });
      document.body.appendChild(tag);
    });
  }

  function nextFrame() {
    return new Promise(function (resolve) { requestAnimationFrame(function () { resolve(); }); });
  }

  function renderFigures() {
    var divs = Array.prototype.slice.call(document.querySelectorAll("[data-figure]"));
    if (!divs.length) { return Promise.resolve(); }
    var config = { responsive: true, displaylogo: false,
      modeBarButtonsToRemove: ["select2d", "lasso2d", "autoScale2d"] };
    return loadPlotly().then(function () {
      report.timings.plotly = performance.now();
      // one figure per frame, so the page stays responsive while they are drawn
      return divs.reduce(function (chain, div) {
        return chain.then(nextFrame).then(function () {
          var spec = JSON.parse(document.getElementById(div.getAttribute("data-figure")).textContent);
          return window.Plotly.newPlot(div, spec.data, spec.layout, config);
        });
      }, Promise.resolve());
    }, function (err) {
      divs.forEach(function (d) { d.textContent = err.message; d.className += " error"; });
      throw err;
    }).then(function () { report.timings.figures = performance.now(); });
  }

  function decodeBlob(text) {
    var bin = atob(text.trim());
    var bytes = new Uint8Array(bin.length);
    for (var i = 0; i < bin.length; i++) { bytes[i] = bin.charCodeAt(i); }
    if (typeof DecompressionStream === "undefined") {
      return Promise.reject(new Error("this browser lacks DecompressionStream; open the report in a current Chromium, Firefox or Safari"));
    }
    var stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("gzip"));
    return new Response(stream).text().then(JSON.parse);
  }

  // ---- the episode table ---------------------------------------------------------
  function EpisodeTable(root, payload) {
    this.root = root;
    this.n = payload.n;
    this.data = payload.data;
    this.patterns = payload.patterns || [];
    this.columns = payload.columns.slice();
    this.hasWhy = "selected" in this.data;
    this.sortKey = "episode_index";
    this.sortDir = 1;
    this.page = 0;
    this.pageSize = 50;
    this.query = "";
    this.keptFilter = "all";
    this.order = null;
    // pattern helpers: "-3-1-4-" for token-boundary matching, and a sort rank
    this.patternKeys = this.patterns.map(function (p) { return "-" + p + "-"; });
    var idx = this.patterns.map(function (_, i) { return i; });
    var pats = this.patterns;
    idx.sort(function (a, b) {
      var x = pats[a].split("-").map(Number), y = pats[b].split("-").map(Number);
      for (var i = 0; i < Math.min(x.length, y.length); i++) { if (x[i] !== y[i]) { return x[i] - y[i]; } }
      return x.length - y.length;
    });
    this.patternRank = new Int32Array(this.patterns.length);
    for (var r = 0; r < idx.length; r++) { this.patternRank[idx[r]] = r; }
    this.build();
    this.refresh();
  }

  EpisodeTable.prototype.build = function () {
    var self = this;
    var q = function (sel) { return self.root.querySelector(sel); };
    this.input = q("#episode-search");
    this.kept = q("#episode-kept");
    this.size = q("#episode-page-size");
    this.countEl = q("#episode-count");
    this.errorEl = q("#episode-query-error");
    this.pageEl = q("#episode-page");
    this.thead = q("table.episodes thead");
    this.tbody = q("table.episodes tbody");
    // Column names come from the run's files: they only ever become text and attribute
    // values set through the DOM, never markup.
    var head = document.createElement("tr");
    this.columns.forEach(function (c) {
      var label = own(LABELS, c) ? LABELS[c] : c;
      var th = el("th", label);
      th.setAttribute("data-col", c);
      th.title = "sort by " + label;
      head.appendChild(th);
    });
    if (this.hasWhy) {
      var why = el("th", "why");
      why.className = "nosort";
      why.title = "why the episode was kept or dropped";
      head.appendChild(why);
    }
    this.thead.replaceChildren(head);
    this.thead.addEventListener("click", function (ev) {
      var th = ev.target.closest("th[data-col]");
      if (!th) { return; }
      var col = th.getAttribute("data-col");
      if (self.sortKey === col) { self.sortDir = -self.sortDir; } else { self.sortKey = col; self.sortDir = 1; }
      self.page = 0;
      self.refresh();
    });
    var timer = null;
    this.input.addEventListener("input", function () {
      clearTimeout(timer);
      timer = setTimeout(function () { self.query = self.input.value; self.page = 0; self.refresh(); }, 120);
    });
    this.input.addEventListener("keydown", function (ev) {
      if (ev.key === "Enter") { clearTimeout(timer); self.query = self.input.value; self.page = 0; self.refresh(); }
    });
    this.kept.addEventListener("change", function () { self.keptFilter = self.kept.value; self.page = 0; self.refresh(); });
    this.size.addEventListener("change", function () { self.pageSize = Number(self.size.value); self.page = 0; self.render(); });
    q("#episode-first").addEventListener("click", function () { self.page = 0; self.render(); });
    q("#episode-prev").addEventListener("click", function () { self.page = Math.max(0, self.page - 1); self.render(); });
    q("#episode-next").addEventListener("click", function () { self.page = Math.min(self.lastPage(), self.page + 1); self.render(); });
    q("#episode-last").addEventListener("click", function () { self.page = self.lastPage(); self.render(); });
    q("#episode-csv").addEventListener("click", function () { self.downloadCsv(); });
  };

  EpisodeTable.prototype.lastPage = function () {
    return Math.max(0, Math.ceil(this.order.length / this.pageSize) - 1);
  };

  // A query is whitespace-separated terms that must all hold. "col:value", "col=value",
  // "col>value" etc. compare a column; a bare term matches the pattern (as consecutive
  // primitives, e.g. "3-1") or the episode index.
  EpisodeTable.prototype.compile = function (text) {
    var self = this, preds = [], errors = [];
    var terms = text.trim().toLowerCase().split(/\s+/).filter(Boolean);
    terms.forEach(function (term) {
      var m = term.match(/^([a-z_]+)(:|==|=|>=|<=|>|<|!=)(.*)$/);
      if (m) {
        var key = own(ALIASES, m[1]) ? ALIASES[m[1]] : m[1], op = m[2], value = m[3];
        if (!own(self.data, key)) { errors.push("unknown column " + m[1]); return; }
        if (key === "pattern") {
          var hits = self.patternMask(value, op === ":" ? "contains" : "equals");
          var col = self.data.pattern;
          preds.push(op === "!=" ? function (i) { return !hits[col[i]]; } : function (i) { return hits[col[i]]; });
          return;
        }
        var arr = self.data[key], num;
        if (key === "selected") {
          num = /^(1|y|yes|true|kept)$/.test(value) ? 1 : /^(0|n|no|false|dropped)$/.test(value) ? 0 : NaN;
        } else { num = Number(value); }
        if (value === "" || isNaN(num)) {
          if (typeof arr[0] === "string") {
            preds.push(function (i) { return arr[i] != null && String(arr[i]).toLowerCase().indexOf(value) >= 0; });
            return;
          }
          errors.push("not a number: " + term); return;
        }
        var cmp = { ":": function (a) { return a === num; }, "=": function (a) { return a === num; },
          "==": function (a) { return a === num; }, "!=": function (a) { return a !== num; },
          ">": function (a) { return a > num; }, "<": function (a) { return a < num; },
          ">=": function (a) { return a >= num; }, "<=": function (a) { return a <= num; } }[op];
        preds.push(function (i) { var a = arr[i]; return a != null && cmp(a); });
        return;
      }
      var ep = self.data.episode_index, asNum = /^\d+$/.test(term) ? Number(term) : NaN;
      if ("pattern" in self.data) {
        var pmask = self.patternMask(term, "contains"), pcol = self.data.pattern;
        preds.push(function (i) { return pmask[pcol[i]] || ep[i] === asNum; });
      } else {
        preds.push(function (i) { return ep[i] === asNum; });
      }
    });
    return { preds: preds, errors: errors };
  };

  EpisodeTable.prototype.patternMask = function (value, mode) {
    var needle = "-" + value.replace(/[\s,>→]+/g, "-").replace(/^-+|-+$/g, "") + "-";
    var keys = this.patternKeys, mask = new Uint8Array(keys.length);
    for (var p = 0; p < keys.length; p++) {
      mask[p] = mode === "equals" ? (keys[p] === needle ? 1 : 0) : (keys[p].indexOf(needle) >= 0 ? 1 : 0);
    }
    return mask;
  };

  EpisodeTable.prototype.refresh = function () {
    var compiled = this.compile(this.query);
    this.errorEl.textContent = compiled.errors.join("; ");
    var preds = compiled.preds, sel = this.data.selected, kf = this.keptFilter;
    var out = new Int32Array(this.n), m = 0;
    for (var i = 0; i < this.n; i++) {
      if (kf === "kept" && !sel[i]) { continue; }
      if (kf === "dropped" && sel[i]) { continue; }
      var ok = true;
      for (var j = 0; j < preds.length; j++) { if (!preds[j](i)) { ok = false; break; } }
      if (ok) { out[m++] = i; }
    }
    var order = out.subarray(0, m);
    var key = this.sortKey, dir = this.sortDir, ep = this.data.episode_index;
    if (!(key === "episode_index" && dir === 1)) {
      var vals = this.data[key], rank = this.patternRank;
      var get = key === "pattern" ? function (i) { return rank[vals[i]]; } : function (i) { return vals[i]; };
      var arr = Array.prototype.slice.call(order);
      arr.sort(function (a, b) {
        var x = get(a), y = get(b);
        if (x == null && y == null) { return ep[a] - ep[b]; }
        if (x == null) { return 1; }
        if (y == null) { return -1; }
        if (x < y) { return -dir; }
        if (x > y) { return dir; }
        return ep[a] - ep[b];
      });
      order = Int32Array.from(arr);
    }
    this.order = order;
    var ths = this.thead.querySelectorAll("th[data-col]");
    for (var t = 0; t < ths.length; t++) {
      var c = ths[t].getAttribute("data-col");
      ths[t].className = c === key ? (dir === 1 ? "sorted-asc" : "sorted-desc") : "";
    }
    this.render();
  };

  EpisodeTable.prototype.cell = function (col, i) {
    var v = this.data[col][i];
    if (v == null) { return ""; }
    if (col === "pattern") { return this.patterns[v]; }
    if (col === "selected") { return v ? "✓ kept" : "✗ dropped"; }
    if (col === "distance") { return Number(v).toFixed(4); }
    if (typeof v === "number" && !Number.isInteger(v)) { return fmtFloat(v); }
    if (typeof v === "number") { return fmtInt(v); }
    return String(v);
  };

  EpisodeTable.prototype.why = function (i) {
    var d = this.data, kept = d.selected[i];
    if ("bucket_budget" in d && "rank" in d && d.bucket_budget[i] != null) {
      var b = d.bucket_budget[i], size = "bucket_size" in d ? d.bucket_size[i] : null;
      var of = size != null ? " of " + fmtInt(size) : "";
      var pos = d.rank[i] != null ? "#" + fmtInt(d.rank[i] + 1) : "unranked";
      if (kept) { return "its bucket keeps its first " + fmtInt(b) + of + "; this is " + pos; }
      if (b === 0) { return "its bucket" + (size != null ? " (" + fmtInt(size) + " episodes)" : "") + " got no budget"; }
      return "its bucket keeps its first " + fmtInt(b) + of + "; this is " + pos;
    }
    if ("score" in d && d.score[i] != null) { return kept ? "score above the cut" : "score below the cut"; }
    return kept ? "kept" : "dropped";
  };

  // Known columns are styled by their name; others get no class (a column name from the
  // run's files must not pick up the style of a known one).
  EpisodeTable.prototype.cellClass = function (col) {
    if (col === "selected") { return "kept"; }
    return own(LABELS, col) ? col : "";
  };

  EpisodeTable.prototype.render = function () {
    var total = this.order.length, size = this.pageSize;
    this.page = Math.min(this.page, this.lastPage());
    var start = this.page * size, end = Math.min(total, start + size), rows = 0;
    var body = document.createDocumentFragment();
    var classes = this.columns.map(this.cellClass, this);
    for (var r = start; r < end; r++, rows++) {
      var i = this.order[r], tr = document.createElement("tr");
      for (var c = 0; c < this.columns.length; c++) {
        var td = el("td", this.cell(this.columns[c], i));
        if (classes[c]) { td.className = classes[c]; }
        tr.appendChild(td);
      }
      if (this.hasWhy) { var why = el("td", this.why(i)); why.className = "why"; tr.appendChild(why); }
      if ("selected" in this.data) { tr.className = this.data.selected[i] ? "kept" : "dropped"; }
      body.appendChild(tr);
    }
    if (!rows) {
      var none = el("td", "no episode matches");
      none.colSpan = this.columns.length + 1;
      body.appendChild(document.createElement("tr")).appendChild(none);
    }
    this.tbody.replaceChildren(body);
    this.countEl.textContent = total ? "rows " + fmtInt(start + 1) + "–" + fmtInt(end) + " of " + fmtInt(total) +
      (total !== this.n ? " (filtered from " + fmtInt(this.n) + ")" : "") : "0 of " + fmtInt(this.n) + " rows";
    this.pageEl.textContent = "page " + fmtInt(this.page + 1) + " / " + fmtInt(this.lastPage() + 1);
    this.root.setAttribute("data-rows", String(rows));
    this.root.setAttribute("data-matches", String(total));
  };

  EpisodeTable.prototype.downloadCsv = function () {
    var self = this, cols = this.columns;
    var quote = function (s) { return /[",\n\r]/.test(s) ? '"' + s.replace(/"/g, '""') + '"' : s; };
    var lines = [cols.map(quote).join(",")];
    for (var r = 0; r < this.order.length; r++) {
      var i = this.order[r];
      lines.push(cols.map(function (c) {
        var v = self.data[c][i];
        if (v == null) { return ""; }
        if (c === "pattern") { return self.patterns[v]; }
        return quote(String(v));
      }).join(","));
    }
    var url = URL.createObjectURL(new Blob([lines.join("\n") + "\n"], { type: "text/csv" }));
    var a = document.createElement("a");
    a.href = url; a.download = "episodes.csv";
    document.body.appendChild(a); a.click(); a.remove();
    setTimeout(function () { URL.revokeObjectURL(url); }, 1000);
  };

  function loadTable() {
    var root = document.getElementById("episodes");
    var blob = document.getElementById("episode-data");
    if (!root || !blob) { return Promise.resolve(); }
    return decodeBlob(blob.textContent).then(function (payload) {
      report.table = new EpisodeTable(root, payload);
      report.timings.table = performance.now();
      root.setAttribute("data-ready", "1");
    }).catch(function (err) {
      var status = root.querySelector("#episode-count");
      status.textContent = "the episode table could not be loaded: " + err.message;
      status.className = "error";
      throw err;  // reported once, by start()
    });
  }

  report.selfCheck = function () {
    var imgs = Array.prototype.slice.call(document.querySelectorAll("#gallery img"));
    var root = document.getElementById("episodes");
    return {
      figures: document.querySelectorAll("[data-figure]").length,
      figuresDrawn: document.querySelectorAll("[data-figure] .main-svg").length > 0 ?
        Array.prototype.filter.call(document.querySelectorAll("[data-figure]"), function (d) {
          return d.querySelector(".main-svg") !== null; }).length : 0,
      galleryImages: imgs.length,
      galleryImagesLoaded: imgs.filter(function (im) { return im.complete && im.naturalWidth > 0; }).length,
      tableReady: root ? root.getAttribute("data-ready") === "1" : false,
      tableRows: root ? Number(root.getAttribute("data-rows") || 0) : 0,
      tableMatches: root ? Number(root.getAttribute("data-matches") || 0) : 0,
      timings: report.timings
    };
  };

  function start() {
    // the table first (it is what a 100K-episode page waits for), then the figures
    report.ready = loadTable().then(null, function (err) {
      console.error("SIEVE report: episode table: " + err.message);
    }).then(renderFigures).then(null, function (err) {
      console.error("SIEVE report: figures: " + err.message);
    }).then(function () {
      document.documentElement.setAttribute("data-report-ready", "1");
      report.timings.ready = performance.now();
      return report.selfCheck();
    });
  }
  if (document.readyState === "loading") { document.addEventListener("DOMContentLoaded", start); } else { start(); }
})();
