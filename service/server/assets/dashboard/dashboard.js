// Pinpoint ground-station dashboard. Written here, served by pinpointd, no external code.
//
// Live data: the SSE stream /api/v1/events (`state` up to 10 Hz, `stats` and `timings` every
// second, `map` when a DEM fusion or hazard assessment finishes). On a `map` event the page
// refetches the layers (/api/v1/hazard?layer=elevation,hazard,safe), the ranked sites
// (/api/v1/site) and the best site's egress path (/api/v1/egress), at most once a second.
// The hillshade is computed here from the elevation grid and its cell size.
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  // Canonical JSON writes NaN as the string "NaN" and 64-bit integers as strings.
  const num = (v) => (v === undefined || v === null ? NaN : Number(v));
  const fin = (v) => Number.isFinite(v);
  // Fixed digits, without a "-0.00" for a value that rounds to zero.
  const fmt = (v, d = 1) => (fin(v) ? (Math.abs(v) < 0.5 * 10 ** -d ? 0 : v).toFixed(d) : "—");
  const DEG = 180 / Math.PI;
  const MAX_GRID = 256; // cells per side fetched for the map
  const MAP_MIN_INTERVAL_MS = 1000;
  const TRACK_MAX = 20000;

  const S = {
    state: null,
    stats: null,
    track: [],
    grid: null, // {geometry, elevation, hazard, safe, tNs}
    base: null, // offscreen canvas: hillshade + hazard overlay
    sites: [],
    sitesReason: "waiting for the first hazard assessment…",
    egress: null,
    egressReason: "",
    lander: null,
    mapEvent: null,
    mapPending: false,
    mapDirty: false,
    mapTimer: null,
    lastMapFetch: -1e9,
  };
  // Counters a test (or a curious person) can read.
  const hooks = { stateEvents: 0, statsEvents: 0, mapEvents: 0, mapRenders: 0, sitesShown: 0, errors: [] };
  window.pinpointDashboard = hooks;

  const vec = (e) => (e && e.value ? { x: num(e.value.x), y: num(e.value.y), z: num(e.value.z) } : null);
  const scalar = (e) => (e && e.value !== undefined ? num(e.value) : NaN);
  const reasonFor = (state, field) => {
    const u = (state.unavailable || []).find((r) => r.field === field);
    return u ? u.reason : null;
  };
  const setText = (id, text, cls) => {
    const el = $(id);
    el.textContent = text;
    el.className = el.className.replace(/\bunavail\b/g, "").trim() + (cls ? " " + cls : "");
  };

  // ---- the state panel -------------------------------------------------------------------
  function quatToEuler(q) {
    // Body (FLU) -> map (ENU), Hamilton, scalar first; ZYX angles.
    const { w, x, y, z } = q;
    const roll = Math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y));
    const pitch = Math.asin(Math.max(-1, Math.min(1, 2 * (w * y - z * x))));
    const yaw = Math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z));
    return { roll: roll * DEG, pitch: pitch * DEG, yaw: yaw * DEG };
  }

  function showEstimate(id, srcId, value, unit, digits, est, state, field) {
    if (fin(value)) {
      setText(id, `${fmt(value, digits)} ${unit}`);
      const sigma = est && est.sigma !== undefined ? num(est.sigma) : NaN;
      if (srcId) {
        const sig = fin(sigma) ? `±${sigma < 1 ? sigma.toPrecision(2) : sigma.toFixed(digits)} ${unit} · ` : "";
        $(srcId).textContent = `${sig}${est && est.source ? est.source : ""}`;
      }
    } else {
      setText(id, "unavailable", "unavail");
      if (srcId) $(srcId).textContent = reasonFor(state, field) ? "see below" : "";
    }
  }

  function onState(s) {
    hooks.stateEvents += 1;
    S.state = s;
    const t = num(s.tNs) * 1e-9;
    $("mission-t").textContent = fin(t) ? `${t.toFixed(2)} s` : "—";
    $("snap-seq").textContent = s.snapshotSeq || "—";

    showEstimate("altitude", "altitude-src", scalar(s.altitudeAglM), "m", 1, s.altitudeAglM, s, "altitude_agl_m");
    showEstimate("ttc", "ttc-src", scalar(s.timeToContactS), "s", 1, s.timeToContactS, s, "time_to_contact_s");
    const tf = scalar(s.flowTimeToContactS);
    if (fin(tf)) setText("ttc-flow", `${fmt(tf, 1)} s`);
    else setText("ttc-flow", "unavailable", "unavail");

    const v = vec(s.velocityMapMS);
    if (v && fin(v.x)) {
      setText("vel", `${fmt(v.x, 2)}  ${fmt(v.y, 2)}  ${fmt(v.z, 2)} m/s`);
      const h = Math.hypot(v.x, v.y);
      const sp = Math.hypot(v.x, v.y, v.z);
      setText("speed", `${fmt(sp, 2)} / ${fmt(h, 2)} / ${fmt(-v.z, 2)} m/s`);
    } else {
      setText("vel", "unavailable", "unavail");
      setText("speed", "unavailable", "unavail");
    }
    const vf = vec(s.flowVelocityMapMS);
    if (vf && fin(vf.x)) setText("vel-flow", `${fmt(vf.x, 2)}  ${fmt(vf.y, 2)}  ${fmt(vf.z, 2)} m/s`);
    else setText("vel-flow", "unavailable", "unavail");

    const q = s.attitude && s.attitude.attitude;
    if (q && fin(num(q.w))) {
      const e = quatToEuler({ w: num(q.w), x: num(q.x), y: num(q.y), z: num(q.z) });
      setText("att", `${fmt(e.roll, 2)}°  ${fmt(e.pitch, 2)}°  ${fmt(e.yaw, 1)}°`);
    } else setText("att", "unavailable", "unavail");

    const p = vec(s.positionMapM);
    if (p && fin(p.x)) {
      setText("pos", `${fmt(p.x, 1)}  ${fmt(p.y, 1)}  ${fmt(p.z, 1)} m`);
      const last = S.track[S.track.length - 1];
      if (!last || Math.hypot(last.x - p.x, last.y - p.y) > 0.05) {
        S.track.push({ x: p.x, y: p.y });
        if (S.track.length > TRACK_MAX) S.track = S.track.filter((_, i) => i % 2 === 0);
      }
    } else setText("pos", "unavailable", "unavail");

    const g = s.groundSlope;
    if (g && fin(num(g.slopeRad))) {
      setText("slope", `${(num(g.slopeRad) * DEG).toFixed(2)}° toward ${(num(g.aspectRad) * DEG).toFixed(0)}° (${g.source || ""})`);
    } else setText("slope", "unavailable", "unavail");

    const ul = $("unavailable");
    ul.replaceChildren(
      ...(s.unavailable || []).map((u) => {
        const li = document.createElement("li");
        li.textContent = `${u.field}: ${u.reason}`;
        return li;
      }),
    );
    renderSensors();
    draw();
  }

  // ---- sensors, stats, timings ---------------------------------------------------------------
  function renderSensors() {
    const s = S.state;
    if (!s) return;
    const ages = {};
    for (const r of (S.stats && S.stats.sensors) || []) ages[r.sensorId] = num(r.lastFrameAgeS);
    const rows = (s.sensors || []).map((h) => {
      const tr = document.createElement("tr");
      const status = String(h.status || "SENSOR_STATUS_UNSPECIFIED").replace("SENSOR_STATUS_", "").toLowerCase();
      const td = (text) => {
        const c = document.createElement("td");
        c.textContent = text;
        return c;
      };
      const health = document.createElement("td");
      const badge = document.createElement("span");
      badge.className = `badge ${status}`;
      badge.textContent = status.replace("_", " ");
      health.append(badge);
      if (h.reason) {
        const r = document.createElement("div");
        r.className = "reason";
        r.textContent = h.reason;
        health.append(r);
      }
      tr.append(td(h.sensorId), td(h.kind), health, td(fmt(ages[h.sensorId], 2)));
      return tr;
    });
    $("sensors").tBodies[0].replaceChildren(...rows);
  }

  function onStats(st) {
    hooks.statsEvents += 1;
    S.stats = st;
    $("ingest").textContent =
      `ingest: ${st.acceptedTotal} accepted, ${st.rejectedTotal} rejected, ${st.queueDroppedTotal} dropped from queues · ` +
      `${st.snapshotsPublished} snapshots · up ${fmt(num(st.uptimeS), 0)} s`;
    renderSensors();
  }

  function onTimings(t) {
    const ms = (v) => (v === undefined || v === null ? "—" : fmt(num(v) * 1e3, 1));
    const rows = (t.stages || []).map((st) => {
      const tr = document.createElement("tr");
      const name = document.createElement("td");
      name.textContent = st.label || st.name;
      tr.append(name);
      if (st.unavailable) {
        const c = document.createElement("td");
        c.colSpan = 4;
        c.className = "unavail";
        c.textContent = `unavailable: ${st.unavailable}`;
        tr.append(c);
      } else {
        for (const v of [ms(st.lastS), ms(st.meanS), ms(st.maxS), st.count === undefined ? "—" : String(st.count)]) {
          const c = document.createElement("td");
          c.textContent = v;
          tr.append(c);
        }
      }
      return tr;
    });
    $("timings").tBodies[0].replaceChildren(...rows);
  }

  // ---- the map: fetch -------------------------------------------------------------------------
  async function getJson(path) {
    const r = await fetch(path, { cache: "no-store" });
    let body = null;
    try {
      body = await r.json();
    } catch (e) {
      body = { reason: `not JSON (${e})` };
    }
    return { ok: r.ok, status: r.status, body };
  }

  function onMapEvent(m) {
    hooks.mapEvents += 1;
    S.mapEvent = m;
    scheduleMap();
  }

  function scheduleMap() {
    if (S.mapPending) {
      S.mapDirty = true;
      return;
    }
    const wait = S.lastMapFetch + MAP_MIN_INTERVAL_MS - performance.now();
    if (wait > 0) {
      if (!S.mapTimer) S.mapTimer = setTimeout(() => ((S.mapTimer = null), scheduleMap()), wait);
      return;
    }
    refreshMap();
  }

  function strideFor(geometry) {
    if (!geometry) return 1;
    const n = Math.max(num(geometry.rows), num(geometry.cols));
    return fin(n) && n > MAX_GRID ? Math.ceil(n / MAX_GRID) : 1;
  }

  const floats = (values) => Float32Array.from(values || [], num);

  async function refreshMap() {
    const m = S.mapEvent;
    if (!m) return;
    S.mapPending = true;
    S.lastMapFetch = performance.now();
    try {
      const stride = strideFor(m.geometry);
      const layerPath = m.hazard && m.hazard.available
        ? `/api/v1/hazard?layer=elevation,hazard,safe&stride=${stride}`
        : `/api/v1/hazard?layer=elevation&stride=${stride}`;
      const [layers, sites, egress] = await Promise.all([
        m.dem && m.dem.available ? getJson(layerPath) : Promise.resolve(null),
        getJson("/api/v1/site?top_k=10"),
        getJson("/api/v1/egress?rank=0"),
      ]);
      if (layers && layers.ok) {
        const byName = {};
        for (const l of layers.body.layers || []) byName[l.name] = floats(l.values);
        S.grid = {
          geometry: layers.body.geometry,
          elevation: byName.elevation,
          hazard: byName.hazard || null,
          safe: byName.safe || null,
          tNs: layers.body.tNs,
        };
        S.base = renderBase(S.grid);
        hooks.mapRenders += 1;
        $("map-status").textContent = "";
      } else {
        const reason = layers ? layers.body.reason : m.dem && m.dem.reason;
        $("map-status").textContent = `map unavailable: ${reason}`;
      }
      if (sites.ok) {
        S.sites = sites.body.sites || [];
        S.sitesReason = "";
      } else {
        S.sites = [];
        S.sitesReason = sites.body.reason || `HTTP ${sites.status}`;
      }
      if (egress.ok) {
        S.egress = egress.body;
        S.egressReason = "";
      } else {
        S.egress = null;
        S.egressReason = egress.body.reason || `HTTP ${egress.status}`;
      }
      renderSites();
      renderMapInfo();
      draw();
    } catch (e) {
      hooks.errors.push(String(e));
      $("map-status").textContent = `map fetch failed: ${e}`;
    } finally {
      S.mapPending = false;
      if (S.mapDirty) {
        S.mapDirty = false;
        scheduleMap();
      }
    }
  }

  function renderMapInfo() {
    const g = S.grid && S.grid.geometry;
    const m = S.mapEvent;
    const parts = [];
    if (g) {
      parts.push(`${g.rows}×${g.cols} @ ${fmt(num(g.cellSizeM), 2)} m`);
      parts.push(`t ${fmt(num(S.grid.tNs) * 1e-9, 1)} s`);
    }
    if (m) parts.push(`${m.demFusions} fusions`);
    $("map-info").textContent = parts.length ? parts.join(" · ") : "—";
  }

  function renderSites() {
    const tbody = $("sites").tBodies[0];
    if (!S.sites.length) {
      setText("site-chosen", `no site: ${S.sitesReason}`, "unavail");
      tbody.replaceChildren();
      $("sites").hidden = true;
      hooks.sitesShown = 0;
      return;
    }
    const best = S.sites[0];
    const p = best.positionMapM || {};
    const egress = S.egress
      ? `egress ${fmt(num(S.egress.lengthM), 1)} m (reach ${fmt(num(S.egress.reachM), 1)} m, ${(S.egress.waypointsMapM || []).length} waypoints)`
      : `egress path unavailable: ${S.egressReason}`;
    setText(
      "site-chosen",
      `chosen #1 at E ${fmt(num(p.x), 1)} m, N ${fmt(num(p.y), 1)} m · yaw ${fmt(num(best.yawRad) * DEG, 0)}° from east · ` +
        `score ${fmt(num(best.score), 3)} · tilt ${fmt(num(best.slopeRad) * DEG, 2)}° · roughness ${fmt(num(best.roughnessM) * 100, 1)} cm · ${egress}`,
    );
    const rows = S.sites.map((s, i) => {
      const tr = document.createElement("tr");
      if (i === 0) tr.className = "chosen";
      const q = s.positionMapM || {};
      for (const v of [String(i + 1), fmt(num(q.x), 1), fmt(num(q.y), 1), fmt(num(s.score), 3),
        fmt(num(s.yawRad) * DEG, 0), fmt(num(s.slopeRad) * DEG, 2), fmt(num(s.egressLengthM), 1)]) {
        const c = document.createElement("td");
        c.textContent = v;
        tr.append(c);
      }
      return tr;
    });
    tbody.replaceChildren(...rows);
    $("sites").hidden = false;
    hooks.sitesShown = S.sites.length;
  }

  // ---- the map: raster ------------------------------------------------------------------------
  function percentile(values, lo, hi) {
    const sample = [];
    const step = Math.max(1, Math.floor(values.length / 20000));
    for (let i = 0; i < values.length; i += step) if (fin(values[i])) sample.push(values[i]);
    if (!sample.length) return [0, 1];
    sample.sort((a, b) => a - b);
    const at = (f) => sample[Math.min(sample.length - 1, Math.floor(f * (sample.length - 1)))];
    const a = at(lo);
    const b = at(hi);
    return b > a ? [a, b] : [a - 0.5, a + 0.5];
  }

  // Hillshade (sun from the north-west, 45° up, slopes by central differences in metres) over an
  // elevation tint, then the hazard overlay.
  function renderBase(grid) {
    const rows = num(grid.geometry.rows);
    const cols = num(grid.geometry.cols);
    const cell = num(grid.geometry.cellSizeM);
    const z = grid.elevation;
    const canvas = document.createElement("canvas");
    canvas.width = cols;
    canvas.height = rows;
    const ctx = canvas.getContext("2d");
    const img = ctx.createImageData(cols, rows);
    const px = img.data;
    const [zlo, zhi] = percentile(z, 0.02, 0.98);
    const az = (315 * Math.PI) / 180; // compass azimuth of the sun
    const alt = (45 * Math.PI) / 180;
    const L = [Math.sin(az) * Math.cos(alt), Math.cos(az) * Math.cos(alt), Math.sin(alt)];
    const exaggeration = 2.0;
    const at = (r, c) => (r < 0 || c < 0 || r >= rows || c >= cols ? NaN : z[r * cols + c]);
    for (let r = 0; r < rows; r++) {
      for (let c = 0; c < cols; c++) {
        const i = r * cols + c;
        const o = i * 4;
        const h = z[i];
        if (!fin(h)) {
          // Unknown cell: a dark hatch.
          const v = (r + c) % 6 < 3 ? 22 : 30;
          px[o] = v; px[o + 1] = v; px[o + 2] = v + 6; px[o + 3] = 255;
          continue;
        }
        const zl = fin(at(r, c - 1)) ? at(r, c - 1) : h;
        const zr = fin(at(r, c + 1)) ? at(r, c + 1) : h;
        const zn = fin(at(r - 1, c)) ? at(r - 1, c) : h; // row - 1 is to the north
        const zs = fin(at(r + 1, c)) ? at(r + 1, c) : h;
        const dzde = (exaggeration * (zr - zl)) / (2 * cell);
        const dzdn = (exaggeration * (zn - zs)) / (2 * cell);
        const norm = Math.hypot(dzde, dzdn, 1);
        const shade = Math.max(0, (-dzde * L[0] - dzdn * L[1] + L[2]) / norm);
        const t = Math.max(0, Math.min(1, (h - zlo) / (zhi - zlo)));
        // Elevation tint: cool grey-blue low, warm sand high.
        const base = [70 + 110 * t, 82 + 88 * t, 110 + 40 * t];
        const k = 0.25 + 0.95 * shade;
        let rgb = base.map((b) => Math.min(255, b * k));
        if (grid.hazard && grid.hazard[i] > 0.5) {
          rgb = [rgb[0] * 0.45 + 255 * 0.55, rgb[1] * 0.45 + 25 * 0.55, rgb[2] * 0.45 + 25 * 0.55];
        } else if (grid.safe && grid.safe[i] < 0.5) {
          rgb = [rgb[0] * 0.72 + 255 * 0.28, rgb[1] * 0.72 + 160 * 0.28, rgb[2] * 0.72];
        }
        px[o] = rgb[0]; px[o + 1] = rgb[1]; px[o + 2] = rgb[2]; px[o + 3] = 255;
      }
    }
    ctx.putImageData(img, 0, 0);
    return canvas;
  }

  // ---- the map: vectors -----------------------------------------------------------------------
  function niceLength(target) {
    const p = Math.pow(10, Math.floor(Math.log10(target)));
    for (const m of [5, 2, 1]) if (m * p <= target) return m * p;
    return p;
  }

  function arrow(ctx, x0, y0, x1, y1, head) {
    const a = Math.atan2(y1 - y0, x1 - x0);
    ctx.beginPath();
    ctx.moveTo(x0, y0);
    ctx.lineTo(x1, y1);
    ctx.stroke();
    ctx.beginPath();
    ctx.moveTo(x1, y1);
    ctx.lineTo(x1 - head * Math.cos(a - 0.45), y1 - head * Math.sin(a - 0.45));
    ctx.lineTo(x1 - head * Math.cos(a + 0.45), y1 - head * Math.sin(a + 0.45));
    ctx.closePath();
    ctx.fill();
  }

  function outlinedText(ctx, text, x, y, color) {
    ctx.lineWidth = 3;
    ctx.strokeStyle = "rgba(0,0,0,0.85)";
    ctx.strokeText(text, x, y);
    ctx.fillStyle = color;
    ctx.fillText(text, x, y);
  }

  function draw() {
    const canvas = $("map");
    const ctx = canvas.getContext("2d");
    const W = canvas.width;
    const H = canvas.height;
    ctx.fillStyle = "#05070a";
    ctx.fillRect(0, 0, W, H);
    const g = S.grid && S.grid.geometry;
    if (!g || !S.base) {
      ctx.fillStyle = "#8b949e";
      ctx.font = "16px sans-serif";
      ctx.textAlign = "center";
      ctx.fillText("waiting for the first DEM…", W / 2, H / 2);
      ctx.textAlign = "left";
      return;
    }
    const cell = num(g.cellSizeM);
    const e0 = num(g.originEastM);
    const n0 = num(g.originNorthM);
    const wm = num(g.cols) * cell;
    const hm = num(g.rows) * cell;
    const k = Math.min(W / wm, H / hm); // px per metre
    const ox = (W - wm * k) / 2;
    const oy = (H - hm * k) / 2;
    const toPx = (e, n) => [ox + (e - e0) * k, oy + (n0 - n) * k];

    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(S.base, ox, oy, wm * k, hm * k);
    ctx.save();
    ctx.beginPath();
    ctx.rect(ox, oy, wm * k, hm * k);
    ctx.clip();
    ctx.lineJoin = "round";
    ctx.lineCap = "round";

    // Egress path.
    const wp = (S.egress && S.egress.waypointsMapM) || [];
    if (wp.length >= 2) {
      const pts = wp.map((w) => toPx(num(w.x), num(w.y)));
      for (const [width, color] of [[6, "rgba(0,0,0,0.8)"], [3, "#00e5ff"]]) {
        ctx.lineWidth = width;
        ctx.strokeStyle = color;
        ctx.beginPath();
        pts.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
        ctx.stroke();
      }
      const [ex, ey] = pts[pts.length - 1];
      ctx.fillStyle = "#00e5ff";
      ctx.strokeStyle = "#000";
      ctx.lineWidth = 2;
      ctx.strokeRect(ex - 5, ey - 5, 10, 10);
      ctx.fillRect(ex - 5, ey - 5, 10, 10);
    }

    // Ranked sites, worst first so the chosen one is on top.
    ctx.font = "bold 12px sans-serif";
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    for (let i = S.sites.length - 1; i >= 1; i--) {
      const p = S.sites[i].positionMapM || {};
      const [x, y] = toPx(num(p.x), num(p.y));
      ctx.lineWidth = 2;
      ctx.fillStyle = "rgba(0,0,0,0.55)";
      ctx.strokeStyle = "#ffffff";
      ctx.beginPath();
      ctx.arc(x, y, 8, 0, 2 * Math.PI);
      ctx.fill();
      ctx.stroke();
      ctx.fillStyle = "#ffffff";
      ctx.fillText(String(i + 1), x, y + 0.5);
    }
    if (S.sites.length) {
      const best = S.sites[0];
      const p = best.positionMapM || {};
      const [x, y] = toPx(num(p.x), num(p.y));
      const yaw = num(best.yawRad);
      const lander = S.lander;
      const rFoot = lander ? num(lander.footprintRadiusM) * k : NaN;
      const ring = Math.max(fin(rFoot) ? rFoot : 0, 12);
      // A dashed halo that catches the eye whatever the map's scale.
      ctx.setLineDash([6, 5]);
      ctx.lineWidth = 2;
      ctx.strokeStyle = "#39ff88";
      ctx.beginPath();
      ctx.arc(x, y, ring + 14, 0, 2 * Math.PI);
      ctx.stroke();
      ctx.setLineDash([]);
      ctx.lineWidth = 5;
      ctx.strokeStyle = "rgba(0,0,0,0.8)";
      ctx.beginPath();
      ctx.arc(x, y, ring, 0, 2 * Math.PI);
      ctx.stroke();
      ctx.lineWidth = 2.5;
      ctx.strokeStyle = "#39ff88";
      ctx.beginPath();
      ctx.arc(x, y, ring, 0, 2 * Math.PI);
      ctx.stroke();
      if (lander && fin(rFoot)) {
        // Leg pads at the recommended yaw (legs at yaw + k * 360° / n).
        const n = num(lander.legCount);
        for (let j = 0; j < n; j++) {
          const a = yaw + (2 * Math.PI * j) / n;
          const lx = x + rFoot * Math.cos(a);
          const ly = y - rFoot * Math.sin(a);
          ctx.fillStyle = "#39ff88";
          ctx.strokeStyle = "#000";
          ctx.lineWidth = 1.5;
          ctx.beginPath();
          ctx.arc(lx, ly, Math.max(2.5, num(lander.padRadiusM) * k), 0, 2 * Math.PI);
          ctx.fill();
          ctx.stroke();
        }
      }
      // Yaw tick: the body +x axis at touchdown (map east = 0, counterclockwise).
      const len = ring + 16;
      ctx.lineWidth = 5;
      ctx.strokeStyle = "rgba(0,0,0,0.8)";
      ctx.fillStyle = "rgba(0,0,0,0.8)";
      arrow(ctx, x, y, x + len * Math.cos(yaw), y - len * Math.sin(yaw), 11);
      ctx.lineWidth = 2.5;
      ctx.strokeStyle = "#39ff88";
      ctx.fillStyle = "#39ff88";
      arrow(ctx, x, y, x + len * Math.cos(yaw), y - len * Math.sin(yaw), 9);
      ctx.font = "bold 13px sans-serif";
      ctx.textAlign = "left";
      outlinedText(ctx, `#1 chosen · yaw ${(yaw * DEG).toFixed(0)}°`, x + ring + 16, y + ring + 16, "#39ff88");
    }

    // Ground track and the lander.
    if (S.track.length >= 2) {
      ctx.lineWidth = 2.5;
      ctx.strokeStyle = "#ff4fd8";
      ctx.beginPath();
      S.track.forEach((t, i) => {
        const [x, y] = toPx(t.x, t.y);
        if (i) ctx.lineTo(x, y);
        else ctx.moveTo(x, y);
      });
      ctx.stroke();
    }
    ctx.restore();

    const here = S.track[S.track.length - 1];
    if (here) {
      let [x, y] = toPx(here.x, here.y);
      const inside = x >= ox && x <= ox + wm * k && y >= oy && y <= oy + hm * k;
      ctx.font = "bold 12px sans-serif";
      ctx.textAlign = "left";
      ctx.textBaseline = "middle";
      if (inside) {
        const v = S.state && vec(S.state.velocityMapMS);
        if (v && fin(v.x) && Math.hypot(v.x, v.y) > 0.05) {
          // Where the lander will be in 5 s at its horizontal velocity.
          ctx.lineWidth = 2;
          ctx.strokeStyle = "#ffffff";
          ctx.fillStyle = "#ffffff";
          arrow(ctx, x, y, x + v.x * 5 * k, y - v.y * 5 * k, 7);
        }
        ctx.lineWidth = 2;
        ctx.strokeStyle = "#000";
        ctx.fillStyle = "#ff4fd8";
        ctx.beginPath();
        ctx.moveTo(x, y - 9);
        ctx.lineTo(x + 8, y + 7);
        ctx.lineTo(x - 8, y + 7);
        ctx.closePath();
        ctx.fill();
        ctx.stroke();
        const alt = S.state ? scalar(S.state.altitudeAglM) : NaN;
        outlinedText(ctx, `lander ${fin(alt) ? alt.toFixed(0) + " m AGL" : ""}`, x + 11, y - 8, "#ff4fd8");
      } else {
        // Off the map: an arrow at the edge toward it, with the distance.
        const cx = ox + (wm * k) / 2;
        const cy = oy + (hm * k) / 2;
        const a = Math.atan2(y - cy, x - cx);
        const rx = (wm * k) / 2 - 18;
        const ry = (hm * k) / 2 - 18;
        const s = Math.min(rx / Math.abs(Math.cos(a) || 1e-9), ry / Math.abs(Math.sin(a) || 1e-9));
        const ex = cx + s * Math.cos(a);
        const ey = cy + s * Math.sin(a);
        ctx.lineWidth = 3;
        ctx.strokeStyle = "#ff4fd8";
        ctx.fillStyle = "#ff4fd8";
        arrow(ctx, ex - 14 * Math.cos(a), ey - 14 * Math.sin(a), ex, ey, 10);
        const d = Math.hypot(x - cx, y - cy) / k;
        ctx.textAlign = ex > cx ? "right" : "left";
        outlinedText(ctx, `lander ${d.toFixed(0)} m off map`, ex - 18 * Math.cos(a), ey - 18 * Math.sin(a) + (ey > cy ? -12 : 12), "#ff4fd8");
      }
    }

    // North / east indicator (the map is north-up).
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    ctx.font = "bold 13px sans-serif";
    const nx = W - 40;
    const ny = 52;
    ctx.fillStyle = "rgba(0,0,0,0.55)";
    ctx.fillRect(nx - 30, ny - 44, 66, 66);
    ctx.lineWidth = 2;
    ctx.strokeStyle = "#fff";
    ctx.fillStyle = "#fff";
    arrow(ctx, nx, ny, nx, ny - 28, 8);
    arrow(ctx, nx, ny, nx + 24, ny, 8);
    ctx.fillText("N", nx - 11, ny - 32);
    ctx.fillText("E", nx + 24, ny + 13);

    // Scale bar.
    const barM = niceLength((wm * k) / 5 / k);
    const bx = ox + 16;
    const by = oy + hm * k - 22;
    ctx.fillStyle = "rgba(0,0,0,0.55)";
    ctx.fillRect(bx - 8, by - 22, barM * k + 16, 34);
    ctx.fillStyle = "#fff";
    ctx.fillRect(bx, by, barM * k, 5);
    ctx.fillRect(bx, by - 4, 2, 9);
    ctx.fillRect(bx + barM * k - 2, by - 4, 2, 9);
    ctx.font = "12px sans-serif";
    ctx.fillText(`${barM} m`, bx + (barM * k) / 2, by - 11);
    ctx.textAlign = "left";
    ctx.textBaseline = "alphabetic";
  }

  // ---- start ----------------------------------------------------------------------------------
  function connect() {
    const conn = $("conn");
    const es = new EventSource("/api/v1/events");
    es.onopen = () => {
      conn.textContent = "live";
      conn.className = "badge ok";
    };
    es.onerror = () => {
      conn.textContent = "reconnecting";
      conn.className = "badge degraded";
    };
    const on = (name, f) =>
      es.addEventListener(name, (e) => {
        try {
          f(JSON.parse(e.data));
        } catch (err) {
          hooks.errors.push(`${name}: ${err}`);
        }
      });
    on("state", onState);
    on("stats", onStats);
    on("timings", onTimings);
    on("map", onMapEvent);
    es.addEventListener("error", (e) => {
      if (e.data) hooks.errors.push(`server: ${e.data}`);
    });
  }

  getJson("/dashboard/lander.json").then((r) => {
    if (r.ok) S.lander = r.body;
  }, () => {});
  draw();
  connect();
})();
