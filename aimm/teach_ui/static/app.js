// AIMM point-and-click path teaching page. Every click asks the server what the fused scan has
// under that pixel; the server recomputes all points again on save (it never trusts this page).
"use strict";

const state = { session: null, points: [], image: null, overlay: null, statusData: null };
const $ = (id) => document.getElementById(id);
const canvas = $("view");
const ctx = canvas.getContext("2d");

function loadImage(src) {
  return new Promise((resolve, reject) => {
    const img = new Image();
    img.onload = () => resolve(img);
    img.onerror = () => reject(new Error("could not load " + src));
    img.src = src;
  });
}

async function init() {
  const r = await fetch("/api/session");
  const s = await r.json();
  state.session = s;
  document.title = s.title;
  $("title").textContent = s.title;
  $("meta").textContent = `skill ${s.skill} · ${s.width}×${s.height} · laser data on ${(100 * s.coverage).toFixed(0)} % of the image`;
  $("frame").textContent = s.frame;
  $("name").value = s.name || "";
  if (s.name_from_caller) {
    $("name").readOnly = true;
    if (!s.name) $("name").placeholder = "named by the teach command (--as NAME)";
  }
  $("approach").value = Math.round(1000 * s.defaults.approach_offset);
  $("standoff").value = 1000 * s.defaults.standoff;
  $("speed").value = Math.round(1000 * s.defaults.speed);
  $("mode").value = s.defaults.mode;
  canvas.width = s.width;
  canvas.height = s.height;
  $("left").style.flex = `0 1 ${s.width + 2}px`;
  const legend = $("legend");
  for (const st of s.statuses) {
    if (st.code === 0) continue;
    const span = document.createElement("span");
    const [r2, g, b, a] = st.rgba;
    span.innerHTML = `<i style="background: rgba(${r2},${g},${b},${a / 255})"></i>`;
    span.appendChild(document.createTextNode(st.reason));
    legend.appendChild(span);
  }
  [state.image, state.overlay] = await Promise.all([loadImage("/api/image.png"), loadImage("/api/overlay.png")]);
  const codes = await loadImage("/api/status.png");
  const off = document.createElement("canvas");
  off.width = s.width;
  off.height = s.height;
  const octx = off.getContext("2d");
  octx.drawImage(codes, 0, 0);
  state.statusData = octx.getImageData(0, 0, s.width, s.height).data;
  draw();
  document.body.dataset.ready = "1";
}

function statusAt(u, v) {
  const s = state.session;
  if (!state.statusData || u < 0 || v < 0 || u >= s.width || v >= s.height) return null;
  const code = state.statusData[4 * (v * s.width + u)];
  return s.statuses.find((x) => x.code === code) || null;
}

function toPixel(ev) {
  const rect = canvas.getBoundingClientRect();
  const u = Math.round((ev.clientX - rect.left) * (canvas.width / rect.width) - 0.5);
  const v = Math.round((ev.clientY - rect.top) * (canvas.height / rect.height) - 0.5);
  return [u, v];
}

function draw() {
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (state.image) ctx.drawImage(state.image, 0, 0);
  if (state.overlay && $("overlay").checked) ctx.drawImage(state.overlay, 0, 0);
  const scale = Number($("approach").value) / 50;
  ctx.lineWidth = 2;
  ctx.strokeStyle = "#00e0ff";
  ctx.beginPath();
  state.points.forEach((p, i) => {
    if (i === 0) ctx.moveTo(p.u, p.v); else ctx.lineTo(p.u, p.v);
  });
  ctx.stroke();
  state.points.forEach((p, i) => {
    if (p.approach_px) {  // approach direction along the normal, scaled to the chosen offset
      ctx.strokeStyle = "#ff3030";
      ctx.beginPath();
      ctx.moveTo(p.u, p.v);
      ctx.lineTo(p.u + scale * p.approach_px[0], p.v + scale * p.approach_px[1]);
      ctx.stroke();
    }
    ctx.fillStyle = "#00e0ff";
    ctx.beginPath();
    ctx.arc(p.u, p.v, 6, 0, 2 * Math.PI);
    ctx.fill();
    ctx.fillStyle = "#000";
    ctx.font = "bold 10px sans-serif";
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    ctx.fillText(String(i + 1), p.u, p.v);
  });
}

