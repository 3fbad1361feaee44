// The top-down map: an SVG in metres (x right, y up, as the robot's world frame), with pan and zoom.
//
// Layers, bottom to top: metre grid, rooms, places, move arrows, objects, labels. Every object is one
// <g class="object"> carrying data-object-id, data-state and data-change, so tests and people find it.
//
// Text keeps one size on screen at every zoom: the SVG carries --px (metres per screen pixel) and the styles
// size text in it. Object labels sit in a layer of their own and are placed after every zoom or pan, each at
// the first free spot around its object (below, above, right, left); a label with no free spot is hidden,
// changes (moved, new, absent) and the selection first, so those are the last to go.

const SVG = "http://www.w3.org/2000/svg";
const RADIUS = 0.17; // metres: a chair-sized dot stays readable from room scale down to one table
const MARGIN = 0.8;
const LABEL_PX = 12; // the object labels' font size on screen
const LABEL_PRIORITY = { moved: 0, new: 1, absent: 2, unobserved: 3, returned: 3, matched: 4, none: 4 };

export function svgEl(name, attrs = {}, parent = null, text = null) {
  const node = document.createElementNS(SVG, name);
  for (const [key, value] of Object.entries(attrs)) {
    if (value !== undefined && value !== null) node.setAttribute(key, String(value));
  }
  if (text !== null) node.textContent = text;
  if (parent) parent.appendChild(node);
  return node;
}

const sx = (p) => p.x;
const sy = (p) => -p.y; // SVG's y grows downwards; the world's grows away from the viewer

export class MapView {
  constructor(svg, { onSelect } = {}) {
    this.svg = svg;
    this.onSelect = onSelect || (() => {});
    this.view = { x: -1, y: -1, w: 10, h: 8 };
    this.selected = new Set();
    this.scene = null;
    svgEl("defs", {}, svg).innerHTML = `
      <marker id="arrow-head" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="4.5" markerHeight="4.5"
              orient="auto-start-reverse" markerUnits="strokeWidth">
        <path d="M0,0 L10,5 L0,10 z" class="arrow-head"/>
      </marker>`;
    this.root = svgEl("g", { class: "viewport" }, svg);
    this.layers = {};
    // The grid goes over the rooms' fill so positions stay readable inside them.
    for (const name of ["rooms", "grid", "places", "trajectory", "arrows", "objects", "labels"]) {
      this.layers[name] = svgEl("g", { class: `layer-${name}` }, this.root);
    }
    this.showPlaces = false;
    this.labels = [];
    this._panAndZoom();
    new ResizeObserver(() => this._apply()).observe(svg);
  }

  /** Draw a scene: {objects: [{id, label, color, state, change, x, y, prev, shift}], rooms, places, trajectory}. */
  render(scene) {
    this.scene = scene;
    this.labels = [];
    for (const layer of Object.values(this.layers)) layer.replaceChildren();
    const bounds = this._bounds(scene);
    this._grid(bounds);
    this._rooms(scene.rooms);
    this._places(scene.places);
    this._trajectory(scene.trajectory || []);
    // Absent ghosts first, so a present object standing where a ghost is stays on top and clickable.
    const order = [...scene.objects].sort((a, b) => (a.state === "present") - (b.state === "present"));
    for (const obj of order) {
      if (obj.change === "moved" && obj.prev) this._arrow(obj);
    }
    for (const obj of order) this._object(obj);
    this.bounds = bounds;
    this._markSelection();
    this._placeLabels();
  }

  _trajectory(points) {
    if (points.length < 2) return;
    svgEl("polyline", {
      points: points.map((p) => `${sx(p)},${sy(p)}`).join(" "), class: "trajectory", "data-points": points.length,
    }, this.layers.trajectory);
  }

