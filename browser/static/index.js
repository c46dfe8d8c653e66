/* DriveVer scene browser: the index table (sort, filter) over window.DRIVEVER, written by `drivever browse`.
   Plain JavaScript, no libraries; works from file:// (the data come as a script, not through fetch). */
(function () {
  "use strict";
  var D = window.DRIVEVER;
  var KEYS = D.value_keys;
  var IDX = {};
  KEYS.forEach(function (k, i) { IDX[k] = i; });
  var LABEL = D.labels;  // planner -> the report's name

  function pct(x) {
    if (x === null || x === undefined) return "n/a";
    var v = 100 * x;
    return Math.abs(v - Math.round(v)) < 1e-6 ? String(Math.round(v)) : v.toFixed(1);
  }
  function delta(r, m) {
    var b = r.b[IDX[m + ".score"]], a = r.a[IDX[m + ".score"]];
    return (a === null || b === null) ? null : a - b;
  }
  function esc(s) {
    return String(s).replace(/[&<>"]/g, function (c) {
      return {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}[c];
    });
  }
  function beforeAfter(r, key) {
    var b = r.b[IDX[key]], a = r.a[IDX[key]];
    if (b === a) return {html: pct(b), cls: ""};
    var cls = (a === null || b === null) ? "chg" : (a > b ? "up" : "down");
    return {html: pct(b) + "&rarr;" + pct(a), cls: cls};
  }
  function signed(x) {
    if (x === null) return "n/a";
    var v = 100 * x;
    return (v > 0 ? "+" : "") + v.toFixed(2);
  }

  // columns: label, sort key, cell renderer
  var COLS = [
    {label: "scene", key: function (r) { return r.i; }, cell: function (r) {
      return '<a href="' + esc(r.href) + '">' + esc(r.t) + "</a>"; }},
    {label: "scenario", key: function (r) { return r.sc; }, cell: function (r) { return esc(r.sc); }},
    {label: "cmd", key: function (r) { return r.cmd; }, cell: function (r) { return esc(r.cmd); }},
    {label: "speed m/s", key: function (r) { return r.v; }, cell: function (r) { return r.v.toFixed(1); }},
    {label: "planner", key: function (r) { return r.pl; }, cell: function (r) { return esc(LABEL[r.pl] || r.pl); }},
    {label: "p", key: function (r) { return r.p === null ? -1 : r.p; }, cell: function (r) {
      return r.p === null ? "n/a" : r.p.toFixed(3); }},
    {label: "gate", key: function (r) { return r.g; }, cell: function (r) { return r.g ? "open" : "closed"; },
      cls: function (r) { return r.g ? "open" : ""; }},
    {label: "refined", key: function (r) { return r.r; }, cell: function (r) { return r.r ? "yes" : "no"; }},
    {label: "needed", key: function (r) { return r.nd === null ? -1 : r.nd; }, cell: function (r) {
      return r.nd === null ? "n/a" : (r.nd ? "yes" : "no"); }},
    {label: "PDMS", key: function (r) { var v = r.a[IDX["pdms.score"]]; return v === null ? -1 : v; },
      ba: "pdms.score"},
    {label: "ΔPDMS", key: function (r) { var d = delta(r, "pdms"); return d === null ? -9 : d; },
      cell: function (r) { return signed(delta(r, "pdms")); }, cls: function (r) {
        var d = delta(r, "pdms"); return d > 1e-12 ? "up" : (d < -1e-12 ? "down" : ""); }},
    {label: "EPDMS", key: function (r) { var v = r.a[IDX["epdms.score"]]; return v === null ? -1 : v; },
      ba: "epdms.score"},
    {label: "ΔEPDMS", key: function (r) { var d = delta(r, "epdms"); return d === null ? -9 : d; },
      cell: function (r) { return signed(delta(r, "epdms")); }, cls: function (r) {
        var d = delta(r, "epdms"); return d > 1e-12 ? "up" : (d < -1e-12 ? "down" : ""); }}
  ];
  D.subscore_keys.forEach(function (k) {
    var parts = k.split(".");
    COLS.push({label: parts[1], group: parts[0], ba: k, key: function (r) {
      var b = r.b[IDX[k]], a = r.a[IDX[k]];
      return (a === null || b === null) ? 0 : a - b; }});
  });
  COLS.push({label: "changed", key: function (r) { return r.ch.length; }, cell: function (r) {
    return r.ch.map(function (c) { return esc(c.replace(".", " ")); }).join(", "); }});

  var table = document.getElementById("rows");
  var thead = table.tHead, tbody = table.tBodies[0];

  // header: a group row (PDMS / EPDMS sub-scores) and the column row
  var nFirst = COLS.filter(function (c) { return !c.group; }).length - 1;  // the "changed" column is last
  var g = "<tr><th colspan='" + nFirst + "'></th>";
  ["pdms", "epdms"].forEach(function (m) {
    var n = COLS.filter(function (c) { return c.group === m; }).length;
    if (n) g += "<th colspan='" + n + "' class='group'>" + m.toUpperCase() + " sub-scores (before&rarr;after)</th>";
  });
  g += "<th></th></tr><tr>";
  COLS.forEach(function (c, i) {
    g += "<th data-col='" + i + "' title='click to sort'>" + esc(c.label) + "</th>";
  });
  thead.innerHTML = g + "</tr>";

  // body: every row once; filtering hides rows, sorting moves them
  var html = [];
  D.rows.forEach(function (r, n) {
    var cells = COLS.map(function (c) {
      if (c.ba) {
        var x = beforeAfter(r, c.ba);
        return "<td" + (x.cls ? " class='" + x.cls + "'" : "") + ">" + x.html + "</td>";
      }
      var cls = c.cls ? c.cls(r) : "";
      return "<td" + (cls ? " class='" + cls + "'" : "") + ">" + c.cell(r) + "</td>";
    });
    html.push("<tr data-n='" + n + "'>" + cells.join("") + "</tr>");
  });
  tbody.innerHTML = html.join("");
  var trs = Array.prototype.slice.call(tbody.rows);
  D.rows.forEach(function (r, n) { r.tr = trs[n]; });

  // filters
  function fill(id, values, labels) {
    var s = document.getElementById(id);
    var o = "<option value=''>any</option>";
    values.forEach(function (v) { o += "<option value='" + esc(v) + "'>" + esc(labels ? labels(v) : v) + "</option>"; });
    s.innerHTML = o;
  }
  function uniq(f) {
    var seen = {};
    D.rows.forEach(function (r) { seen[f(r)] = 1; });
    return Object.keys(seen).sort();
  }
  fill("f-planner", D.planners, function (p) { return LABEL[p] || p; });
  fill("f-scenario", uniq(function (r) { return r.sc; }));
  fill("f-command", uniq(function (r) { return r.cmd; }));
  fill("f-changed", ["(none)", "(any)"].concat(D.subscore_keys), function (k) { return k.replace(".", " "); });

  var F = {};
  ["planner", "scenario", "command", "gate", "refined", "needed", "changed", "dmetric", "dsign", "search"]
    .forEach(function (k) { F[k] = document.getElementById("f-" + k); });

  function keep(r) {
    if (F.planner.value && r.pl !== F.planner.value) return false;
    if (F.scenario.value && r.sc !== F.scenario.value) return false;
    if (F.command.value && r.cmd !== F.command.value) return false;
    if (F.gate.value && String(r.g) !== F.gate.value) return false;
    if (F.refined.value && String(r.r) !== F.refined.value) return false;
    if (F.needed.value && String(r.nd) !== F.needed.value) return false;
    var ch = F.changed.value;
    if (ch === "(none)" && r.ch.length) return false;
    if (ch === "(any)" && !r.ch.length) return false;
    if (ch && ch[0] !== "(" && r.ch.indexOf(ch) < 0) return false;
    if (F.dsign.value) {
      var d = delta(r, F.dmetric.value);
      if (d === null) return false;
      if (F.dsign.value === "+" && !(d > 1e-12)) return false;
      if (F.dsign.value === "-" && !(d < -1e-12)) return false;
      if (F.dsign.value === "0" && Math.abs(d) > 1e-12) return false;
    }
    var q = F.search.value.trim().toLowerCase();
    if (q && r.t.toLowerCase().indexOf(q) < 0) return false;
    return true;
  }
  function apply() {
    var n = 0;
    D.rows.forEach(function (r) {
      var k = keep(r);
      r.tr.hidden = !k;
      if (k) n++;
    });
    document.getElementById("count").textContent = String(n);
  }
  Object.keys(F).forEach(function (k) {
    F[k].addEventListener(k === "search" ? "input" : "change", apply);
  });
  document.getElementById("f-reset").addEventListener("click", function () {
    Object.keys(F).forEach(function (k) { F[k].value = k === "dmetric" ? "pdms" : ""; });
    apply();
  });

  // sorting: click a header; again to reverse
  var sortCol = -1, sortDir = 1;
  thead.addEventListener("click", function (e) {
    var th = e.target.closest("th[data-col]");
    if (!th) return;
    var c = Number(th.getAttribute("data-col"));
    sortDir = c === sortCol ? -sortDir : 1;
    sortCol = c;
    var key = COLS[c].key;
    var order = D.rows.slice().sort(function (x, y) {
      var a = key(x), b = key(y);
      if (a < b) return -sortDir;
      if (a > b) return sortDir;
      return x.i - y.i;
    });
    var frag = document.createDocumentFragment();
    order.forEach(function (r) { frag.appendChild(r.tr); });
    tbody.appendChild(frag);
    Array.prototype.forEach.call(thead.querySelectorAll("th[data-col]"), function (h) {
      h.classList.remove("asc", "desc");
    });
    th.classList.add(sortDir > 0 ? "asc" : "desc");
  });
  apply();
})();
