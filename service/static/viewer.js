// The REACT viewer: pick a map and a session, see what moved, click an object for its story, label pairs.
//
// Plain ES modules served by the service (no build step). Everything shown comes from the HTTP API, so the
// page shows exactly what a planner or auditor would get.

import { api, ApiError, forgetImages, imageUrl, optional, setToken, token } from "./api.js";
import { subscribe } from "./live.js";
import { MapView, svgEl } from "./mapview.js";

// A matched object counts as moved when its straight-line shift is above the threshold the person sets (the
// "moved >" box over the map). Re-observation jitter of a still object is a few tenths of a metre at most,
// and the matcher's travel distance can be a places-graph path far longer than the shift: it is shown second.
const DEFAULT_MOVE_THRESHOLD_M = 0.3;
const PALETTE = ["#4263eb", "#f08c00", "#2b8a3e", "#c2255c", "#1098ad", "#7048e8", "#a9712f", "#5c940d",
  "#d6336c", "#0b7285", "#e67700", "#364fc7"];
const TRAINING_ACTIVE = new Set(["training", "embedding", "switching"]);

const $ = (selector) => document.querySelector(selector);

/** A DOM element: h("td", {class: "x"}, "text", childNode, ...). */
function h(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === undefined || value === null || value === false) continue;
    if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else if (key === "dataset") Object.assign(node.dataset, value);
    else node.setAttribute(key, value === true ? "" : String(value));
  }
  for (const child of children.flat()) {
    if (child === null || child === undefined || child === false) continue;
    node.append(child instanceof Node ? child : String(child));
  }
  return node;
}

/** Replace an element's children, skipping the null / false placeholders of optional parts. */
function fill(node, ...children) {
  node.replaceChildren(...children.flat().filter((c) => c !== null && c !== undefined && c !== false));
  return node;
}

const short = (id) => (id ? String(id).slice(0, 8) : "—");
const metres = (value) => `${Number(value).toFixed(2)} m`;
const when = (iso) => (iso ? new Date(iso).toLocaleString() : "—");

const state = {
  maps: [],
  map: null, // MapRead
  sessions: [], // applied sessions by sequence
  sessionById: new Map(),
  choice: "now", // the session the map is "as of" (an id), or "now"
  compare: { on: false, from: null, to: null }, // two sessions picked on the timeline
  changeSets: new Map(), // session id -> its applied change set (never changes once applied)
  threshold: DEFAULT_MOVE_THRESHOLD_M,
  live: null, // the running subscription
  provisional: null, // the latest provisional change set heard while a robot streams
  view: "2d",
  clusters: new Map(), // id -> {cluster, color, index}
  objects: new Map(), // id -> drawn object
  changes: null,
  selected: null,
  labels: { queue: [], skipped: new Set(), answered: 0, busy: false, current: null, maxDistance: null },
  trainingTimer: null,
  loadToken: 0,
};

let mapView;
let scene3d = null; // the 3D view, once its module (and three.js) loaded

// ---------------------------------------------------------------- status and auth

function setStatus(text, kind = "info") {
  const el = $("#status");
  el.textContent = text;
  el.dataset.kind = kind;
}

function reportError(error) {
  if (error instanceof ApiError && error.status === 401) {
    // Whatever was on screen came with another key (or none): it must not stay there as if this one saw it.
    clearMap();
    setStatus(token()
      ? `This API key was refused (${error.message}). Paste another token above and press Enter.`
      : "This service needs an API key: paste a token above and press Enter.", "auth");
    $("#token-input").focus();
  } else if (error instanceof ApiError && error.status === 403) {
    setStatus(`Not allowed with this key: ${error.message}`, "error");
  } else if (!state.map && !(error instanceof ApiError)) {
    console.warn("after the map was cleared:", error); // a late answer to a request made before; not news
  } else {
    setStatus(error.message || String(error), "error");
    console.error(error);
  }
}

/** Empty every view of map data: map, timeline, legend, panels, 3D (after a refused key, or no map). */
function clearMap() {
  stopLive();
  state.loadToken += 1; // an answer still on its way is for what was on screen: drop it
  state.map = null;
  state.sessions = [];
  state.sessionById = new Map();
  state.changeSets = new Map();
  state.objects = new Map();
  state.changes = null;
  state.selected = null;
  state.scene = null;
  $("#map-select").replaceChildren();
  mapView.render({ objects: [], rooms: [], places: { nodes: [], edges: [] }, trajectory: [] });
  for (const id of ["#map-summary", "#cluster-legend", "#timeline-track", "#pair", "#label-groups", "#training", "#evaluation"]) {
    $(id).replaceChildren();
  }
  $("#panel-changes").replaceChildren(h("p", { class: "muted" }, "No map loaded."));
  $("#panel-object").replaceChildren(h("p", { class: "muted" }, "Click an object on the map."));
  if (scene3d) scene3d.clear();
}

function initToken() {
  const input = $("#token-input");
  const render = () => {
    $("#token-state").textContent = token() ? "key set (this tab only)" : "no key";
    $("#token-clear").hidden = !token();
  };
  $("#token-form").addEventListener("submit", (event) => {
    event.preventDefault();
    setToken(input.value);
    input.value = "";
    forgetImages();
    stopLive(); // the feed follows with the new key
    render();
    loadMaps();
  });
  $("#token-clear").addEventListener("click", () => {
    setToken("");
    forgetImages();
    stopLive();
    render();
    loadMaps();
  });
  render();
}

// ---------------------------------------------------------------- maps and sessions

function readHash() {
  const params = new URLSearchParams(location.hash.slice(1));
  return { map: params.get("map"), session: params.get("session"), from: params.get("from") };
}

function writeHash() {
  const params = new URLSearchParams();
  if (state.map) params.set("map", state.map.name);
  if (state.compare.on && state.compare.from && state.compare.to) {
    params.set("from", state.compare.from);
    params.set("session", state.compare.to);
  } else if (state.choice !== "now") params.set("session", state.choice);
  history.replaceState(null, "", `#${params}`);
}

const mapPath = (suffix = "") => `maps/${encodeURIComponent(state.map.name)}${suffix}`;

async function loadMaps() {
  try {
    setStatus("loading maps…");
    const maps = await api("maps");
    state.maps = maps.data;
    const select = $("#map-select");
    select.replaceChildren(...state.maps.map((m) => h("option", { value: m.name }, m.name)));
    if (!state.maps.length) {
      clearMap();
      setStatus("No maps yet: upload a session (POST /maps/{map}/sessions) to create one.");
      return;
    }
    const wanted = readHash().map;
    select.value = state.maps.some((m) => m.name === wanted) ? wanted : state.maps[0].name;
    const hash = readHash();
    await loadMap(select.value, hash.session, hash.from);
  } catch (error) {
    reportError(error);
  }
}

