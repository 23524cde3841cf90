/* rotclean HTML report: renders everything from the embedded JSON lines (no network). */
(function () {
  "use strict";
  var t0 = performance.now();
  var SVGNS = "http://www.w3.org/2000/svg";
  // problem codes, in the order of pipeline/core/problems.py
  var CODES = ["sign_flips", "euler_jumps", "non_unit", "zero_quat", "nan", "ambiguous_180",
    "non_increasing_times", "unsupported", "precision_loss"];
  var ALWAYS = ["sign_flips", "euler_jumps", "non_unit"];
  // codes the CLI's summary line counts as problems (cli.SHOWN_CODES)
  var SHOWN = ["sign_flips", "euler_jumps", "non_unit", "ambiguous_180", "unsupported"];
  var STATUS = {
    error: {label: "error", rank: 0}, needs_fix: {label: "needs fix", rank: 1},
    fixed: {label: "fixed", rank: 2}, would_fix: {label: "would fix", rank: 3},
    warnings: {label: "warnings", rank: 4}, ok: {label: "ok", rank: 5}
  };
  // Okabe-Ito colours; components also differ by legend label, markers by shape
  var COMP = ["#0072B2", "#E69F00", "#009E73", "#000000"];
  var MARK = {
    sign_flips: {color: "#CC79A7", shape: "tri", label: "sign flip"},
    euler_jumps: {color: "#56B4E9", shape: "diamond", label: "Euler jump"},
    non_unit: {color: "#E69F00", shape: "circle", label: "non-unit key"},
    ambiguous_180: {color: "#D55E00", shape: "square", label: "ambiguous 180\u00b0"},
    precision_loss: {color: "#0072B2", shape: "cross", label: "precision loss"},
    other: {color: "#555555", shape: "circle", label: "problem"}
  };

  function el(tag, attrs, children) {
    var e = document.createElement(tag);
    if (attrs) for (var k in attrs) {
      if (k === "text") e.textContent = attrs[k];
      else if (k === "cls") e.className = attrs[k];
      else e.setAttribute(k, attrs[k]);
    }
    if (children) children.forEach(function (c) {
      if (c != null) e.appendChild(typeof c === "string" ? document.createTextNode(c) : c);
    });
    return e;
  }
  function sv(tag, attrs) {
    var e = document.createElementNS(SVGNS, tag);
    for (var k in attrs) e.setAttribute(k, attrs[k]);
    return e;
  }
  function plural(n, w) { return n + " " + w + (n === 1 ? "" : (/(s|x)$/.test(w) ? "es" : "s")); }
  function fmtTime(s) {
    if (s == null || !isFinite(s)) return "-";
    if (s < 1) return (s * 1000).toFixed(s < 0.01 ? 2 : 0) + " ms";
    if (s < 120) return s.toFixed(2) + " s";
    return Math.floor(s / 60) + " min " + Math.round(s % 60) + " s";
  }
  function fmtNum(x) { return x == null ? "-" : (Math.abs(x) >= 1000 ? x.toFixed(0) : +x.toPrecision(4) + ""); }

  // ------------------------------------------------------------------ data
  var meta = {}, records = [], sampleLines = null;
  function samplesOf(i) {
    // curve samples are parsed only when a file is opened: one line per record, in order
    if (sampleLines === null) {
      var s = document.getElementById("rotclean-samples");
      sampleLines = s ? s.textContent.replace(/^\n/, "").split("\n") : [];
    }
    var line = sampleLines[i];
    return line && line !== "{}" ? JSON.parse(line) : {};
  }
  function loadData() {
    meta = JSON.parse(document.getElementById("rotclean-meta").textContent || "{}");
    var text = document.getElementById("rotclean-records").textContent;
    var lines = text.split("\n");
    for (var i = 0; i < lines.length; i++) {
      if (lines[i].trim()) records.push(JSON.parse(lines[i]));
    }
  }

  function fileCounts(r) {
    var c = {};
    CODES.forEach(function (k) { c[k] = 0; });
    (r.warnings || []).forEach(function (p) { c[p.code] = (c[p.code] || 0) + (p.count || 0); });
    (r.channels || []).forEach(function (ch) {
      (ch.problems || []).forEach(function (p) { c[p.code] = (c[p.code] || 0) + (p.count || 0); });
    });
    return c;
  }
  function fixesOf(r) {
    var s = r.summary || {};
    return (s.sign_flips_fixed || 0) + (s.euler_jumps_fixed || 0) + (s.non_unit_fixed || 0);
  }
  function isCleanRun(r) {
    if (meta.command) return meta.command === "clean";
    return r.output != null || !!r.dry_run;
  }
  function statusOf(r, counts) {
    if (r.status !== "ok") return "error";
    var s = r.summary || {}, changed = (s.channels_changed || 0) > 0 || fixesOf(r) > 0;
    var fixable = false, warn = false, all = (r.warnings || []).slice();
    (r.channels || []).forEach(function (c) { all = all.concat(c.problems || []); });
    all.forEach(function (p) {
      if (!p.count) return;
      if (p.fixable && p.severity !== "info") fixable = true;
      else if (p.severity === "warning" || p.severity === "error") warn = true;
    });
    if (isCleanRun(r)) {
      if (changed) return r.dry_run ? "would_fix" : "fixed";
    } else if (fixable || r.passed === false) {
      return "needs_fix";
    }
    return warn ? "warnings" : "ok";
  }

  // ------------------------------------------------------------------ summary
  function renderSummary(root, rows, codes) {
    var files = rows.length, chans = 0, problems = 0, fixes = 0, failures = 0, elapsed = 0;
    var byCode = {}, filesByCode = {};
    rows.forEach(function (row) {
      var r = row.r;
      chans += (r.channels || []).length;
      fixes += fixesOf(r);
      if (r.status !== "ok") failures++;
      elapsed += r.elapsed || 0;
      codes.forEach(function (k) {
        var n = row.counts[k] || 0;
        if (SHOWN.indexOf(k) >= 0) problems += n;
        byCode[k] = (byCode[k] || 0) + n;
        if (n) filesByCode[k] = (filesByCode[k] || 0) + 1;
      });
    });
    var time = meta.wall_time != null ? meta.wall_time : elapsed;
    function card(n, label, bad, id) {
      return el("div", {cls: "card" + (bad ? " bad" : ""), id: id},
        [el("span", {cls: "n", text: String(n)}), el("span", {cls: "l", text: label})]);
    }
    var cards = el("div", {cls: "cards", role: "list", "aria-label": "Totals"}, [
      card(files, files === 1 ? "file" : "files", false, "sum-files"),
      card(chans, chans === 1 ? "channel" : "channels", false, "sum-channels"),
      card(problems, problems === 1 ? "problem" : "problems", false, "sum-problems"),
      card(fixes, fixes === 1 ? "fix" : "fixes", false, "sum-fixes"),
      card(failures, failures === 1 ? "failure" : "failures", failures > 0, "sum-failures"),
      card(fmtTime(time), meta.wall_time != null ? "wall time" : "time (sum of files)", false,
        "sum-time")
    ]);
    Array.prototype.forEach.call(cards.children, function (c) { c.setAttribute("role", "listitem"); });
    var tb = el("tbody");
    codes.forEach(function (k) {
      tb.appendChild(el("tr", null, [el("td", null, [el("code", {text: k})]),
        el("td", {cls: "num", text: String(byCode[k] || 0)}),
        el("td", {cls: "num", text: String(filesByCode[k] || 0)})]));
    });
    var codeTable = el("table", {cls: "mini", id: "by-code"}, [
      el("caption", {text: "Problems by code", style: "text-align:left;font-weight:600"}),
      el("thead", null, [el("tr", null, [el("th", {text: "code"}),
        el("th", {cls: "num", text: "count"}), el("th", {cls: "num", text: "files"})])]), tb]);
    var opts;
    if (meta.options) {
      var ob = el("tbody");
      Object.keys(meta.options).forEach(function (k) {
        var v = meta.options[k];
        ob.appendChild(el("tr", null, [el("td", null, [el("code", {text: k})]),
          el("td", {text: v === null ? "default" : String(v)})]));
      });
      opts = el("div", {id: "options"}, [el("table", {cls: "mini"}, [
        el("caption", {text: meta.command === "check" ? "Clean options (of the \u2018after\u2019 curves)" :
          "Options used" + (meta.command ? " (" + meta.command + ")" : ""),
          style: "text-align:left;font-weight:600"}), ob])]);
    } else {
      opts = el("div", {id: "options"}, [el("p", {cls: "note",
        text: "Options used: not recorded (report made from JSON lines)."})]);
    }
    root.appendChild(el("section", {"aria-labelledby": "sum-h"}, [
      el("h2", {id: "sum-h", text: "Summary"}),
      el("div", {cls: "summary"}, [cards, codeTable, opts])]));
  }

  // ------------------------------------------------------------------ table
  var rows = [], columns = [], tbody, shownEl, sortState = {key: null, dir: 1}, visible = [];
  var activeRow = null;

  var prefix = "";
  function commonFolder(paths) {
    if (!paths.length) return "";
    var p = paths[0];
    paths.forEach(function (q) {
      var i = 0;
      while (i < p.length && i < q.length && p[i] === q[i]) i++;
      p = p.slice(0, i);
    });
    var cut = p.lastIndexOf("/");
    return cut >= 0 ? p.slice(0, cut + 1) : "";
  }
  function shortPath(x) { return (x.r.input || "").slice(prefix.length); }

  function buildColumns(codes) {
    columns = [
      {key: "path", label: "File", cls: "path", get: shortPath},
      {key: "status", label: "Status", get: function (x) { return STATUS[x.status].rank; },
        cell: function (x) {
          return el("span", {cls: "st st-" + x.status, text: STATUS[x.status].label});
        }},
      {key: "format", label: "Format", get: function (x) { return x.r.format || ""; }},
      {key: "channels", label: "Channels", num: true,
        get: function (x) { return (x.r.channels || []).length; }}
    ];
    codes.forEach(function (k) {
      columns.push({key: "code:" + k, code: k, label: k.replace(/_/g, " "), num: true,
        get: function (x) { return x.counts[k] || 0; }});
    });
    columns.push(
      {key: "fixes", label: "Fixes", num: true, get: function (x) { return fixesOf(x.r); }},
      {key: "changed", label: "Changed", num: true,
        get: function (x) { return (x.r.summary || {}).channels_changed || 0; }},
      {key: "elapsed", label: "Time", num: true, get: function (x) { return x.r.elapsed || 0; },
        text: function (x) { return fmtTime(x.r.elapsed || 0); }},
      // the row names the file already: its error is shown without the leading "path: "
      {key: "error", label: "Error", cls: "err", get: function (x) {
        var e = x.r.error || "", p = (x.r.input || "") + ": ";
        return e.indexOf(p) === 0 ? e.slice(p.length) : e;
      }}
    );
  }

  function buildRow(x, i) {
    var tr = el("tr", {tabindex: "-1", "data-index": String(i), "data-status": x.status});
    columns.forEach(function (c) {
      var td;
      if (c.cell) td = el("td", null, [c.cell(x)]);
      else {
        var v = c.get(x);
        td = el("td", {text: c.text ? c.text(x) : String(v)});
        if (c.num && !v) td.className = "num zero";
        else if (c.num) td.className = "num";
      }
      if (c.cls) td.className = (td.className ? td.className + " " : "") + c.cls;
      td.setAttribute("data-col", c.key);
      tr.appendChild(td);
    });
    return tr;
  }

  function compare(a, b) {
    var c = columns.filter(function (c) { return c.key === sortState.key; })[0];
    if (!c) return a.i - b.i;
    var va = c.get(a), vb = c.get(b), d;
    if (typeof va === "number" && typeof vb === "number") d = va - vb;
    else d = String(va).localeCompare(String(vb), undefined, {numeric: true});
    return d * sortState.dir || a.i - b.i;
  }

  function applyView() {
    var q = document.getElementById("f-path").value.trim().toLowerCase();
    var st = document.getElementById("f-status").value;
    var code = document.getElementById("f-code").value;
    visible = rows.filter(function (x) {
      if (st && x.status !== st) return false;
      if (code && !(x.counts[code] > 0)) return false;
      if (q && shortPath(x).toLowerCase().indexOf(q) < 0) return false;
      return true;
    });
    visible.sort(compare);
    tbody.textContent = "";
    drawn = 0;
    drawRows(PAGE);
    shownEl.textContent = "Showing " + visible.length + " of " + plural(rows.length, "file");
    document.getElementById("no-rows").hidden = visible.length > 0;
    if (!activeRow || visible.indexOf(activeRow) < 0) setActive(visible[0] || null, false);
  }

  // rows are built and laid out a page at a time (a 2,000-file table at once costs seconds
  // of layout): the next page comes when the end of the table scrolls into view, from the
  // "more" button, or when the keyboard moves past the last drawn row
  var PAGE = 150, drawn = 0, moreBtn, moreObserver;
  function drawRows(n) {
    var end = Math.min(visible.length, drawn + n);
    if (end > drawn) {
      var frag = document.createDocumentFragment();
      for (var i = drawn; i < end; i++) {
        var x = visible[i];
        if (!x.tr) x.tr = buildRow(x, x.i);
        frag.appendChild(x.tr);
      }
      tbody.appendChild(frag);
      drawn = end;
    }
    var left = visible.length - drawn;
    moreBtn.hidden = left <= 0;
    moreBtn.textContent = "Show " + Math.min(left, PAGE) + " more of " + left + " remaining rows";
  }

  function setActive(x, focus) {
    if (activeRow && activeRow.tr) activeRow.tr.setAttribute("tabindex", "-1");
    activeRow = x;
    if (x) {
      var j = visible.indexOf(x);
      if (j >= drawn) drawRows(j + 1 - drawn + PAGE);
      x.tr.setAttribute("tabindex", "0");
      if (focus) x.tr.focus();
    }
  }

  function sortBy(key, th) {
    if (sortState.key === key) sortState.dir = -sortState.dir;
    else { sortState.key = key; sortState.dir = 1; }
    var ths = document.querySelectorAll("table.files thead th");
    Array.prototype.forEach.call(ths, function (h) {
      h.setAttribute("aria-sort", "none");
      h.querySelector(".arrow").textContent = "";
    });
    th.setAttribute("aria-sort", sortState.dir > 0 ? "ascending" : "descending");
    th.querySelector(".arrow").textContent = sortState.dir > 0 ? "\u25B2" : "\u25BC";
    applyView();
  }

  function renderTable(root, codes) {
    var statuses = {};
    rows.forEach(function (x) { statuses[x.status] = (statuses[x.status] || 0) + 1; });
    var fStatus = el("select", {id: "f-status"}, [el("option", {value: "", text: "all statuses"})]);
    Object.keys(STATUS).forEach(function (s) {
      if (statuses[s]) fStatus.appendChild(el("option", {value: s,
        text: STATUS[s].label + " (" + statuses[s] + ")"}));
    });
    var fCode = el("select", {id: "f-code"}, [el("option", {value: "", text: "any or none"})]);
    codes.forEach(function (k) {
      var n = rows.filter(function (x) { return x.counts[k] > 0; }).length;
      fCode.appendChild(el("option", {value: k, text: k + " (" + n + ")"}));
    });
    var fPath = el("input", {id: "f-path", type: "search", placeholder: "part of a path",
      autocomplete: "off"});
    shownEl = el("div", {id: "shown", role: "status", "aria-live": "polite"});
    var filters = el("div", {cls: "filters", role: "search"}, [
      el("label", null, ["Path contains", fPath]),
      el("label", null, ["Status", fStatus]),
      el("label", null, ["Has problem", fCode]), shownEl]);
    var trh = el("tr");
    columns.forEach(function (c) {
      var th = el("th", {scope: "col", "aria-sort": "none", "data-col": c.key,
        cls: (c.num ? "num" : "") + (c.code ? " code" : "")});
      var b = el("button", {type: "button", title: "Sort by " + c.label},
        [c.label, el("span", {cls: "arrow", "aria-hidden": "true"})]);
      b.addEventListener("click", function () { sortBy(c.key, th); });
      th.appendChild(b);
      trh.appendChild(th);
    });
    tbody = el("tbody");
    var table = el("table", {cls: "files", id: "file-table",
      "aria-label": "Files (Enter or Space opens a file's details; arrow keys move)"},
      [el("thead", null, [trh]), tbody]);
    moreBtn = el("button", {type: "button", cls: "more", id: "more-rows", hidden: ""});
    moreBtn.addEventListener("click", function () { drawRows(PAGE); });
    var wrap = el("div", {cls: "table-wrap"}, [table,
      el("p", {cls: "empty", id: "no-rows", text: "No file matches the filters.", hidden: ""}),
      moreBtn]);
    if ("IntersectionObserver" in window) {
      moreObserver = new IntersectionObserver(function (es) {
        if (!es.some(function (e) { return e.isIntersecting; })) return;
        moreObserver.unobserve(moreBtn);   // observing again reports the new state
        drawRows(PAGE);
        if (!moreBtn.hidden) moreObserver.observe(moreBtn);
      }, {root: wrap, rootMargin: "400px"});
      moreObserver.observe(moreBtn);
    }
    var under = prefix ? el("span", {cls: "under"}, [" under ", el("code", {id: "path-prefix", text: prefix})]) : null;
    root.appendChild(el("section", {"aria-labelledby": "files-h"}, [
      el("h2", {id: "files-h"}, ["Files", under]), filters, wrap]));
    fPath.addEventListener("input", applyView);
    fStatus.addEventListener("change", applyView);
    fCode.addEventListener("change", applyView);
    tbody.addEventListener("click", function (ev) {
      var tr = ev.target.closest("tr");
      if (!tr) return;
      var x = rows[+tr.getAttribute("data-index")];
      setActive(x, true);
      openDetails(x);
    });
    tbody.addEventListener("keydown", function (ev) {
      var tr = ev.target.closest("tr");
      if (!tr) return;
      var x = rows[+tr.getAttribute("data-index")], i = visible.indexOf(x), j = null;
      if (ev.key === "ArrowDown") j = Math.min(visible.length - 1, i + 1);
      else if (ev.key === "ArrowUp") j = Math.max(0, i - 1);
      else if (ev.key === "Home") j = 0;
      else if (ev.key === "End") j = visible.length - 1;
      else if (ev.key === "PageDown") j = Math.min(visible.length - 1, i + 10);
      else if (ev.key === "PageUp") j = Math.max(0, i - 10);
      else if (ev.key === "Enter" || ev.key === " ") {
        ev.preventDefault();
        openDetails(x);
        return;
      } else return;
      ev.preventDefault();
      setActive(visible[j], true);
      if (!details.hidden) openDetails(visible[j], true);
    });
  }

  // ------------------------------------------------------------------ details
  var details, openRow = null, observer = null;

  function closeDetails() {
    details.hidden = true;
    if (openRow) openRow.tr.classList.remove("open");
    var back = openRow;
    openRow = null;
    if (back) back.tr.focus();
  }

  function chanHasProblems(ch) {
    return (ch.problems || []).some(function (p) { return p.count > 0; });
  }

  function openDetails(x, keepFocus) {
    if (openRow) openRow.tr.classList.remove("open");
    openRow = x;
    x.tr.classList.add("open");
    var r = x.r;
    details.textContent = "";
    var title = el("h2", {id: "details-title", tabindex: "-1", text: r.input});
    var close = el("button", {type: "button", cls: "close", text: "Close (Esc)"});
    close.addEventListener("click", closeDetails);
    details.appendChild(el("div", {cls: "dhead"}, [title, close]));
    var dl = el("dl");
    function row(k, v) { if (v != null && v !== "") { dl.appendChild(el("dt", {text: k}));
      dl.appendChild(el("dd", null, [v])); } }
    row("status", el("span", {cls: "st st-" + x.status, text: STATUS[x.status].label}));
    row("format", r.format || "-");
    if (r.output) row("output", r.output);
    if (r.dry_run) row("dry run", "yes (nothing written)");
    if (r.passed != null) row("check", r.passed ? "passed" : "failed");
    row("channels", String((r.channels || []).length));
    row("fixes", String(fixesOf(r)));
    row("time", fmtTime(r.elapsed || 0));
    details.appendChild(dl);
    if (r.error) details.appendChild(el("p", {cls: "errbox", id: "details-error", text: r.error}));
    if ((r.warnings || []).length) {
      details.appendChild(el("h3", {text: "File warnings", style: "font-size:13px"}));
      details.appendChild(el("ul", null, (r.warnings || []).map(function (p) {
        return el("li", {cls: "warn", text: p.target + ": " + p.code + " " + p.count +
          (p.message ? " (" + p.message + ")" : "")});
      })));
    }
    var chans = r.channels || [];
    if (!x.samplesLoaded) {
      var smp = samplesOf(x.i);
      chans.forEach(function (c, k) { if (smp[k]) c.samples = smp[k]; });
      x.samplesLoaded = true;
    }
    var bad = chans.filter(chanHasProblems), good = chans.filter(function (c) { return !chanHasProblems(c); });
    if (observer) observer.disconnect();
    observer = "IntersectionObserver" in window ? new IntersectionObserver(function (es) {
      es.forEach(function (e) {
        if (e.isIntersecting) { observer.unobserve(e.target); drawPlot(e.target); }
      });
    }, {root: details, rootMargin: "200px"}) : null;
    if (bad.length) details.appendChild(el("h3", {style: "font-size:14px;margin:12px 0 0",
      text: plural(bad.length, "channel") + " with problems"}));
    bad.forEach(function (ch, i) {
      var box = channelBox(ch, i);
      details.appendChild(box);
      var plot = box.querySelector(".plot");
      plot._ch = ch;
      if (i < 2 || !observer) drawPlot(plot); else observer.observe(plot);
    });
    if (good.length) {
      var tb = el("tbody");
      good.forEach(function (ch) { tb.appendChild(channelRow(ch)); });
      var det = el("details", null, [
        el("summary", {text: plural(good.length, "channel") + " without problems"}),
        el("table", {cls: "chans"}, [el("thead", null, [el("tr", null,
          ["target", "representation", "interp.", "keys in \u2192 out", "fixes"].map(function (h) {
            return el("th", {text: h}); }))]), tb])]);
      if (!bad.length) det.setAttribute("open", "");
      details.appendChild(det);
    }
    if (!chans.length && !r.error) details.appendChild(el("p", {text: "No rotation channels."}));
    details.hidden = false;
    details.scrollTop = 0;
    if (!keepFocus) title.focus();
  }

  function reprOf(ch) { return ch.representation + (ch.order ? " " + ch.order : ""); }
  function fixText(ch) {
    var f = [];
    if (ch.sign_flips_fixed) f.push(plural(ch.sign_flips_fixed, "sign flip") + " fixed");
    if (ch.euler_jumps_fixed) f.push(plural(ch.euler_jumps_fixed, "Euler jump") + " fixed");
    if (ch.non_unit_fixed) f.push(ch.non_unit_fixed + " normalized");
    if (ch.resampled) f.push("resampled (" + ch.resampled + ")");
    if (ch.samples_changed && !ch.resampled) f.push(plural(ch.samples_changed, "sample") + " changed");
    return f.join(", ") || "none";
  }
  function channelRow(ch) {
    return el("tr", null, [el("td", {cls: "mono", text: ch.target}), el("td", {text: reprOf(ch)}),
      el("td", {text: ch.interpolation}), el("td", {text: ch.keys_in + " \u2192 " + ch.keys_out}),
      el("td", {text: fixText(ch)})]);
  }
  function channelBox(ch, i) {
    var dl = el("dl");
    function row(k, v) { dl.appendChild(el("dt", {text: k})); dl.appendChild(el("dd", {text: v})); }
    row("representation", reprOf(ch));
    row("interpolation", ch.interpolation);
    row("keys in \u2192 out", ch.keys_in + " \u2192 " + ch.keys_out);
    if (ch.time_range) row("time range", fmtNum(ch.time_range[0]) + " \u2013 " + fmtNum(ch.time_range[1]) + " s");
    row("fixes", fixText(ch));
    // problems; the unfixable ones are the channel's warnings (they remain in the output)
    var probs = el("ul", {cls: "problems"}, (ch.problems || []).filter(function (p) { return p.count; }).map(function (p) {
      var at = (p.first_times || []).filter(function (t) { return t != null; }).slice(0, 3)
        .map(function (t) { return fmtNum(t) + "s"; }).join(", ");
      var warn = !p.fixable;
      return el("li", {cls: warn ? "warn" : ""}, [warn ? "warning: " : "", el("code", {text: p.code}), " " + p.count +
        (at ? " (first at " + at + ")" : "") + (warn ? ", not fixable" : "") +
        (p.message ? ": " + p.message : "")]);
    }));
    var warns = null;
    return el("section", {cls: "chan", "data-target": ch.target}, [
      el("h3", {cls: "mono", text: ch.target}), dl, probs, warns,
      el("div", {cls: "plot", "data-plot": String(i)})]);
  }

  // ------------------------------------------------------------------ plots (SVG)
  function decode(d, scale) {
    var out = new Array(d.length), acc = 0;
    for (var i = 0; i < d.length; i++) {
      if (d[i] == null) { out[i] = NaN; continue; }
      acc += d[i];
      out[i] = acc / scale;
    }
    return out;
  }
  function marker(shape, x, y, color, title) {
    var g, s = 5;
    if (shape === "tri") g = sv("path", {d: "M" + (x - s) + "," + (y - s) + "L" + (x + s) + "," + (y - s) + "L" + x + "," + (y + s) + "Z"});
    else if (shape === "diamond") g = sv("path", {d: "M" + x + "," + (y - s) + "L" + (x + s) + "," + y + "L" + x + "," + (y + s) + "L" + (x - s) + "," + y + "Z"});
    else if (shape === "square") g = sv("rect", {x: x - s + 1, y: y - s + 1, width: 2 * s - 2, height: 2 * s - 2});
    else if (shape === "cross") g = sv("path", {d: "M" + (x - s) + "," + (y - s) + "L" + (x + s) + "," + (y + s) + "M" + (x + s) + "," + (y - s) + "L" + (x - s) + "," + (y + s), "stroke-width": 2.2, stroke: color});
    else g = sv("circle", {cx: x, cy: y, r: s - 1});
    g.setAttribute("fill", color);
    if (shape !== "cross") { g.setAttribute("stroke", "#1a1a1a"); g.setAttribute("stroke-width", "0.8"); }
    g.setAttribute("class", "mark mark-" + shape);
    if (title) { var t = sv("title", {}); t.textContent = title; g.appendChild(t); }
    return g;
  }
  function text(x, y, s, attrs) {
    var t = sv("text", Object.assign({x: x, y: y, "font-size": 11, fill: "#333"}, attrs || {}));
    t.textContent = s;
    return t;
  }
  function niceTicks(lo, hi, n) {
    var span = hi - lo || 1, step = Math.pow(10, Math.floor(Math.log10(span / n)));
    var err = span / n / step;
    step *= err >= 7.5 ? 10 : err >= 3.5 ? 5 : err >= 1.5 ? 2 : 1;
    var out = [];
    for (var v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(+v.toPrecision(12));
    return out;
  }
  function polyline(xs, ys, X, Y, attrs) {
    var pts = [], parts = [];
    for (var i = 0; i < xs.length; i++) {
      if (!isFinite(ys[i])) { if (pts.length) parts.push(pts); pts = []; continue; }
      pts.push(X(xs[i]).toFixed(1) + "," + Y(ys[i]).toFixed(1));
    }
    if (pts.length) parts.push(pts);
    return parts.map(function (p) { return sv("polyline", Object.assign({points: p.join(" "), fill: "none"}, attrs)); });
  }

  function drawPlot(box) {
    if (box._drawn) return;
    box._drawn = true;
    var ch = box._ch;
    box.appendChild(ch.samples ? curvePlot(ch) : timelinePlot(ch));
  }

  function curvePlot(ch) {
    var s = ch.samples, W = 600, L = 52, R = 12, top = 22, H1 = 120, gap = 26, H2 = 74, bottom = 30;
    var H = top + H1 + gap + H2 + bottom;
    var B = {t: decode(s.before.t, s.tscale), v: s.before.v.map(function (d) { return decode(d, s.vscale); }),
      st: decode(s.before.st, s.tscale), s: decode(s.before.s, s.sscale)};
    var A = {t: decode(s.after.t, s.tscale), v: s.after.v.map(function (d) { return decode(d, s.vscale); }),
      st: decode(s.after.st, s.tscale), s: decode(s.after.s, s.sscale)};
    var all = B.t.concat(A.t), t0 = Math.min.apply(null, all), t1 = Math.max.apply(null, all);
    if (!(t1 > t0)) { t1 = t0 + 1; }
    var vmin = Infinity, vmax = -Infinity;
    B.v.concat(A.v).forEach(function (a) { a.forEach(function (v) { if (isFinite(v)) { vmin = Math.min(vmin, v); vmax = Math.max(vmax, v); } }); });
    if (!(vmax > vmin)) { vmin -= 1; vmax += 1; }
    var pad = (vmax - vmin) * 0.06; vmin -= pad; vmax += pad;
    var X = function (t) { return L + (t - t0) / (t1 - t0) * (W - L - R); };
    var Y1 = function (v) { return top + (vmax - v) / (vmax - vmin) * H1; };
    var smax = 0, sa = A.s.filter(isFinite).slice().sort(function (a, b) { return a - b; });
    B.s.concat(A.s).forEach(function (v) { if (isFinite(v)) smax = Math.max(smax, v); });
    var p95 = sa.length ? sa[Math.floor(0.95 * (sa.length - 1))] : 0;
    var logScale = smax > 20 * Math.max(p95, 1);
    var sTop = logScale ? Math.log10(1 + smax) : Math.max(1, smax * 1.1);
    var f = logScale ? function (v) { return Math.log10(1 + Math.max(0, v)); } : function (v) { return v; };
    var y2 = top + H1 + gap;
    var Y2 = function (v) { return y2 + H2 - f(v) / sTop * H2; };
    var nFlips = ch.sign_flips || 0, nJumps = ch.euler_jumps || 0;
    var label = "Before/after plot of " + ch.target + ": " + (s.kind === "quat" ? "quaternion components" : "Euler angles (degrees)") +
      " and angular speed; " + plural(nFlips, "sign flip") + ", " + plural(nJumps, "Euler jump") + " marked";
    var svg = sv("svg", {viewBox: "0 0 " + W + " " + H, width: W, height: H, role: "img", "aria-label": label, "class": "curves"});
    svg.appendChild(sv("rect", {x: 0, y: 0, width: W, height: H, fill: "#fff"}));
    // axes and grid
    [[top, H1], [y2, H2]].forEach(function (p) {
      svg.appendChild(sv("rect", {x: L, y: p[0], width: W - L - R, height: p[1], fill: "none", stroke: "#c8ccd0"}));
    });
    niceTicks(t0, t1, 6).forEach(function (t) {
      var x = X(t);
      svg.appendChild(sv("line", {x1: x, x2: x, y1: top, y2: y2 + H2, stroke: "#eceef0"}));
      svg.appendChild(text(x, y2 + H2 + 13, fmtNum(t), {"text-anchor": "middle", "font-size": 10}));
    });
    svg.appendChild(text(W - R, y2 + H2 + 26, "time (s)", {"text-anchor": "end", "font-size": 10}));
    niceTicks(vmin, vmax, 4).forEach(function (v) {
      svg.appendChild(sv("line", {x1: L, x2: W - R, y1: Y1(v), y2: Y1(v), stroke: "#eceef0"}));
      svg.appendChild(text(L - 4, Y1(v) + 3, fmtNum(v), {"text-anchor": "end", "font-size": 10}));
    });
    svg.appendChild(text(L - 4, y2 + 8, fmtNum(smax), {"text-anchor": "end", "font-size": 10}));
    svg.appendChild(text(L - 4, y2 + H2, "0", {"text-anchor": "end", "font-size": 10}));
    svg.appendChild(text(L, y2 - 5, "angular speed (deg/s" + (logScale ? ", log scale" : "") + ")", {"font-size": 10.5}));
    // curves: before dashed and faded, after solid
    var step = ch.interpolation === "STEP";
    function stepify(xs, ys) {
      if (!step) return [xs, ys];
      var ox = [], oy = [];
      for (var i = 0; i < xs.length; i++) { if (i) { ox.push(xs[i]); oy.push(ys[i - 1]); } ox.push(xs[i]); oy.push(ys[i]); }
      return [ox, oy];
    }
    B.v.forEach(function (ys, k) {
      var p = stepify(B.t, ys);
      polyline(p[0], p[1], X, Y1, {stroke: COMP[k % 4], "stroke-width": 1.3, "stroke-dasharray": "4 3", opacity: 0.55, "class": "before"}).forEach(function (e) { svg.appendChild(e); });
    });
    A.v.forEach(function (ys, k) {
      var p = stepify(A.t, ys);
      polyline(p[0], p[1], X, Y1, {stroke: COMP[k % 4], "stroke-width": 1.7, "class": "after"}).forEach(function (e) { svg.appendChild(e); });
    });
    polyline(B.st, B.s, X, Y2, {stroke: "#D55E00", "stroke-width": 1.3, "stroke-dasharray": "4 3", "class": "before"}).forEach(function (e) { svg.appendChild(e); });
    polyline(A.st, A.s, X, Y2, {stroke: "#0072B2", "stroke-width": 1.7, "class": "after"}).forEach(function (e) { svg.appendChild(e); });
    [[B, "#D55E00"], [A, "#0072B2"]].forEach(function (p) {   // a lone interval is a dot
      if (p[0].st.length < 3) p[0].st.forEach(function (t, i) {
        if (isFinite(p[0].s[i])) svg.appendChild(sv("circle", {cx: X(t), cy: Y2(p[0].s[i]), r: 2.5, fill: p[1]}));
      });
    });
    // markers: flips (triangles) and jumps (diamonds), with a guide line through both panels
    function marks(times, m) {
      times.forEach(function (t) {
        var x = X(t);
        svg.appendChild(sv("line", {x1: x, x2: x, y1: top, y2: y2 + H2, stroke: m.color, "stroke-width": 1.2, "stroke-dasharray": "2 2"}));
        svg.appendChild(marker(m.shape, x, top + 6, m.color, m.label + " at " + fmtNum(t) + " s"));
        svg.appendChild(marker(m.shape, x, y2 + 6, m.color, m.label + " at " + fmtNum(t) + " s"));
      });
    }
    marks(s.flips || [], MARK.sign_flips);
    marks(s.jumps || [], MARK.euler_jumps);
    marks(s.ambiguous || [], MARK.ambiguous_180);
    // legend
    var lx = L, ly = 13;
    function leg(draw, label) {
      var g = sv("g", {"class": "legend"});
      draw(g, lx, ly);
      g.appendChild(text(lx + 20, ly + 4, label, {"font-size": 10.5}));
      svg.appendChild(g);
      lx += 28 + label.length * 6;
    }
    (s.labels || []).forEach(function (lab, k) {
      leg(function (g, x, y) { g.appendChild(sv("line", {x1: x, x2: x + 16, y1: y, y2: y, stroke: COMP[k % 4], "stroke-width": 2.2})); }, lab + (s.unit ? " (" + s.unit + ")" : ""));
    });
    leg(function (g, x, y) { g.appendChild(sv("line", {x1: x, x2: x + 16, y1: y, y2: y, stroke: "#444", "stroke-dasharray": "4 3", opacity: 0.7})); }, "before");
    leg(function (g, x, y) { g.appendChild(sv("line", {x1: x, x2: x + 16, y1: y, y2: y, stroke: "#444", "stroke-width": 1.8})); }, "after");
    if ((s.flips || []).length) leg(function (g, x, y) { g.appendChild(marker("tri", x + 8, y, MARK.sign_flips.color)); }, "sign flip");
    if ((s.jumps || []).length) leg(function (g, x, y) { g.appendChild(marker("diamond", x + 8, y, MARK.euler_jumps.color)); }, "Euler jump");
    if ((s.ambiguous || []).length) leg(function (g, x, y) { g.appendChild(marker("square", x + 8, y, MARK.ambiguous_180.color)); }, "180\u00b0 step");
    var note = s.keys[0] > s.points[0] || s.keys[1] > s.points[1] ?
      "keys " + s.keys[0] + " \u2192 " + s.keys[1] + " (" + s.points[0] + " / " + s.points[1] + " shown)" :
      "keys " + s.keys[0] + " \u2192 " + s.keys[1];
    var nf = (s.flips || []).length, nj = (s.jumps || []).length;
    if (nf < nFlips) note += "; first " + nf + " of " + nFlips + " flips marked";
    if (nj < nJumps) note += "; first " + nj + " of " + nJumps + " jumps marked";
    svg.appendChild(text(L, y2 + H2 + 26, note, {"font-size": 10, fill: "#555"}));
    return svg;
  }

  function timelinePlot(ch) {
    var W = 600, L = 52, R = 12, H = 54, y = 22;
    var tr = ch.time_range || [0, 1], t0 = tr[0] == null ? 0 : tr[0], t1 = tr[1] == null ? 1 : tr[1];
    if (!(t1 > t0)) t1 = t0 + 1;
    var X = function (t) { return L + (t - t0) / (t1 - t0) * (W - L - R); };
    var wrap = el("div");
    var svg = sv("svg", {viewBox: "0 0 " + W + " " + H, width: W, height: H, role: "img", "class": "timeline",
      "aria-label": "Times of the first problems of " + ch.target});
    svg.appendChild(sv("line", {x1: L, x2: W - R, y1: y, y2: y, stroke: "#9aa0a6"}));
    niceTicks(t0, t1, 6).forEach(function (t) {
      svg.appendChild(sv("line", {x1: X(t), x2: X(t), y1: y - 3, y2: y + 3, stroke: "#9aa0a6"}));
      svg.appendChild(text(X(t), y + 16, fmtNum(t), {"text-anchor": "middle", "font-size": 10}));
    });
    svg.appendChild(text(W - R, H - 2, "time (s)", {"text-anchor": "end", "font-size": 10}));
    (ch.problems || []).forEach(function (p) {
      var m = MARK[p.code] || MARK.other;
      (p.first_times || []).forEach(function (t) {
        if (t != null) svg.appendChild(marker(m.shape, X(t), y, m.color, m.label + " at " + fmtNum(t) + " s"));
      });
    });
    wrap.appendChild(svg);
    wrap.appendChild(el("p", {cls: "note", text: "First times of each problem. No curve data in this report: make it with --report (clean/check) to get before/after plots."}));
    return wrap;
  }

  // ------------------------------------------------------------------ main
  function main() {
    var app = document.getElementById("app");
    try { loadData(); } catch (e) {
      app.appendChild(el("p", {cls: "fatal", text: "The embedded report data could not be read: " + e.message}));
      throw e;
    }
    var sub = [plural(records.length, "file")];
    if (meta.command) sub.push("rotclean " + meta.command);
    if (meta.generated) sub.push("generated " + meta.generated);
    document.getElementById("subtitle").textContent = sub.join(" \u00b7 ");
    rows = records.map(function (r, i) {
      var counts = fileCounts(r);
      return {r: r, i: i, counts: counts, status: statusOf(r, counts)};
    });
    var codes = CODES.filter(function (k) {
      return ALWAYS.indexOf(k) >= 0 || rows.some(function (x) { return x.counts[k] > 0; });
    });
    prefix = commonFolder(records.map(function (r) { return r.input || ""; }));
    renderSummary(app, rows, codes);
    buildColumns(codes);
    renderTable(app, codes);
    details = el("aside", {id: "details", hidden: "", role: "region", "aria-labelledby": "details-title"});
    document.body.appendChild(details);
    details.addEventListener("keydown", function (ev) { if (ev.key === "Escape") closeDetails(); });
    document.addEventListener("keydown", function (ev) {
      if (ev.key === "Escape" && !details.hidden) closeDetails();
    });
    applyView();
    document.documentElement.setAttribute("data-ready", "1");
    window.rotcleanReport = {renderMs: performance.now() - t0, renderedAt: performance.now(),
      files: records.length};
    // after the first frame with the table laid out and painted
    requestAnimationFrame(function () {
      setTimeout(function () {
        window.rotcleanReport.paintedAt = performance.now();
        document.documentElement.setAttribute("data-painted", "1");
      }, 0);
    });
  }
  main();
})();
