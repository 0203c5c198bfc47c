// The control page: reads GET /state twice a second, posts changes, polls the preview at 10 fps.
"use strict";
const token = new URLSearchParams(location.search).get("token");
const headers = token ? {"X-Espace-Token": token} : {};
const $ = (id) => document.getElementById(id);
let styles = [];
let dragging = false;

function withToken(path) {
  const q = new URLSearchParams({t: Date.now()});
  if (token) q.set("token", token);
  return path + "?" + q;
}

async function post(change) {
  try {
    const r = await fetch("state", {
      method: "POST", body: JSON.stringify(change),
      headers: Object.assign({"Content-Type": "application/json"}, headers),
    });
    if (!r.ok) throw new Error((await r.text()).trim());
    $("error").textContent = "";
    show(await r.json());
  } catch (e) { $("error").textContent = e.message; }
}

function weights(mix) {
  // "angry" or "happy:0.7,neutral:0.3" → {name: weight}
  const w = {};
  for (const part of mix.split(",")) {
    const [name, v] = part.split(":");
    w[name] = v === undefined ? 1 : parseFloat(v);
  }
  return w;
}

function build(state) {
  styles = state.styles;
  const box = $("styles");
  box.textContent = "";
  styles.forEach((name, i) => {
    const b = document.createElement("button");
    b.dataset.style = name;
    b.textContent = name;
    if (i < 9) { const k = document.createElement("small"); k.textContent = i + 1; b.append(k); }
    b.onclick = () => post({style: name});
    box.append(b);
  });
  const sel = $("source");
  sel.textContent = "";
  for (const name of ["auto", ...styles]) {
    const o = document.createElement("option");
    o.value = o.textContent = name;
    sel.append(o);
  }
  sel.onchange = () => post({from: sel.value});
}

function show(state) {
  if (styles.join() !== state.styles.join()) build(state);
  const w = weights(state.style);
  for (const b of $("styles").children) b.classList.toggle("on", (w[b.dataset.style] || 0) > 0);
  $("mix").textContent = state.style;
  if (!dragging) $("strength").value = state.strength;
  $("strength-value").textContent = Number(state.strength).toFixed(2);
  $("bypass").checked = state.bypass;
  if (state.from === "auto" || styles.includes(state.from)) $("source").value = state.from;
  $("source-style").textContent = state.source_style || "…";
  const s = state.stats || {};
  $("fps").textContent = s.fps ?? "–";
  $("latency").textContent = s.latency_ms == null ? "–" : s.latency_ms + " ms";
  $("dropped").textContent = s.dropped ?? "–";
  $("restarts").textContent = s.restarts ?? "–";
}

async function refresh() {
  try {
    const r = await fetch(withToken("state"), {headers});
    if (r.ok) show(await r.json());
  } catch (e) { /* the run ended or the network blinked: try again */ }
  setTimeout(refresh, 500);
}

const slider = $("strength");
slider.oninput = () => { dragging = true; $("strength-value").textContent =
  Number(slider.value).toFixed(2); };
slider.onchange = () => { dragging = false; post({strength: parseFloat(slider.value)}); };
$("bypass").onchange = (e) => post({bypass: e.target.checked});

// The preview: the next image is asked for once the last one arrived, at most 10 a second.
const img = $("preview");
function nextPreview() { setTimeout(() => { img.src = withToken("preview.jpg"); }, 100); }
img.onload = nextPreview;
img.onerror = () => setTimeout(nextPreview, 400);
img.src = withToken("preview.jpg");
refresh();