async function loadMap(name, sessionChoice = null, compareFrom = null) {
  forgetImages();
  const changed = !state.map || state.map.name !== name;
  await loadSessions(name);
  state.choice = sessionChoice && state.sessionById.has(sessionChoice) ? sessionChoice : "now";
  if (compareFrom && state.sessionById.has(compareFrom) && state.choice !== "now") {
    state.compare = { on: true, from: compareFrom, to: state.choice };
  } else if (changed) state.compare = { on: false, from: null, to: null };
  state.labels.skipped.clear();
  state.selected = null;
  await loadScene({ fit: true });
  if (changed || !state.live) startLive(name);
  refreshLabelling();
  refreshModel();
}

/** The map, its applied sessions with their change sets (the timeline), and its clusters. */
async function loadSessions(name) {
  const base = `maps/${encodeURIComponent(name)}`;
  const [map, sessions, clusters] = await Promise.all([api(base), api(`${base}/sessions`), api(`${base}/clusters`)]);
  if (!state.map || state.map.name !== name) state.changeSets = new Map();
  state.map = map;
  state.sessionById = new Map(sessions.data.map((s) => [s.id, s]));
  state.sessions = sessions.data.filter((s) => s.sequence !== null).sort((a, b) => a.sequence - b.sequence);
  // An applied change set never changes: fetch only those not seen yet.
  const missing = state.sessions.filter((s) => !state.changeSets.has(s.id));
  const fetched = await Promise.all(missing.map((s) => api(`${base}/sessions/${s.id}/changes`)));
  missing.forEach((s, i) => state.changeSets.set(s.id, fetched[i]));
  state.clusters = new Map();
  const perClass = new Map();
  clusters.data.forEach((cluster, index) => {
    const rank = (perClass.get(cluster.semantic_label) || 0) + 1;
    perClass.set(cluster.semantic_label, rank);
    state.clusters.set(cluster.id, { cluster, index, color: clusterColor(index), name: `${cluster.semantic_label} #${rank}` });
  });
}

function clusterColor(index) {
  if (index < PALETTE.length) return PALETTE[index];
  return `hsl(${(index * 137.508) % 360} 62% 48%)`; // golden angle: neighbours in the list stay apart
}

/** The session the view is "as of": the chosen one, or the latest applied for "now". */
function focusSession() {
  if (state.choice !== "now") return state.sessionById.get(state.choice) || null;
  return state.sessions[state.sessions.length - 1] || null;
}

const comparing = () => state.compare.on && state.compare.from && state.compare.to;

// ---------------------------------------------------------------- live updates

function startLive(name) {
  stopLive();
  let readies = 0;
  const stop = subscribe(name, {
    onState: (kind, detail) => {
      const el = $("#live");
      el.dataset.state = kind;
      el.title = detail || { live: "live: the map updates by itself", connecting: "connecting to the live feed…" }[kind] || kind;
    },
    onEvent: ({ event, data }) => {
      if (!state.map || state.map.name !== name) return;
      if (event === "ready") {
        // A stream after the first: something may have been applied in between.
        readies += 1;
        if (readies > 1) refreshFromFeed();
      } else if (event === "changes" && !data.final) {
        state.provisional = data;
        renderSummary(state.scene || { objects: [] }, state.focus);
        renderTimeline();
      } else if (event === "changes" || event === "events" || event === "applied" || event === "resync") {
        if (event !== "resync" && state.provisional && (data.session === state.provisional.session || data.session_id === state.provisional.session_id)) {
          state.provisional = null;
        }
        refreshFromFeed();
      }
    },
  });
  state.live = { name, stop };
}

function stopLive() {
  if (state.live) state.live.stop();
  state.live = null;
  state.provisional = null;
  $("#live").dataset.state = "off";
}

let refreshing = null;
/** Reload sessions and the scene after the feed said something was applied (coalesced, keeps the view). */
function refreshFromFeed() {
  if (refreshing) { refreshing.again = true; return; }
  refreshing = { again: false };
  (async () => {
    try {
      do {
        refreshing.again = false;
        const known = state.sessions.length;
        await loadSessions(state.map.name);
        // A view of "now" follows the map; a session picked on the timeline stays as it was.
        await loadScene({ fit: known === 0 });
        $("#live").dataset.updates = String(Number($("#live").dataset.updates || 0) + 1);
      } while (refreshing.again);
    } catch (error) {
      reportError(error);
    } finally {
      refreshing = null;
    }
  })();
}

// ---------------------------------------------------------------- timeline

/** One entry per applied session, oldest first, each with its change set's counts, then "now". */
function renderTimeline() {
  const track = $("#timeline-track");
  const { on, from, to } = state.compare;
  const current = state.choice === "now" ? (state.sessions[state.sessions.length - 1] || {}).id : state.choice;
  const items = state.sessions.map((s) => {
    const c = state.changeSets.get(s.id);
    const counts = c ? { matched: c.matched.length, new: c.new.length, absent: c.absent.length } : { matched: 0, new: 0, absent: 0 };
    const picked = on ? (s.id === from ? "from" : s.id === to ? "to" : null) : (s.id === current && state.choice !== "now" ? "to" : null);
    return h("li", {
      class: `tick${picked ? ` picked-${picked}` : ""}${on && from && to && inRange(s) ? " in-range" : ""}`,
      dataset: { sessionId: s.id, sequence: s.sequence, matched: counts.matched, new: counts.new, absent: counts.absent },
    }, h("button", { type: "button", title: `${s.robot} · ${s.external_id} · applied ${when(s.applied_at)}`, onclick: () => pickSession(s.id) },
      h("span", { class: "tick-name" }, `#${s.sequence}`, h("span", { class: "muted" }, ` ${s.robot}`)),
      h("span", { class: "tick-counts" },
        h("span", { class: "n-matched", title: "matched" }, `${counts.matched}`),
        h("span", { class: "n-new", title: "new" }, `+${counts.new}`),
        h("span", { class: "n-absent", title: "absent" }, `−${counts.absent}`))));
  });
  const live = state.provisional;
  if (live) {
    items.push(h("li", { class: "tick live", dataset: { provisional: live.session_id } },
      h("button", { type: "button", disabled: true, title: "streaming now: a provisional change set" },
        h("span", { class: "tick-name" }, "live", h("span", { class: "muted" }, ` ${live.robot}`)),
        h("span", { class: "tick-counts" },
          h("span", { class: "n-matched" }, `${live.matched}`), h("span", { class: "n-new" }, `+${live.new}`),
          h("span", { class: "n-absent" }, `−${live.absent}`)))));
  }
  items.push(h("li", { class: `tick now${!on && state.choice === "now" ? " picked-to" : ""}`, dataset: { sessionId: "now" } },
    h("button", { type: "button", onclick: () => pickSession("now"), title: "the map as it is now" },
      h("span", { class: "tick-name" }, "now"), h("span", { class: "tick-counts muted" }, `${state.sessions.length} sessions`))));
  track.replaceChildren(...items);
  $("#compare-toggle").setAttribute("aria-pressed", String(on));
  $("#compare-toggle").textContent = on ? (from && to ? "stop comparing" : from ? "pick the second…" : "pick the first…") : "compare two";
  track.lastElementChild.scrollIntoView({ block: "nearest", inline: "end" });
}