  /** Place every object label at its first free spot, in screen pixels; hide those with none. */
  _placeLabels() {
    const rect = this.svg.getBoundingClientRect();
    if (!rect.width || !this.labels.length) return;
    const px = this.view.w / rect.width; // metres per pixel
    const cell = 64;
    const grid = new Map(); // a spatial hash of the placed boxes, in screen pixels
    const cellsOf = (b) => {
      const keys = [];
      for (let i = Math.floor(b.x0 / cell); i <= Math.floor(b.x1 / cell); i++) {
        for (let j = Math.floor(b.y0 / cell); j <= Math.floor(b.y1 / cell); j++) keys.push(`${i},${j}`);
      }
      return keys;
    };
    const free = (b) => cellsOf(b).every((k) => !(grid.get(k) || []).some((o) =>
      o.x0 < b.x1 && b.x0 < o.x1 && o.y0 < b.y1 && b.y0 < o.y1));
    const take = (b) => { for (const k of cellsOf(b)) { if (!grid.has(k)) grid.set(k, []); grid.get(k).push(b); } };
    const toScreen = (x, y) => ({ x: (x - this.view.x) / px, y: (y - this.view.y) / px });
    // The dots themselves are obstacles: a label never covers another object.
    const radiusPx = RADIUS / px;
    for (const label of this.labels) {
      const c = toScreen(sx(label.obj), sy(label.obj));
      take({ x0: c.x - radiusPx, x1: c.x + radiusPx, y0: c.y - radiusPx, y1: c.y + radiusPx });
    }
    const order = [...this.labels].sort((a, b) =>
      (this.selected.has(b.obj.id) - this.selected.has(a.obj.id)) ||
      ((LABEL_PRIORITY[a.obj.change] ?? 4) - (LABEL_PRIORITY[b.obj.change] ?? 4)));
    let shown = 0;
    for (const label of order) {
      const c = toScreen(sx(label.obj), sy(label.obj));
      const w = label.width, hgt = label.lines * (LABEL_PX + 2), gap = radiusPx + 3;
      const candidates = [
        { x0: c.x - w / 2, y0: c.y + gap }, // below
        { x0: c.x - w / 2, y0: c.y - gap - hgt }, // above
        { x0: c.x + gap, y0: c.y - hgt / 2 }, // right
        { x0: c.x - gap - w, y0: c.y - hgt / 2 }, // left
      ].map((b) => ({ ...b, x1: b.x0 + w, y1: b.y0 + hgt }));
      const spot = candidates.find(free);
      label.node.style.display = spot ? "" : "none";
      label.node.dataset.placed = spot ? "1" : "0";
      if (!spot) continue;
      take(spot);
      shown += 1;
      const x = this.view.x + (spot.x0 + w / 2) * px;
      const y = this.view.y + (spot.y0 + LABEL_PX) * px;
      label.node.setAttribute("x", x);
      label.node.setAttribute("y", y);
      for (const tspan of label.node.children) tspan.setAttribute("x", x);
    }
    this.svg.dataset.labelsShown = String(shown);
  }

  _bounds(scene) {
    const xs = [], ys = [];
    const add = (p) => { xs.push(sx(p)); ys.push(sy(p)); };
    for (const obj of scene.objects) { add(obj); if (obj.prev) add(obj.prev); }
    for (const p of scene.trajectory || []) add(p);
    for (const room of scene.rooms) {
      add({ x: room.x0, y: room.y0 });
      add({ x: room.x1, y: room.y1 });
    }
    if (!xs.length) return { x0: -1, y0: -1, x1: 1, y1: 1 };
    return {
      x0: Math.min(...xs) - MARGIN, x1: Math.max(...xs) + MARGIN,
      y0: Math.min(...ys) - MARGIN, y1: Math.max(...ys) + MARGIN,
    };
  }

  _grid(b) {
    const g = this.layers.grid;
    const step = Math.max(b.x1 - b.x0, b.y1 - b.y0) > 40 ? 5 : 1;
    const x0 = Math.floor(b.x0 / step) * step, x1 = Math.ceil(b.x1 / step) * step;
    const y0 = Math.floor(b.y0 / step) * step, y1 = Math.ceil(b.y1 / step) * step;
    for (let x = x0; x <= x1; x += step) {
      svgEl("line", { x1: x, y1: y0, x2: x, y2: y1, class: x === 0 ? "axis" : "grid" }, g);
      svgEl("text", { x: x + 0.04, y: y1 - 0.06, class: "tick" }, g, `${x} m`);
    }
    for (let y = y0; y <= y1; y += step) {
      svgEl("line", { x1: x0, y1: y, x2: x1, y2: y, class: y === 0 ? "axis" : "grid" }, g);
      if (y !== y1) svgEl("text", { x: x0 + 0.04, y: y - 0.06, class: "tick" }, g, `${-y} m`);
    }
  }

