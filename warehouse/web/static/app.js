/* yardscan warehouse: the operator's pages.
 *
 * Pan and zoom for the maps, the product table's search, filters and sorting (they narrow the
 * table rows and the map markers alike), the live update of an open yard page, and picking a
 * position on a small map. No inline scripts (the CSP forbids them): every piece of data comes
 * from data- attributes of the server-rendered page or from fetched JSON/HTML, and text is only
 * ever inserted with textContent.
 */
(function () {
  "use strict";

  var WGS84_A = 6378137.0;
  var WGS84_E2 = 6.69437999014e-3;

  function $(sel, root) { return (root || document).querySelector(sel); }
  function $all(sel, root) { return Array.prototype.slice.call((root || document).querySelectorAll(sel)); }
  function num(v) { var x = parseFloat(v); return isNaN(x) ? null : x; }

  /* ------------------------------------------------------------ local metres <-> WGS84 */

  function radii(lat0) {
    var s = Math.sin(lat0 * Math.PI / 180), w = 1 - WGS84_E2 * s * s;
    return { m: WGS84_A * (1 - WGS84_E2) / Math.pow(w, 1.5), n: WGS84_A / Math.sqrt(w) };
  }
  // Near the yard's origin the server's azimuthal equidistant frame equals the local tangent
  // plane to well under a centimetre per hundred metres.
  function toLatLon(lat0, lon0, x, y) {
    var r = radii(lat0);
    return [lat0 + y / r.m * 180 / Math.PI, lon0 + x / (r.n * Math.cos(lat0 * Math.PI / 180)) * 180 / Math.PI];
  }
  function toXY(lat0, lon0, lat, lon) {
    var r = radii(lat0);
    return [(lon - lon0) * Math.PI / 180 * r.n * Math.cos(lat0 * Math.PI / 180), (lat - lat0) * Math.PI / 180 * r.m];
  }

  function svgPoint(svg, cx, cy) {
    var m = svg.getScreenCTM();
    if (!m) return { x: 0, y: 0 };
    return new DOMPoint(cx, cy).matrixTransform(m.inverse());
  }

  /* ------------------------------------------------------------ pan and zoom */

  function niceLength(maxM) {
    var k = Math.pow(10, Math.floor(Math.log10(maxM)));
    var steps = [5, 2, 1];
    for (var i = 0; i < steps.length; i++) if (steps[i] * k <= maxM) return steps[i] * k;
    return k;
  }
  function lengthLabel(m) {
    if (m >= 1000) return (m / 1000) + " km";
    if (m >= 1) return m + " m";
    return Math.round(m * 100) + " cm";
  }

  function panZoom(svg, box) {
    var homeAttr = svg.getAttribute("viewBox"), b = homeAttr.split(/[\s,]+/).map(Number);
    var home = { x: b[0], y: b[1], w: b[2], h: b[3] };
    var vb = { x: home.x, y: home.y, w: home.w, h: home.h };
    var minW = Math.max(home.w / 300, 2), maxW = home.w * 4;
    var scale = $(".scale", box);
    var justDragged = false;

    function drawScale() {
      if (!scale) return;
      var m = svg.getScreenCTM();
      if (!m || !m.a) return;
      var len = niceLength(130 / m.a), px = len * m.a;
      scale.querySelector(".sbl").setAttribute("d", "M10 20V24H" + (10 + px).toFixed(1) + "V20");
      scale.querySelector(".sbt").textContent = lengthLabel(len);
      scale.querySelector(".sbg").setAttribute("width", (px + 20).toFixed(0));
      scale.setAttribute("width", (px + 20).toFixed(0));
    }
    function apply() {
      svg.setAttribute("viewBox", [vb.x, vb.y, vb.w, vb.h].map(function (v) { return +v.toFixed(3); }).join(" "));
      drawScale();
    }
    function zoomAt(f, cx, cy) {
      var p = svgPoint(svg, cx, cy);
      var nw = Math.min(maxW, Math.max(minW, vb.w / f)), k = nw / vb.w;
      vb = { x: p.x - (p.x - vb.x) * k, y: p.y - (p.y - vb.y) * k, w: nw, h: vb.h * k };
      apply();
    }
    function centre() {
      var r = svg.getBoundingClientRect();
      return [r.left + r.width / 2, r.top + r.height / 2];
    }

    svg.addEventListener("wheel", function (e) {
      e.preventDefault();
      var d = e.deltaMode === 1 ? e.deltaY * 33 : e.deltaMode === 2 ? e.deltaY * 400 : e.deltaY;
      zoomAt(Math.pow(1.0018, -d), e.clientX, e.clientY);
    }, { passive: false });

    var ptrs = new Map(), dragging = false, travelled = 0, pinch = null;
    function pinchState() {
      var ps = Array.from(ptrs.values());
      return { d: Math.hypot(ps[0].x - ps[1].x, ps[0].y - ps[1].y), cx: (ps[0].x + ps[1].x) / 2, cy: (ps[0].y + ps[1].y) / 2 };
    }
    svg.addEventListener("pointerdown", function (e) {
      if (e.pointerType === "mouse" && e.button !== 0) return;
      ptrs.set(e.pointerId, { x: e.clientX, y: e.clientY });
      if (ptrs.size === 1) { travelled = 0; dragging = false; }
      if (ptrs.size === 2) pinch = pinchState();
    });
    svg.addEventListener("pointermove", function (e) {
      var p = ptrs.get(e.pointerId);
      if (!p) return;
      var m = svg.getScreenCTM();
      if (!m) return;
      var dx = e.clientX - p.x, dy = e.clientY - p.y;
      p.x = e.clientX; p.y = e.clientY;
      if (ptrs.size === 1) {
        travelled += Math.abs(dx) + Math.abs(dy);
        if (!dragging && travelled > 5) {
          dragging = true;
          // Capture only once it is a drag: a plain click must still reach the marker's link.
          try { svg.setPointerCapture(e.pointerId); } catch (err) { /* pointer gone */ }
          svg.classList.add("dragging");
        }
        if (dragging) { vb.x -= dx / m.a; vb.y -= dy / m.d; apply(); }
      } else if (ptrs.size === 2) {
        dragging = true;
        var s = pinchState();
        if (pinch && pinch.d > 0 && s.d > 0) {
          vb.x -= (s.cx - pinch.cx) / m.a; vb.y -= (s.cy - pinch.cy) / m.d;
          zoomAt(s.d / pinch.d, s.cx, s.cy);
        }
        pinch = s;
      }
    });
    function up(e) {
      if (!ptrs.has(e.pointerId)) return;
      ptrs.delete(e.pointerId);
      if (ptrs.size < 2) pinch = null;
      if (ptrs.size === 0 && dragging) {
        dragging = false;
        justDragged = true;
        svg.classList.remove("dragging");
        setTimeout(function () { justDragged = false; }, 80);
      }
    }
    svg.addEventListener("pointerup", up);
    svg.addEventListener("pointercancel", up);
    svg.addEventListener("click", function (e) {
      if (justDragged) { e.preventDefault(); e.stopPropagation(); justDragged = false; }
    }, true);

    $all("[data-zoom]", box).forEach(function (btn) {
      btn.addEventListener("click", function () {
        var c = centre();
        if (btn.dataset.zoom === "in") zoomAt(1.6, c[0], c[1]);
        else if (btn.dataset.zoom === "out") zoomAt(1 / 1.6, c[0], c[1]);
        else { vb = { x: home.x, y: home.y, w: home.w, h: home.h }; svg.setAttribute("viewBox", homeAttr); drawScale(); }
      });
    });
    if (window.ResizeObserver) new ResizeObserver(drawScale).observe(svg);
    else window.addEventListener("resize", drawScale);
    drawScale();
    return { zoomAt: zoomAt };
  }

  /* ------------------------------------------------------------ the yard page */

  function yardPage(svg, box) {
    var table = $("#ptable");
    var q = $("#f-q"), st = $("#f-s"), tmin = $("#f-min"), tmax = $("#f-max"), out = $("#f-n");
    var tip = $(".tip", box), hlr = $("#hlr");
    var index = new Map();
    var sortKey = null, sortDir = 1;

    function reindex() {
      index = new Map();
      var body = $("#rows");
      for (var i = 0; i < body.rows.length; i++) {
        var tr = body.rows[i];
        index.set(tr.dataset.productId, { tr: tr, mk: null });
      }
      $all("#mk [data-product-id]").forEach(function (a) {
        var e = index.get(a.dataset.productId);
        if (e) e.mk = a; else index.set(a.dataset.productId, { tr: null, mk: a });
      });
    }

    function applyFilters() {
      var text = q.value.trim().toLowerCase(), status = st.value;
      var lo = num(tmin.value), hi = num(tmax.value);
      if (lo === null) lo = 0;
      if (hi === null) hi = 5;
      var shown = 0, total = 0;
      index.forEach(function (e, id) {
        var ok = !text || id.toLowerCase().indexOf(text) >= 0;
        if (e.tr) {
          var d = e.tr.dataset, t = parseFloat(d.t);
          total++;
          if (ok && status === "verify") ok = d.v === "1";
          else if (ok && status) ok = d.s === status;
          if (ok && (t < lo - 1e-9 || t > hi + 1e-9)) ok = false;
          e.tr.hidden = !ok;
          if (ok) shown++;
        }
        if (e.mk) e.mk.classList.toggle("off", !ok);
      });
      out.textContent = shown === total ? total + " products" : shown + " of " + total + " products";
    }

    function cmp(a, b) {
      if (a === b) return 0;
      if (a === null || a === "") return 1;
      if (b === null || b === "") return -1;
      return a < b ? -1 : 1;
    }
    var keys = {
      id: function (tr) { return [tr.dataset.productId]; },
      s: function (tr) { return [tr.dataset.s, tr.dataset.v === "1" ? 0 : 1]; },
      t: function (tr) { return [num(tr.dataset.t)]; },
      pos: function (tr) { var xy = tr.cells[3].textContent.split(","); return [num(xy[0]), num(xy[1])]; },
      seen: function (tr) { var t = tr.cells[4].textContent; return [t.charAt(0) === "\u2014" ? "" : t]; }
    };
    function applySort() {
      $all("th[data-col]", table).forEach(function (th) {
        if (th.dataset.col === sortKey) th.setAttribute("aria-sort", sortDir > 0 ? "ascending" : "descending");
        else th.removeAttribute("aria-sort");
      });
      if (!sortKey) return;
      var body = $("#rows"), f = keys[sortKey];
      var keyed = Array.prototype.map.call(body.rows, function (tr) { return [f(tr), tr]; });
      keyed.sort(function (a, b) {
        for (var i = 0; i < a[0].length; i++) {
          var c = cmp(a[0][i], b[0][i]);
          if (c) return (a[0][i] === null || b[0][i] === null || a[0][i] === "" || b[0][i] === "") ? c : sortDir * c;
        }
        return cmp(a[1].dataset.productId, b[1].dataset.productId);
      });
      var frag = document.createDocumentFragment();
      keyed.forEach(function (k) { frag.appendChild(k[1]); });
      body.appendChild(frag);
    }
    $all("th[data-col] button", table).forEach(function (btn) {
      btn.addEventListener("click", function () {
        var key = btn.dataset.sort;
        if (sortKey === key) sortDir = -sortDir; else { sortKey = key; sortDir = 1; }
        applySort();
      });
    });
    [q, st, tmin, tmax].forEach(function (el) { el.addEventListener("input", applyFilters); el.addEventListener("change", applyFilters); });
    $("#filters").addEventListener("submit", function (e) { e.preventDefault(); });

    var rel = $("#relt");
    function relToggle() { svg.classList.toggle("norel", !rel.checked); }
    rel.addEventListener("change", relToggle);

    // Hover: a tooltip with id and trust on the map, and the row and the marker highlighted together.
    function marker(id) { var e = index.get(id); return e ? e.mk : null; }
    function highlight(id) {
      var u = marker(id);
      if (!u || u.classList.contains("off")) { hlr.classList.add("hide"); return; }
      hlr.setAttribute("x", u.getAttribute("x"));
      hlr.setAttribute("y", u.getAttribute("y"));
      hlr.classList.remove("hide");
    }
    function unhighlight() { hlr.classList.add("hide"); }
    function placeTip(cx, cy) {
      var r = box.getBoundingClientRect();
      var x = cx - r.left + 14, y = cy - r.top + 14;
      var w = tip.offsetWidth, h = tip.offsetHeight;
      if (x + w > r.width - 6) x = Math.max(6, cx - r.left - w - 10);
      if (y + h > r.height - 6) y = Math.max(6, cy - r.top - h - 10);
      tip.style.left = x + "px";
      tip.style.top = y + "px";
    }
    var hoverRow = null;
    svg.addEventListener("pointerover", function (e) {
      var a = e.target.closest ? e.target.closest("#mk [data-product-id]") : null;
      if (!a) return;
      var id = a.dataset.productId, entry = index.get(id), d = entry && entry.tr ? entry.tr.dataset : null;
      tip.textContent = "";
      var strong = document.createElement("strong");
      strong.textContent = id;
      tip.appendChild(strong);
      if (d) tip.appendChild(document.createTextNode(" · trust " + parseFloat(d.t).toFixed(1) + " · " + d.s + (d.v === "1" ? " · to verify" : "")));
      tip.hidden = false;
      placeTip(e.clientX, e.clientY);
      if (hoverRow) hoverRow.classList.remove("hl");
      hoverRow = entry && entry.tr;
      if (hoverRow) hoverRow.classList.add("hl");
    });
    svg.addEventListener("pointermove", function (e) { if (!tip.hidden) placeTip(e.clientX, e.clientY); });
    // A click on a marker opens its product (ctrl/cmd or the middle button: in a new tab).
    function productUrl(mk) { return $("#mk").dataset.base + encodeURIComponent(mk.dataset.productId); }
    function markerOf(e) { return e.target.closest ? e.target.closest("#mk [data-product-id]") : null; }
    svg.addEventListener("click", function (e) {
      var mk = markerOf(e);
      if (!mk || e.defaultPrevented) return;
      if (e.ctrlKey || e.metaKey || e.shiftKey) window.open(productUrl(mk), "_blank", "noopener");
      else window.location.assign(productUrl(mk));
    });
    svg.addEventListener("auxclick", function (e) {
      var mk = markerOf(e);
      if (mk && e.button === 1) { e.preventDefault(); window.open(productUrl(mk), "_blank", "noopener"); }
    });
    svg.addEventListener("pointerout", function (e) {
      var a = e.target.closest ? e.target.closest("#mk [data-product-id]") : null;
      if (!a) return;
      tip.hidden = true;
      if (hoverRow) { hoverRow.classList.remove("hl"); hoverRow = null; }
    });
    function rowOf(e) { return e.target.closest ? e.target.closest("#rows tr") : null; }
    table.addEventListener("mouseover", function (e) { var tr = rowOf(e); if (tr) highlight(tr.dataset.productId); });
    table.addEventListener("mouseleave", unhighlight);
    table.addEventListener("focusin", function (e) { var tr = rowOf(e); if (tr) highlight(tr.dataset.productId); });
    table.addEventListener("focusout", unhighlight);

    // Live: poll the event log; on news, fetch the server-rendered layers and swap them in,
    // keeping the view (pan/zoom), the filters and the sort order.
    var live = $("#live");
    var lastEvent = parseInt(live.dataset.lastEvent, 10) || 0, busy = false, stopped = false;
    function setLive(state, text) {
      live.classList.remove("on", "err", "off");
      live.classList.add(state);
      live.querySelector(".lt").textContent = text;
    }
    function swap(doc, id) {
      var fresh = doc.getElementById(id), old = document.getElementById(id);
      if (fresh && old) old.replaceWith(document.importNode(fresh, true));
    }
    function refresh() {
      return fetch(live.dataset.fragmentUrl, { credentials: "same-origin", cache: "no-store", headers: { Accept: "text/html" } })
        .then(function (r) {
          if (!r.ok || r.redirected) throw new Error("fragment " + r.status);
          return r.text();
        })
        .then(function (html) {
          var doc = new DOMParser().parseFromString(html, "text/html");
          var frag = doc.getElementById("frag");
          if (!frag) throw new Error("no fragment");
          ["rel", "mk", "rows", "counts"].forEach(function (id) { swap(doc, id); });
          $("#nrel").textContent = frag.dataset.relations;
          lastEvent = Math.max(lastEvent, parseInt(frag.dataset.lastEvent, 10) || 0);
          reindex();
          applySort();
          applyFilters();
          var now = new Date();
          setLive("on", "Live · updated " + now.toLocaleTimeString());
        });
    }
    function poll() {
      if (busy || stopped) return;
      busy = true;
      fetch(live.dataset.eventsUrl + "?after=" + lastEvent + "&limit=1",
            { credentials: "same-origin", cache: "no-store", headers: { Accept: "application/json" } })
        .then(function (r) {
          if (r.status === 401 || r.status === 403) { stopped = true; setLive("off", "Signed out: reload the page"); return null; }
          if (!r.ok) throw new Error("events " + r.status);
          return r.json();
        })
        .then(function (j) {
          if (j && j.items && j.items.length) return refresh();
          if (j && !live.classList.contains("on")) setLive("on", "Live");
          return null;
        })
        .catch(function () { setLive("err", "Offline, retrying…"); })
        .then(function () { busy = false; });
    }
    if (live.dataset.eventsUrl) {
      setLive("on", "Live");
      setInterval(poll, 1000);
    }

    reindex();
    relToggle();
    // The server rendered everything visible: filter only when the browser restored a filter
    // (back/forward), so the first paint does not wait for 2,000 needless DOM writes.
    if (q.value || st.value || (num(tmin.value) || 0) > 0 || (num(tmax.value) === null ? 5 : num(tmax.value)) < 5) applyFilters();
  }

  /* ------------------------------------------------------------ picking a point on a small map */

  function pickMap(svg) {
    var mode = svg.dataset.pick, pk = $(".pk", svg);
    function place(x, y) {
      if (!pk) return;
      pk.setAttribute("x", x.toFixed(2));
      pk.setAttribute("y", (-y).toFixed(2));
      pk.classList.remove("hide");
    }
    if (mode === "nav") {
      svg.addEventListener("click", function (e) {
        var p = svgPoint(svg, e.clientX, e.clientY);
        place(p.x, -p.y);
        var u = new URL(window.location.href);
        u.searchParams.set("x_m", p.x.toFixed(2));
        u.searchParams.set("y_m", (-p.y).toFixed(2));
        u.searchParams.delete("cursor");
        u.searchParams.delete("msg");
        u.hash = "";
        window.location.assign(u.toString());
      });
      return;
    }
    var lat0 = parseFloat(svg.dataset.originLat), lon0 = parseFloat(svg.dataset.originLon);
    var form = svg.closest("form"), latIn = $("input[name=lat]", form), lonIn = $("input[name=lon]", form);
    svg.addEventListener("click", function (e) {
      var p = svgPoint(svg, e.clientX, e.clientY), x = p.x, y = -p.y;
      place(x, y);
      var ll = toLatLon(lat0, lon0, x, y);
      latIn.value = ll[0].toFixed(8);
      lonIn.value = ll[1].toFixed(8);
    });
    function typed() {
      var lat = num(latIn.value), lon = num(lonIn.value);
      if (lat === null || lon === null) return;
      var xy = toXY(lat0, lon0, lat, lon);
      place(xy[0], xy[1]);
    }
    latIn.addEventListener("input", typed);
    lonIn.addEventListener("input", typed);
  }

  /* ------------------------------------------------------------ start */

  function start() {
    $all(".map").forEach(function (box) {
      var svg = $("svg.pz", box);
      if (!svg) return;
      panZoom(svg, box);
      if (svg.id === "ymap") yardPage(svg, box);
    });
    $all("svg[data-pick]").forEach(pickMap);
    requestAnimationFrame(function () {
      requestAnimationFrame(function () {
        document.body.dataset.mapReady = "1";
        if (window.performance && performance.mark) performance.mark("map-drawn");
      });
    });
  }
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", start);
  else start();
})();