function inRange(s) {
  const a = state.sessionById.get(state.compare.from), b = state.sessionById.get(state.compare.to);
  return a && b && s.sequence > a.sequence && s.sequence <= b.sequence;
}

function pickSession(id) {
  const c = state.compare;
  if (c.on && id !== "now") {
    if (!c.from || c.to) state.compare = { on: true, from: id, to: null };
    else if (id !== c.from) {
      // Oldest first, whichever was clicked first.
      const [a, b] = [c.from, id].sort((x, y) => state.sessionById.get(x).sequence - state.sessionById.get(y).sequence);
      state.compare = { on: true, from: a, to: b };
      state.choice = b;
    }
    renderTimeline();
    if (comparing()) loadScene();
    return;
  }
  state.compare = { on: false, from: null, to: null };
  state.choice = id;
  loadScene();
}

function toggleCompare() {
  state.compare = state.compare.on ? { on: false, from: null, to: null } : { on: true, from: null, to: null };
  renderTimeline();
  if (!state.compare.on) loadScene();
}

// ---------------------------------------------------------------- the scene

async function loadScene({ fit = false } = {}) {
  const ticket = ++state.loadToken; // a slow answer for an earlier choice must not overwrite a newer one
  setStatus("loading…");
  const compare = comparing();
  const focus = compare ? state.sessionById.get(state.compare.to) : focusSession();
  const previous = compare
    ? state.sessionById.get(state.compare.from)
    : focus ? state.sessions.find((s) => s.sequence === focus.sequence - 1) : null;
  const asOf = state.choice === "now" && !compare ? "" : `&as_of_session=${focus.id}`;
  try {
    const [objects, before, graph, trajectory] = await Promise.all([
      api(mapPath(`/objects?limit=100000${asOf}`)),
      // Where every object stood after the earlier session: the start of each move arrow (the position
      // history as of that session, in one request instead of one history per object).
      previous ? api(mapPath(`/objects?limit=100000&as_of_session=${previous.id}`)) : { data: [] },
      focus ? optional(mapPath(`/sessions/${focus.id}/graph?format=node_link`)) : null,
      focus ? optional(mapPath(`/sessions/${focus.id}/trajectory`)) : null,
    ]);
    if (ticket !== state.loadToken) return;
    state.changes = !compare && focus ? state.changeSets.get(focus.id) || null : null;
    state.raw = { objects: objects.data, before: before.data, graph, trajectory: trajectory ? trajectory.data : [] };
    state.focus = focus;
    state.previous = previous;
    drawScene();
    if (fit) fitMap(); // after the overlays are filled: their sizes decide the free area
    writeHash();
    setStatus(`${state.scene.objects.length} objects`, "ok");
    if (state.selected && state.objects.has(state.selected)) selectObject(state.selected, { switchTab: false });
  } catch (error) {
    if (ticket === state.loadToken) reportError(error);
  }
}

/** Build and draw the scene from what loadScene fetched (again when the moved threshold changes). */
function drawScene() {
  const { objects, before, graph, trajectory } = state.raw;
  const scene = comparing() ? compareScene(objects, before) : buildScene(objects, before, state.changes);
  Object.assign(scene, graphLayers(graph));
  scene.trajectory = $("#show-trajectory").checked
    ? trajectory.map((p) => ({ x: p.position[0], y: p.position[1], z: p.position[2] })) : [];
  state.scene = scene;
  state.objects = new Map(scene.objects.map((o) => [o.id, o]));
  mapView.render(scene);
  if (scene3d && state.view === "3d") scene3d.render(scene);
  renderSummary(scene, state.focus);
  if (comparing()) renderComparison(scene);
  else renderChanges(state.focus, state.previous);
  renderClusterLegend(scene);
  renderTimeline();
}

function shiftOf(o, prev) {
  return prev ? Math.hypot(o.position[0] - prev.position[0], o.position[1] - prev.position[1], o.position[2] - prev.position[2]) : 0;
}

function drawn(o, prev, change, travel = 0) {
  const cluster = state.clusters.get(o.cluster_id);
  return {
    id: o.id,
    label: o.semantic_label,
    cluster: o.cluster_id,
    color: cluster ? cluster.color : "#868e96",
    stroke: "#1f2933",
    state: o.state,
    change,
    travel,
    x: o.position[0],
    y: o.position[1],
    z: o.position[2],
    prev: prev ? { x: prev.position[0], y: prev.position[1], z: prev.position[2] } : null,
    // Straight-line displacement; travel_distance is the matcher's cost (a places-graph path when given).
    shift: shiftOf(o, prev),
  };
}

/** One session against the map before it: its change set, "moved" by shift above the threshold. */
function buildScene(objects, before, changes) {
  const previous = new Map(before.map((o) => [o.id, o]));
  const kinds = new Map();
  if (changes) {
    for (const m of changes.matched) kinds.set(m.object_id, { change: "matched", travel: m.travel_distance });
    for (const n of changes.new) if (n.object_id) kinds.set(n.object_id, { change: "new", travel: 0 });
    for (const id of changes.absent) kinds.set(id, { change: "absent", travel: 0 });
    for (const id of changes.unobserved) kinds.set(id, { change: "unobserved", travel: 0 });
  }
  const out = objects.map((o) => {
    const kind = kinds.get(o.id) || { change: "none", travel: 0 };
    const prev = previous.get(o.id);
    const moved = kind.change === "matched" && shiftOf(o, prev) > state.threshold;
    return drawn(o, prev, moved ? "moved" : kind.change, kind.travel);
  });
  return { objects: out };
}