  _rooms(rooms) {
    for (const room of rooms) {
      const g = svgEl("g", { class: "room", "data-room": room.symbol }, this.layers.rooms);
      svgEl("rect", {
        x: room.x0, y: -room.y1, width: room.x1 - room.x0, height: room.y1 - room.y0, rx: 0.12,
      }, g);
      svgEl("text", { x: room.x0 + 0.12, y: -room.y1 + 0.3, class: "room-label" }, g,
        `${room.label || "room"} · ${room.symbol}`);
    }
  }

  _places(places) {
    const g = this.layers.places;
    g.style.display = this.showPlaces ? "" : "none";
    for (const edge of places.edges) {
      svgEl("line", { x1: sx(edge.a), y1: sy(edge.a), x2: sx(edge.b), y2: sy(edge.b), class: "place-edge" }, g);
    }
    for (const place of places.nodes) svgEl("circle", { cx: sx(place), cy: sy(place), r: 0.035, class: "place" }, g);
  }

  setPlacesVisible(visible) {
    this.showPlaces = visible;
    this.layers.places.style.display = visible ? "" : "none";
  }

  _arrow(obj) {
    const g = svgEl("g", { class: "move", "data-object-id": obj.id }, this.layers.arrows);
    svgEl("circle", { cx: sx(obj.prev), cy: sy(obj.prev), r: RADIUS, class: "prev-position" }, g);
    // Stop the shaft at the object's rim so the head points at the dot instead of hiding under it.
    const dx = obj.x - obj.prev.x, dy = obj.y - obj.prev.y;
    const length = Math.hypot(dx, dy) || 1;
    const trim = Math.min(RADIUS + 0.04, length / 2);
    const end = { x: obj.x - (dx / length) * trim, y: obj.y - (dy / length) * trim };
    svgEl("line", {
      x1: sx(obj.prev), y1: sy(obj.prev), x2: sx(end), y2: sy(end),
      class: "move-arrow", "data-object-id": obj.id, "marker-end": "url(#arrow-head)",
    }, g);
  }

  _object(obj) {
    const g = svgEl("g", {
      class: `object state-${obj.state} change-${obj.change}`,
      "data-object-id": obj.id,
      "data-state": obj.state,
      "data-change": obj.change,
      "data-label": obj.label,
      transform: `translate(${sx(obj)} ${sy(obj)})`,
      tabindex: 0,
      role: "button",
      "aria-label": `${obj.label} ${obj.state} ${obj.change}`,
    }, this.layers.objects);
    svgEl("title", {}, g, `${obj.label} · ${obj.change} · ${obj.id.slice(0, 8)}`);
    if (obj.change === "new") svgEl("circle", { r: RADIUS + 0.09, class: "halo-new" }, g);
    svgEl("circle", { r: RADIUS + 0.13, class: "selection-ring" }, g);
    svgEl("circle", { r: RADIUS, class: "body", fill: obj.color, stroke: obj.stroke }, g);
    if (obj.state === "absent") {
      const c = RADIUS * 0.6;
      svgEl("path", { d: `M${-c},${-c} L${c},${c} M${-c},${c} L${c},${-c}`, class: "ghost-cross" }, g);
    }
    if (obj.state === "unobserved") svgEl("text", { y: 0.06, class: "unobserved-mark" }, g, "?");
    // Two short lines stay clear of the neighbours' labels where one long line would not (chairs at a table).
    const lines = [obj.label];
    if (obj.change === "moved") lines.push(`↦ ${obj.shift.toFixed(2)} m`);
    else if (obj.change === "new") lines.push("NEW");
    const text = svgEl("text", {
      class: `object-label change-${obj.change} state-${obj.state}`, "data-object-id": obj.id,
    }, this.layers.labels);
    lines.forEach((line, i) => {
      svgEl("tspan", { dy: i ? "1.15em" : 0, class: i ? `label-${obj.change}` : "label-name" }, text, line);
    });
    // Widths from the character count (0.6 em a character): measuring each text would force a layout per label.
    const width = Math.max(...lines.map((l) => l.length)) * LABEL_PX * 0.6 + 4;
    this.labels.push({ obj, node: text, width, lines: lines.length });
    g.addEventListener("click", () => { if (!this._dragged) this.onSelect(obj.id); });
    g.addEventListener("keydown", (event) => { if (event.key === "Enter") this.onSelect(obj.id); });
  }

  /** Ring the given object ids (a selected object, or a labelling group's members). */
  select(ids) {
    this.selected = new Set(ids);
    this._markSelection();
    this._placeLabels(); // a selected object's label is placed first
  }