function mm(x) { return (1000 * x).toFixed(1); }

function renderTable() {
  const tb = document.querySelector("#points tbody");
  tb.innerHTML = "";
  state.points.forEach((p, i) => {
    const tr = document.createElement("tr");
    const n = p.normal.map((x) => x.toFixed(2)).join(", ");
    tr.innerHTML = `<td>${i + 1}</td><td>${p.u}, ${p.v}</td><td>${mm(p.position[0])}</td>` +
      `<td>${mm(p.position[1])}</td><td>${mm(p.position[2])}</td><td>${n}</td>` +
      `<td><button type="button" title="remove point ${i + 1}">×</button></td>`;
    tr.querySelector("button").addEventListener("click", () => { state.points.splice(i, 1); update(); });
    tb.appendChild(tr);
  });
}

function update() { renderTable(); draw(); }

function warn(text, suggestion) {
  const w = $("warning");
  w.hidden = false;
  w.textContent = text;
  if (suggestion) {
    const b = document.createElement("button");
    b.type = "button";
    b.id = "use-nearest";
    b.textContent = `use the nearest point with data (${suggestion.u}, ${suggestion.v}), ${suggestion.distance_px.toFixed(0)} px away`;
    b.addEventListener("click", () => { w.hidden = true; addPoint(suggestion.u, suggestion.v); });
    w.appendChild(b);
  }
}

async function addPoint(u, v) {
  const r = await fetch(`/api/pick?u=${u}&v=${v}`);
  const res = await r.json();
  if (!r.ok) { warn(res.error || "pick failed"); return; }
  if (!res.ok) {
    warn(`No laser data at pixel (${res.u}, ${res.v}): ${res.reason}. The point was not added.`, res.suggestion);
    return;
  }
  $("warning").hidden = true;
  state.points.push(res);
  update();
}

canvas.addEventListener("click", (ev) => {
  const [u, v] = toPixel(ev);
  addPoint(u, v);
});

canvas.addEventListener("mousemove", (ev) => {
  const [u, v] = toPixel(ev);
  const st = statusAt(u, v);
  if (!st) return;
  $("hover").textContent = `(${u}, ${v}): ` + (st.code === 0 ? "laser data — click to add a point" : "no laser data — " + st.reason);
  $("hover").className = st.code === 0 ? "" : "nodata";
});

$("overlay").addEventListener("change", draw);
$("approach").addEventListener("input", draw);
$("undo").addEventListener("click", () => { state.points.pop(); update(); });
$("clear").addEventListener("click", () => { state.points = []; update(); });
document.addEventListener("keydown", (ev) => {
  if ((ev.ctrlKey || ev.metaKey) && ev.key === "z") { state.points.pop(); update(); }
});

$("save").addEventListener("click", async () => {
  const msg = $("message");
  const body = {
    name: $("name").value.trim(),
    overwrite: $("overwrite").checked,
    mode: $("mode").value,
    approach_offset: Number($("approach").value) / 1000,
    standoff: Number($("standoff").value) / 1000,
    speed: Number($("speed").value) / 1000,
    points: state.points.map((p) => ({ u: p.u, v: p.v })),
  };
  msg.className = "";
  msg.textContent = "saving…";
  const r = await fetch("/api/save", {
    method: "POST",
    headers: { "Content-Type": "application/json", "X-AIMM-Token": state.session.token },
    body: JSON.stringify(body),
  });
  const res = await r.json();
  if (r.ok) {
    msg.className = "ok";
    msg.textContent = (res.name ? `Saved '${res.name}'` : "Saved") + ` (${res.points} points)` +
      (res.path ? ` to ${res.path}` : "") + ".";
    document.body.dataset.saved = res.name;
  } else {
    msg.className = "error";
    msg.textContent = "Not saved: " + res.error;
  }
});

init().catch((e) => { $("message").className = "error"; $("message").textContent = String(e); });