/** Any two sessions: the map as of the later one against the map as of the earlier one. */
function compareScene(objects, before) {
  const previous = new Map(before.map((o) => [o.id, o]));
  const out = objects.map((o) => {
    const prev = previous.get(o.id);
    let change = "none";
    if (!prev) change = o.state === "present" ? "new" : "none";
    else if (prev.state === "present" && o.state === "absent") change = "absent";
    else if (prev.state !== "present" && o.state === "present") change = "returned";
    else if (o.state === "present" && shiftOf(o, prev) > state.threshold) change = "moved";
    else if (o.state === "present") change = "matched";
    return drawn(o, prev, change);
  });
  return { objects: out };
}

/** Rooms (layer 4) as the box of their places (layer 3), and the places graph, from a node-link export. */
function graphLayers(graph) {
  const empty = { rooms: [], places: { nodes: [], edges: [] } };
  if (!graph) return empty;
  const nodes = new Map(graph.nodes.map((n) => [n.id, n]));
  const at = (n) => ({ x: n.position[0], y: n.position[1], z: n.position[2] });
  const places = graph.nodes.filter((n) => n.layer === 3);
  const roomPlaces = new Map();
  const placeEdges = [];
  for (const link of graph.links) {
    const a = nodes.get(link.source), b = nodes.get(link.target);
    if (!a || !b) continue;
    if (a.layer === 3 && b.layer === 3) placeEdges.push({ a: at(a), b: at(b) });
    const [room, place] = a.layer === 4 && b.layer === 3 ? [a, b] : b.layer === 4 && a.layer === 3 ? [b, a] : [];
    if (room) {
      if (!roomPlaces.has(room.id)) roomPlaces.set(room.id, []);
      roomPlaces.get(room.id).push(at(place));
    }
  }
  const rooms = graph.nodes.filter((n) => n.layer === 4).map((room) => {
    const points = roomPlaces.get(room.id) || [at(room)];
    // Places sit on free floor about a place-spacing apart: pad by half of one so walls enclose them.
    const pad = 0.5;
    return {
      symbol: room.id,
      label: room.semantic_label,
      x0: Math.min(...points.map((p) => p.x)) - pad,
      x1: Math.max(...points.map((p) => p.x)) + pad,
      y0: Math.min(...points.map((p) => p.y)) - pad,
      y1: Math.max(...points.map((p) => p.y)) + pad,
    };
  });
  return { rooms, places: { nodes: places.map(at), edges: placeEdges } };
}

function countOf(scene, change) {
  return scene.objects.filter((o) => o.change === change).length;
}

function renderSummary(scene, focus) {
  const box = $("#map-summary");
  const live = state.provisional;
  const banner = live ? h("div", { class: "live-banner", dataset: { session: live.session, snapshot: live.snapshot_sequence ?? "" } },
    h("span", { class: "pulse" }, "●"), ` ${live.robot} is streaming ${live.session}: snapshot ${live.snapshot_sequence ?? "—"} · `,
    `${live.matched} matched · ${live.new} new · ${live.absent} absent (provisional)`) : null;
  if (!focus) {
    fill(box, h("strong", {}, "No applied sessions yet"), banner);
    return;
  }
  const present = scene.objects.filter((o) => o.state === "present").length;
  const title = comparing()
    ? `Session #${state.previous.sequence} → #${focus.sequence}`
    : state.choice === "now" ? `Now · after session #${focus.sequence}` : `As of session #${focus.sequence}`;
  fill(box,
    h("div", { class: "summary-title" }, title, comparing() ? null : h("span", { class: "muted" }, ` · ${focus.robot}`)),
    h("div", { class: "summary-counts" },
      h("span", { class: "count", title: `${scene.objects.length} known, ghosts included` }, `${present} present`),
      h("span", { class: "count moved" }, `${countOf(scene, "moved")} moved`),
      h("span", { class: "count new" }, `${countOf(scene, "new")} new`),
      h("span", { class: "count absent" }, `${countOf(scene, "absent")} absent`),
      countOf(scene, "unobserved") ? h("span", { class: "count unobserved" }, `${countOf(scene, "unobserved")} unobserved`) : null),
    banner,
  );
}

/** The clusters of the objects drawn (as of the session shown), each with its members present then. */
function renderClusterLegend(scene) {
  const counts = new Map();
  for (const o of scene.objects) {
    if (o.state === "present") counts.set(o.cluster, (counts.get(o.cluster) || 0) + 1);
  }
  const shown = [...state.clusters.values()].filter((c) => counts.has(c.cluster.id));
  const rows = shown.slice(0, 8).map((c) =>
    h("li", { dataset: { clusterId: c.cluster.id, count: counts.get(c.cluster.id) } },
      h("span", { class: "swatch", style: `background:${c.color}` }), `${c.name} ×${counts.get(c.cluster.id)}`));
  const more = shown.length - rows.length;
  fill($("#cluster-legend"), rows, more > 0 ? h("li", { class: "muted" }, `+${more} more clusters`) : null);
}

// ---------------------------------------------------------------- change-set panel

function objectLink(id, extra = "", title = "") {
  const obj = state.objects.get(id);
  const label = obj ? obj.label : "object";
  const cluster = obj && state.clusters.get(obj.cluster);
  return h("li", { class: "object-link", dataset: { objectId: id }, title: title || null, onclick: () => selectObject(id) },
    h("span", { class: "swatch", style: `background:${cluster ? cluster.color : "#868e96"}` }),
    h("span", {}, label), h("span", { class: "muted mono" }, ` ${short(id)}`), extra ? h("span", { class: "right" }, extra) : null);
}