  _markSelection() {
    for (const g of this.layers.objects.children) {
      g.classList.toggle("selected", this.selected.has(g.dataset.objectId));
    }
  }

  /** Fit the whole scene in view, clear of the overlays at the top (`insetTop`) and bottom (`insetBottom`) in px. */
  fit({ insetTop = 70, insetBottom = 0 } = {}) {
    const b = this.bounds || { x0: -1, y0: -1, x1: 9, y1: 7 };
    const rect = this.svg.getBoundingClientRect();
    const width = rect.width || 800, height = rect.height || 600;
    const usable = Math.max(height - insetTop - insetBottom, height / 3);
    const scale = Math.max((b.x1 - b.x0) / width, (b.y1 - b.y0) / usable); // metres per pixel
    const w = width * scale, h = height * scale;
    const x = (b.x0 + b.x1) / 2 - w / 2;
    const y = b.y0 - insetTop * scale - (usable * scale - (b.y1 - b.y0)) / 2;
    this.view = { x, y, w, h };
    this._apply();
  }

  /** Keep the zoom, move the view so the object is in the middle. */
  centerOn(id) {
    const obj = this.scene && this.scene.objects.find((o) => o.id === id);
    if (!obj) return;
    const { w, h } = this._effective();
    this.view = { ...this.view, x: sx(obj) - w / 2, y: sy(obj) - h / 2, w, h };
    this._apply();
  }

  zoom(factor, cx = null, cy = null) {
    const v = this._effective();
    const px = cx === null ? v.x + v.w / 2 : cx;
    const py = cy === null ? v.y + v.h / 2 : cy;
    const w = Math.min(Math.max(v.w * factor, 0.5), 2000), h = v.h * (w / v.w);
    this.view = { x: px - (px - v.x) * (w / v.w), y: py - (py - v.y) * (h / v.h), w, h };
    this._apply();
  }

  // The view box stretched to the element's aspect ratio, so pan and zoom maths match what is on screen.
  _effective() {
    const rect = this.svg.getBoundingClientRect();
    const aspect = rect.width && rect.height ? rect.width / rect.height : this.view.w / this.view.h;
    let { x, y, w, h } = this.view;
    if (w / h < aspect) { const nw = h * aspect; x -= (nw - w) / 2; w = nw; }
    else { const nh = w / aspect; y -= (nh - h) / 2; h = nh; }
    return { x, y, w, h };
  }

  _apply() {
    const v = this._effective();
    this.view = v;
    this.svg.setAttribute("viewBox", `${v.x} ${v.y} ${v.w} ${v.h}`);
    const rect = this.svg.getBoundingClientRect();
    if (rect.width) this.svg.style.setProperty("--px", String(v.w / rect.width));
    this._placeLabels();
  }

  _toWorld(event) {
    const rect = this.svg.getBoundingClientRect();
    const v = this.view;
    return { x: v.x + ((event.clientX - rect.left) / rect.width) * v.w, y: v.y + ((event.clientY - rect.top) / rect.height) * v.h };
  }

  _panAndZoom() {
    this.svg.addEventListener("wheel", (event) => {
      event.preventDefault();
      const p = this._toWorld(event);
      this.zoom(Math.exp(event.deltaY * 0.0015), p.x, p.y);
    }, { passive: false });
    this.svg.addEventListener("pointerdown", (event) => {
      if (event.button !== 0) return;
      const start = { x: event.clientX, y: event.clientY, view: { ...this.view } };
      const rect = this.svg.getBoundingClientRect();
      this._dragged = false;
      const move = (e) => {
        const dx = e.clientX - start.x, dy = e.clientY - start.y;
        // A few pixels of jitter is still a click, not a pan.
        if (!this._dragged && Math.hypot(dx, dy) < 4) return;
        this._dragged = true;
        this.svg.classList.add("panning");
        this.view = {
          ...start.view,
          x: start.view.x - (dx / rect.width) * start.view.w,
          y: start.view.y - (dy / rect.height) * start.view.h,
        };
        this._apply();
      };
      const up = () => {
        window.removeEventListener("pointermove", move);
        window.removeEventListener("pointerup", up);
        this.svg.classList.remove("panning");
        // The click event comes right after pointerup: let it see whether this was a drag, then reset.
        setTimeout(() => { this._dragged = false; }, 0);
      };
      window.addEventListener("pointermove", move);
      window.addEventListener("pointerup", up);
    });
  }
}