function renderChanges(focus, previous) {
  const panel = $("#panel-changes");
  const c = state.changes;
  if (!focus || !c) {
    fill(panel, h("p", { class: "muted" }, "No applied session: nothing has changed yet."));
    return;
  }
  const shift = (m) => state.objects.get(m.object_id)?.shift || 0;
  const moved = c.matched.filter((m) => shift(m) > state.threshold).sort((a, b) => shift(b) - shift(a));
  const still = c.matched.filter((m) => shift(m) <= state.threshold);
  const card = (label, value, kind) => h("div", { class: `card ${kind}`, dataset: { count: kind } }, h("div", { class: "value" }, value), h("div", { class: "label" }, label));
  fill(panel,
    h("h2", {}, `Session #${focus.sequence}`, c.provisional ? h("span", { class: "badge" }, "provisional") : null),
    h("p", { class: "muted" }, `${focus.robot} · ${focus.external_id} · applied ${when(focus.applied_at)}`,
      h("br"), previous ? `compared with the map after session #${previous.sequence}` : "first session: every object is new",
      ` · γ = ${c.visual_threshold.toFixed(2)}`,
      c.visual_scale != null ? ` σ (viewpoint-whitened; γ and V in units of σ = ${c.visual_scale.toFixed(2)})` : ""),
    h("div", { class: "cards" },
      card("matched", c.matched.length, "matched"),
      card(`moved > ${state.threshold.toFixed(2)} m`, moved.length, "moved"),
      card("new", c.new.length, "new"),
      card("absent", c.absent.length, "absent"),
      c.unobserved.length ? card("unobserved", c.unobserved.length, "unobserved") : null,
      card("total travel ΣD", metres(c.total_travel_distance), "travel")),
    section("Moved (straight shift · travel)", moved.map((m) => objectLink(m.object_id,
      `${metres(shift(m))} · ${metres(m.travel_distance)}`, auditText(m).full)), "moved"),
    section("New", c.new.filter((n) => n.object_id).map((n) => {
      const audit = auditText(n);
      return objectLink(n.object_id, [n.observation, audit.short].filter(Boolean).join(" · "), audit.full);
    }), "new"),
    section("Absent", c.absent.map((id) => objectLink(id)), "absent"),
    c.unobserved.length ? section("Unobserved (outside the covered region)", c.unobserved.map((id) => objectLink(id)), "unobserved") : null,
    section(`Matched, shifted ≤ ${state.threshold.toFixed(2)} m`, still.map((m) => objectLink(m.object_id, metres(shift(m)))), "matched", true),
  );
}

/** The compare view's panel: what changed between two sessions, moved by straight shift. */
function renderComparison(scene) {
  const a = state.previous, b = state.focus;
  const of = (kind) => scene.objects.filter((o) => o.change === kind);
  const moved = of("moved").sort((x, y) => y.shift - x.shift);
  const card = (label, value, kind) => h("div", { class: `card ${kind}`, dataset: { count: kind } }, h("div", { class: "value" }, value), h("div", { class: "label" }, label));
  fill($("#panel-changes"),
    h("h2", {}, `Session #${a.sequence} → #${b.sequence}`),
    h("p", { class: "muted" }, `the map after #${a.sequence} (${a.robot}, ${when(a.applied_at)}) against the map after #${b.sequence} (${b.robot}, ${when(b.applied_at)})`),
    h("div", { class: "cards" },
      card("still there", of("matched").length + moved.length, "matched"),
      card(`moved > ${state.threshold.toFixed(2)} m`, moved.length, "moved"),
      card("new since", of("new").length, "new"),
      card("gone since", of("absent").length, "absent"),
      of("returned").length ? card("came back", of("returned").length, "returned") : null),
    section("Moved (straight shift)", moved.map((o) => objectLink(o.id, metres(o.shift))), "moved"),
    section("New since", of("new").map((o) => objectLink(o.id)), "new"),
    section("Gone since", of("absent").map((o) => objectLink(o.id)), "absent"),
    of("returned").length ? section("Came back", of("returned").map((o) => objectLink(o.id)), "returned") : null,
  );
}

// The matcher's audit of one decision, short: the cues react-sg used (none in paper mode), and its reason.
function auditText(d) {
  const cues = [];
  if (d.nearest_travel_distance != null) cues.push(`nearest ${metres(d.nearest_travel_distance)}`);
  if (d.unmatched_cost != null) cues.push(`absent/new cost ${metres(d.unmatched_cost)}`);
  if (d.size_difference != null && d.size_difference > 0) cues.push(`size ±${Math.round(100 * d.size_difference)} %`);
  if (d.novelty != null) cues.push(`view novelty ×${d.novelty.toFixed(2)}`);
  return { short: cues.slice(0, 2).join(" · "), full: [d.reason, ...cues].filter(Boolean).join("\n") };
}

function section(title, items, kind, collapsed = false) {
  const list = items.length ? h("ul", { class: "object-list", dataset: { list: kind } }, items) : h("p", { class: "muted" }, "none");
  if (collapsed) return h("details", {}, h("summary", {}, `${title} (${items.length})`), list);
  return h("section", {}, h("h3", {}, `${title} (${items.length})`), list);
}

// ---------------------------------------------------------------- object panel

async function selectObject(id, { switchTab = true } = {}) {
  state.selected = id;
  mapView.select([id]);
  if (switchTab) showTab("object");
  const panel = $("#panel-object");
  const shown = state.objects.get(id);
  panel.replaceChildren(h("p", { class: "muted" }, "loading…"));
  try {
    const [where, history, attributes, views] = await Promise.all([
      api(mapPath(`/objects/${id}`)),
      api(mapPath(`/objects/${id}/history`)),
      api(mapPath(`/objects/${id}/attributes`)),
      api(mapPath(`/objects/${id}/views`)),
    ]);
    if (state.selected !== id) return;
    const obj = where.object;
    const cluster = state.clusters.get(obj.cluster_id);
    const color = cluster ? cluster.color : "#868e96";
    fill(panel,
      h("h2", {}, h("span", { class: "swatch big", style: `background:${color}` }), obj.semantic_label,
        h("span", { class: `badge state-${obj.state}` }, obj.state),
        // The change only when it says more than the state ("absent absent" says nothing twice).
        shown && !["none", obj.state].includes(shown.change) ? h("span", { class: `badge change-${shown.change}` }, shown.change) : null),
      h("dl", { class: "facts" },
        h("dt", {}, "id"), h("dd", { class: "mono" }, obj.id),
        h("dt", {}, obj.state === "present" ? "now at" : obj.state === "absent" ? "last seen at" : "last known at"),
        h("dd", {}, obj.position.map((v) => v.toFixed(2)).join(", "), " m"),
        h("dt", {}, "room"), h("dd", {}, where.room ? `${where.room.semantic_label || ""} ${where.room.symbol}` : "—"),
        h("dt", {}, "last seen"), h("dd", {}, `${when(where.last_seen_at)} (${where.sessions_since_seen} sessions ago)`),
        h("dt", {}, "cluster"), h("dd", {}, `${cluster ? cluster.name : short(obj.cluster_id)} · ${cluster ? cluster.cluster.members.length : "?"} members`)),
      h("h3", {}, `Position history (${history.count} sessions)`),
      historyPlot(history.data, color),
      historyTable(history.data),
      h("h3", {}, "State changes"),
      stateChanges(history.data),
      h("h3", {}, `Image library (${views.count} views)`),
      gallery(views.data.slice(0, 12), "object-views"),
      h("h3", {}, `Cluster's library${cluster ? ` (${cluster.cluster.views.length} views of ${cluster.cluster.members.length} members)` : ""}`),
      gallery(cluster ? cluster.cluster.views.slice(0, 12) : [], "cluster-views"),
      h("h3", {}, `Attributes (${attributes.count})`),
      attributeTable(attributes.data),
    );
  } catch (error) {
    panel.replaceChildren(h("p", { class: "error" }, error.message));
    reportError(error);
  }
}

function sessionName(id) {
  const s = state.sessionById.get(id);
  return s ? `#${s.sequence} ${s.robot}` : short(id);
}

function historyTable(entries) {
  let last = null;
  const rows = entries.map((e) => {
    const step = last ? Math.hypot(e.position[0] - last[0], e.position[1] - last[1], e.position[2] - last[2]) : null;
    last = e.position;
    return h("tr", { dataset: { sequence: e.sequence } },
      h("td", {}, `#${e.sequence}`), h("td", {}, sessionName(e.session_id)),
      h("td", {}, h("span", { class: `badge state-${e.state}` }, e.state)),
      h("td", { class: "num" }, e.position[0].toFixed(2)), h("td", { class: "num" }, e.position[1].toFixed(2)),
      h("td", { class: "num" }, step === null ? "—" : step.toFixed(2)), h("td", { class: "mono" }, e.observation || "—"));
  });
  return h("table", { class: "history" },
    h("thead", {}, h("tr", {}, ...["seq", "session", "state", "x", "y", "step m", "node"].map((t) => h("th", {}, t)))),
    h("tbody", {}, rows));
}

/** A small top-down plot of the object's positions over sessions, numbered by sequence, equal axes. */
function historyPlot(entries, color) {
  const width = 340, height = 190, pad = 22;
  const svg = svgEl("svg", { class: "history-plot", width, height, viewBox: `0 0 ${width} ${height}` });
  if (!entries.length) return svg;
  const xs = entries.map((e) => e.position[0]), ys = entries.map((e) => e.position[1]);
  const spanX = Math.max(...xs) - Math.min(...xs), spanY = Math.max(...ys) - Math.min(...ys);
  const span = Math.max(spanX, spanY, 0.5); // half a metre at least, so a still object is one dot, not noise
  const scale = Math.min((width - 2 * pad) / span, (height - 2 * pad) / span);
  const cx = (Math.max(...xs) + Math.min(...xs)) / 2, cy = (Math.max(...ys) + Math.min(...ys)) / 2;
  const px = (x) => width / 2 + (x - cx) * scale, py = (y) => height / 2 - (y - cy) * scale;
  svgEl("rect", { x: 0.5, y: 0.5, width: width - 1, height: height - 1, class: "plot-frame" }, svg);
  const metre = Math.min(1, span);
  svgEl("line", { x1: pad, y1: height - 8, x2: pad + metre * scale, y2: height - 8, class: "plot-scale" }, svg);
  svgEl("text", { x: pad + metre * scale + 4, y: height - 4, class: "plot-text" }, svg, `${metre} m`);
  svgEl("polyline", { points: entries.map((e) => `${px(e.position[0])},${py(e.position[1])}`).join(" "), class: "plot-path" }, svg);
  entries.forEach((e, i) => {
    const present = e.state === "present";
    svgEl("circle", {
      cx: px(e.position[0]), cy: py(e.position[1]), r: i === entries.length - 1 ? 6 : 4.5,
      class: `plot-point state-${e.state}`, fill: present ? color : "none", stroke: present ? "#1f2933" : "#868e96",
    }, svg);
    svgEl("text", { x: px(e.position[0]) + 7, y: py(e.position[1]) - 6 - (i % 2) * 10, class: "plot-text" }, svg, `#${e.sequence}`);
  });
  return svg;
}

function stateChanges(entries) {
  const items = [];
  let previous = null;
  for (const e of entries) {
    if (previous === null) items.push(h("li", {}, `#${e.sequence}: first seen (${e.state})`));
    else if (e.state !== previous) items.push(h("li", {}, `#${e.sequence}: ${previous} → ${e.state}`));
    previous = e.state;
  }
  if (items.length === 1 && entries.length > 1) items.push(h("li", { class: "muted" }, `${entries[0].state} in every session since`));
  return h("ul", { class: "state-changes" }, items);
}

function gallery(viewIds, kind) {
  if (!viewIds.length) return h("p", { class: "muted" }, "no views stored");
  const box = h("div", { class: "gallery", dataset: { gallery: kind } });
  for (const viewId of viewIds) {
    const img = h("img", {
      alt: `view ${viewId}`, title: `view ${viewId}: click for the whole frame`, dataset: { viewId }, loading: "lazy",
      onclick: () => enlarge(viewId),
    });
    box.append(img);
    imageUrl(mapPath(`/views/${viewId}.png`)).then((url) => { if (url) img.src = url; }).catch(() => img.classList.add("broken"));
  }
  return box;
}

/** The view large: the whole frame it was cut from with its mask outlined, beside the masked crop. */
function enlarge(viewId) {
  const dialog = $("#image-dialog");
  const frame = h("img", { class: "frame", alt: `frame of view ${viewId}`, dataset: { viewId } });
  const crop = h("img", { class: "crop", alt: `view ${viewId}` });
  fill($("#image-dialog-body"),
    h("div", { class: "dialog-images" }, frame, crop),
    h("p", { class: "muted" }, `view ${viewId} · the mask outlined in orange on the whole frame; right: the crop that was embedded`));
  imageUrl(mapPath(`/views/${viewId}/frame.png`)).then((url) => { if (url) frame.src = url; }).catch((error) => {
    // 410: the map's retention policy dropped the whole frame; the view's crop is kept.
    if (error instanceof ApiError && error.status === 410) {
      frame.replaceWith(h("p", { class: "muted frame-dropped" }, "the whole frame was dropped by the map's retention policy; its crop is kept"));
    } else frame.classList.add("broken");
  });
  imageUrl(mapPath(`/views/${viewId}.png`)).then((url) => { if (url) crop.src = url; }).catch(() => crop.classList.add("broken"));
  if (!dialog.open) dialog.showModal();
}

function attributeTable(attributes) {
  if (!attributes.length) return h("p", { class: "muted" }, "no attributes");
  const value = (a) => {
    if (a.vector) return `vector[${a.vector.length}]${a.value !== null ? ` + ${JSON.stringify(a.value)}` : ""}`;
    const text = typeof a.value === "string" ? a.value : JSON.stringify(a.value);
    return text.length > 90 ? `${text.slice(0, 90)}…` : text;
  };
  return h("table", { class: "attributes" },
    h("thead", {}, h("tr", {}, h("th", {}, "key"), h("th", {}, "value"), h("th", {}, "provenance"), h("th", {}, "from"))),
    h("tbody", {}, attributes.map((a) => h("tr", {},
      h("td", { class: "mono" }, a.key), h("td", {}, value(a)),
      h("td", {}, h("span", { class: `badge provenance-${a.provenance}` }, a.provenance)),
      h("td", {}, a.source_session_id ? sessionName(a.source_session_id) : "—")))));
}

// ---------------------------------------------------------------- labelling

const pairKey = (p) => `${p.object_a.id}|${p.object_b.id}`;

async function refreshLabelling() {
  if (!state.map) return;
  const map = state.map;
  try {
    const factor = Number($("#label-factor").value) || 1.5;
    const proposals = await api(mapPath(`/labels/proposals?limit=8&factor=${factor}`));
    if (state.map !== map) return; // the map changed or was cleared meanwhile
    state.labels.maxDistance = proposals.max_distance;
    state.labels.queue = proposals.data.filter((p) => !state.labels.skipped.has(pairKey(p)));
    showPair();
    await refreshGroups();
  } catch (error) {
    reportError(error);
  }
}

function pairSide(obj, views, side) {
  const cluster = state.clusters.get(obj.cluster_id);
  return h("div", { class: "pair-side", dataset: { side, objectId: obj.id } },
    h("div", { class: "pair-title" }, h("span", { class: "swatch", style: `background:${cluster ? cluster.color : "#868e96"}` }),
      obj.semantic_label, h("span", { class: "muted mono" }, ` ${short(obj.id)}`)),
    gallery(views, `pair-${side}`));
}

function showPair() {
  const box = $("#pair");
  const pair = state.labels.queue[0] || null;
  state.labels.current = pair;
  const loose = state.labels.maxDistance;
  if (!pair) {
    box.removeAttribute("data-pair");
    fill(box, h("p", { class: "done" }, "Nothing left to ask",
      loose !== null ? ` at loose γ = ${loose.toFixed(2)}` : "",
      ": every close pair is answered, or implied by earlier answers."));
    if (activeTab() === "labels") mapView.select(state.selected ? [state.selected] : []);
    return;
  }
  box.dataset.pair = pairKey(pair);
  box.dataset.objectA = pair.object_a.id;
  box.dataset.objectB = pair.object_b.id;
  fill(box,
    h("p", { class: "pair-question" }, `Are these the same kind of ${pair.object_a.semantic_label}?`,
      h("span", { class: "muted" }, ` V = ${pair.visual_distance.toFixed(3)} (loose γ ${loose.toFixed(2)}, map γ ${state.map.visual_threshold.toFixed(2)})`)),
    h("div", { class: "pair-sides" }, pairSide(pair.object_a, pair.views_a, "a"), pairSide(pair.object_b, pair.views_b, "b")),
  );
  if (activeTab() === "labels") mapView.select([pair.object_a.id, pair.object_b.id]);
}

async function answer(same) {
  const labels = state.labels;
  const pair = labels.current;
  if (!pair || labels.busy) return;
  labels.busy = true;
  $("#pair").classList.add("busy");
  try {
    await api(mapPath("/labels"), { body: { object_a_id: pair.object_a.id, object_b_id: pair.object_b.id, same } });
    labels.answered += 1;
    $("#label-answered").textContent = String(labels.answered);
    $("#label-recent").prepend(h("li", { class: same ? "same" : "different" }, same ? "same" : "different",
      ` · ${pair.object_a.semantic_label} ${short(pair.object_a.id)} / ${short(pair.object_b.id)}`));
    await refreshLabelling();
  } catch (error) {
    reportError(error);
  } finally {
    labels.busy = false;
    $("#pair").classList.remove("busy");
  }
}

function skip() {
  const pair = state.labels.current;
  if (!pair || state.labels.busy) return;
  state.labels.skipped.add(pairKey(pair));
  state.labels.queue.shift();
  if (state.labels.queue.length) showPair();
  else refreshLabelling();
}

async function refreshGroups() {
  const map = state.map;
  const groups = await api(mapPath("/labels/groups"));
  if (state.map !== map) return;
  state.groups = groups;
  $("#label-summary").textContent =
    `${groups.count} confirmed groups from ${groups.labels} answers` + (groups.conflicts.length ? ` · ${groups.conflicts.length} conflicts` : "");
  $("#label-groups").replaceChildren(...groups.data.map((g) =>
    h("li", { dataset: { objectIds: g.object_ids.join(",") }, onclick: () => mapView.select(g.object_ids) },
      h("span", { class: "group-size" }, `${g.object_ids.length}×`), g.semantic_label,
      h("span", { class: "muted mono" }, ` ${g.object_ids.map(short).join(" ")}`))));
  renderTrainButton();
}

function initLabelling() {
  document.addEventListener("keydown", (event) => {
    if (activeTab() !== "labels" || event.ctrlKey || event.metaKey || event.altKey) return;
    if (["INPUT", "SELECT", "TEXTAREA"].includes(event.target.tagName)) return;
    const key = event.key.toLowerCase();
    if (key === "s") { event.preventDefault(); answer(true); }
    else if (key === "d") { event.preventDefault(); answer(false); }
    else if (event.key === "ArrowRight") { event.preventDefault(); skip(); }
  });
  $("#answer-same").addEventListener("click", () => answer(true));
  $("#answer-different").addEventListener("click", () => answer(false));
  $("#answer-skip").addEventListener("click", skip);
  $("#label-factor").addEventListener("change", () => { state.labels.skipped.clear(); refreshLabelling(); });
}

// ---------------------------------------------------------------- model: training and evaluation

async function refreshModel() {
  clearTimeout(state.trainingTimer);
  if (!state.map) return;
  const name = state.map.name;
  try {
    const job = await optional(mapPath("/training"));
    if (!state.map || state.map.name !== name) return;
    renderTraining(job);
    if (job && TRAINING_ACTIVE.has(job.state)) state.trainingTimer = setTimeout(refreshModel, 2000);
  } catch (error) {
    $("#training").replaceChildren(h("p", { class: "error" }, error.message));
  }
  if (!state.map || state.map.name !== name) return;
  const plot = $("#evaluation");
  try {
    forgetImages(mapPath("/evaluation.png"));
    const url = await imageUrl(mapPath("/evaluation.png"));
    plot.replaceChildren(url
      ? h("img", { src: url, alt: "F1 against γ", class: "evaluation-plot" })
      : h("p", { class: "muted" }, "No evaluation has been run for this map. Upload the sweep.png of ",
        h("code", {}, "react-sg evaluate"), " with ", h("code", {}, "PUT /maps/{map}/evaluation.png"), "."));
  } catch (error) {
    plot.replaceChildren(h("p", { class: "error" }, error.message));
  }
}

function renderTraining(job) {
  const box = $("#training");
  if (!job) {
    box.dataset.state = "none";
    box.replaceChildren(h("p", { class: "muted" }, "No training job yet."));
    return;
  }
  box.dataset.state = job.state;
  const percent = Math.round((job.progress || 0) * 100);
  fill(box,
    h("div", { class: "training-state" }, h("span", { class: `badge training-${job.state}` }, job.state), ` ${percent}% · ${job.groups} groups`),
    h("div", { class: "progress" }, h("div", { class: "bar", style: `width:${percent}%` })),
    h("dl", { class: "facts" },
      h("dt", {}, "started"), h("dd", {}, when(job.started_at)),
      h("dt", {}, "finished"), h("dd", {}, when(job.finished_at)),
      h("dt", {}, "model"), h("dd", { class: "mono" }, job.model_version || "—"),
      h("dt", {}, "new γ"), h("dd", {}, job.visual_threshold ? job.visual_threshold.toFixed(3) : "—")),
    job.error ? h("p", { class: "error" }, job.error) : null,
  );
}

function renderTrainButton() {
  const button = $("#train-groups");
  const groups = state.groups ? state.groups.data : [];
  button.disabled = groups.length < 2;
  button.textContent = `Train on ${groups.length} confirmed groups`;
}

async function trainOnGroups() {
  const groups = state.groups ? state.groups.data.map((g) => g.object_ids) : [];
  try {
    renderTraining(await api(mapPath("/training"), { body: { groups } }));
    refreshModel();
  } catch (error) {
    reportError(error);
  }
}

// ---------------------------------------------------------------- layout

/** Switch between the top-down map and the 3D view (three.js, loaded on first use). */
async function showView(name) {
  state.view = name;
  $("#view-2d").classList.toggle("active", name === "2d");
  $("#view-3d").classList.toggle("active", name === "3d");
  $("#map").hidden = name !== "2d";
  const box = $("#scene3d");
  box.hidden = name !== "3d";
  if (name !== "3d") return;
  if (!scene3d) {
    try {
      const module = await import("./scene3d.js");
      scene3d = new module.Scene3D(box, { onSelect: (id) => selectObject(id) });
      scene3d.setPlacesVisible($("#show-places").checked);
    } catch (error) {
      console.warn("3D view unavailable:", error);
      box.dataset.state = "missing";
      fill(box, h("div", { class: "three-missing" },
        h("h2", {}, "The 3D view needs three.js"),
        h("p", {}, "The service serves it from node_modules/three, which is not installed here. In the repository run ",
          h("code", {}, "npm ci"), " (or ", h("code", {}, "make venv"), ", which runs ", h("code", {}, "scripts/ensure-three.sh"),
          "), restart the service and reload this page."),
        h("p", { class: "muted" }, String(error.message || error))));
      return;
    }
  }
  if (state.scene) scene3d.render(state.scene);
}

/** Fit the scene between the summary (top) and the legend (bottom), so no object hides under them. */
function fitMap() {
  mapView.fit({ insetTop: $("#map-summary").offsetHeight + 24, insetBottom: $("#legend").offsetHeight + 24 });
}

function activeTab() {
  const tab = document.querySelector(".tabs button.active");
  return tab ? tab.dataset.tab : null;
}

function showTab(name) {
  for (const button of document.querySelectorAll(".tabs button")) button.classList.toggle("active", button.dataset.tab === name);
  for (const panel of document.querySelectorAll(".panel")) panel.hidden = panel.id !== `panel-${name}`;
  if (name === "labels" && state.labels.current) mapView.select([state.labels.current.object_a.id, state.labels.current.object_b.id]);
  else if (name !== "labels") mapView.select(state.selected ? [state.selected] : []);
}

function init() {
  mapView = new MapView($("#map"), { onSelect: (id) => selectObject(id) });
  for (const button of document.querySelectorAll(".tabs button")) button.addEventListener("click", () => showTab(button.dataset.tab));
  $("#map-select").addEventListener("change", (event) => loadMap(event.target.value).catch(reportError));
  $("#compare-toggle").addEventListener("click", toggleCompare);
  $("#move-threshold").addEventListener("change", (event) => {
    const value = Number(event.target.value);
    if (!Number.isFinite(value) || value < 0) { event.target.value = state.threshold.toFixed(2); return; }
    state.threshold = value;
    if (state.raw) drawScene();
  });
  $("#show-trajectory").addEventListener("change", () => state.raw && drawScene());
  $("#view-2d").addEventListener("click", () => showView("2d"));
  $("#view-3d").addEventListener("click", () => showView("3d"));
  $("#zoom-in").addEventListener("click", () => (state.view === "3d" && scene3d ? scene3d.zoom(1 / 1.4) : mapView.zoom(1 / 1.4)));
  $("#zoom-out").addEventListener("click", () => (state.view === "3d" && scene3d ? scene3d.zoom(1.4) : mapView.zoom(1.4)));
  $("#zoom-fit").addEventListener("click", () => (state.view === "3d" && scene3d ? scene3d.fit() : fitMap()));
  $("#show-places").addEventListener("change", (event) => {
    mapView.setPlacesVisible(event.target.checked);
    if (scene3d) scene3d.setPlacesVisible(event.target.checked);
  });
  $("#refresh").addEventListener("click", () => state.map && loadMap(state.map.name, state.choice, state.compare.from).catch(reportError));
  $("#train-groups").addEventListener("click", trainOnGroups);
  initToken();
  initLabelling();
  showTab("changes");
  loadMaps();
}

init();
