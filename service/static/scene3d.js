// The 3D view (three.js, served by the service from node_modules through the page's import map).
//
// The robot's world frame as is: x, y on the floor, z up. Objects are boxes coloured by cluster, absent
// objects translucent ghosts with red edges, unobserved ones translucent blue, new ones with green edges;
// moves are orange arrows from where the object stood to where it stands; the places graph and the robot's
// trajectory (its camera positions) are lines. It draws only when something changes (no animation loop), so
// an open tab costs nothing while nobody looks. The container's data-* attributes say what was drawn.

import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const BOX = 0.4; // metres: the API gives positions, not extents, so every object is a chair-sized box
const COLORS = { moved: 0xe8590c, new: 0x2f9e44, absent: 0xc92a2a, unobserved: 0x5c7cfa, trajectory: 0x7048e8, places: 0x8fa3bf };

export class Scene3D {
  constructor(container, { onSelect } = {}) {
    this.container = container;
    this.onSelect = onSelect || (() => {});
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    this.renderer.setClearColor(0xf4f1ea);
    container.replaceChildren(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(50, 1, 0.05, 500);
    this.camera.up.set(0, 0, 1);
    this.scene.add(new THREE.AmbientLight(0xffffff, 1.6));
    const sun = new THREE.DirectionalLight(0xffffff, 1.8);
    sun.position.set(4, -6, 10);
    this.scene.add(sun);
    this.content = new THREE.Group();
    this.scene.add(this.content);
    this.places = new THREE.Group();
    this.scene.add(this.places);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.addEventListener("change", () => this.draw());
    this.pickable = [];
    this._picking();
    new ResizeObserver(() => this._resize()).observe(container);
    this.fitted = false;
  }

  /** Draw a scene (the one the top-down map draws: objects with change, prev, cluster colour; places; trajectory). */
  render(scene) {
    this.clear();
    const boxGeometry = new THREE.BoxGeometry(BOX, BOX, BOX);
    const edgeGeometry = new THREE.EdgesGeometry(boxGeometry);
    const counts = { boxes: 0, ghosts: 0, arrows: 0, trajectory: 0, placeEdges: 0 };
    for (const obj of scene.objects) {
      const ghost = obj.state !== "present";
      const material = ghost
        ? new THREE.MeshBasicMaterial({ color: obj.state === "absent" ? 0xadb5bd : 0xbac8ff, transparent: true, opacity: 0.25, depthWrite: false })
        : new THREE.MeshLambertMaterial({ color: new THREE.Color(obj.color) });
      const box = new THREE.Mesh(boxGeometry, material);
      box.position.set(obj.x, obj.y, obj.z);
      box.userData = { objectId: obj.id, kind: "object" };
      this.content.add(box);
      this.pickable.push(box);
      counts.boxes += 1;
      const edge = ghost ? COLORS[obj.state] : COLORS[obj.change];
      if (edge !== undefined) {
        const lines = new THREE.LineSegments(edgeGeometry, new THREE.LineBasicMaterial({ color: edge }));
        lines.position.copy(box.position);
        this.content.add(lines);
      }
      if (ghost) counts.ghosts += 1;
      if (obj.change === "moved" && obj.prev) {
        // Where it stood, as an orange outline; the arrow floats over the boxes, so a short move stays visible.
        const was = new THREE.LineSegments(edgeGeometry, new THREE.LineBasicMaterial({ color: COLORS.moved, transparent: true, opacity: 0.6 }));
        was.position.set(obj.prev.x, obj.prev.y, obj.prev.z ?? obj.z);
        this.content.add(was);
        const lift = BOX / 2 + 0.12;
        const from = new THREE.Vector3(obj.prev.x, obj.prev.y, Math.max(obj.prev.z ?? obj.z, obj.z) + lift);
        const to = new THREE.Vector3(obj.x, obj.y, from.z);
        const length = from.distanceTo(to);
        if (length > 1e-6) {
          const head = Math.min(0.25, length * 0.4);
          this.content.add(new THREE.ArrowHelper(to.clone().sub(from).normalize(), from, length, COLORS.moved, head, head * 0.6));
          counts.arrows += 1;
        }
      }
    }
    const trajectory = scene.trajectory || [];
    if (trajectory.length > 1) {
      const geometry = new THREE.BufferGeometry().setFromPoints(trajectory.map((p) => new THREE.Vector3(p.x, p.y, p.z ?? 0)));
      this.content.add(new THREE.Line(geometry, new THREE.LineBasicMaterial({ color: COLORS.trajectory })));
      counts.trajectory = trajectory.length;
    }
    const edges = (scene.places && scene.places.edges) || [];
    if (edges.length) {
      const points = edges.flatMap((e) => [new THREE.Vector3(e.a.x, e.a.y, e.a.z ?? 0), new THREE.Vector3(e.b.x, e.b.y, e.b.z ?? 0)]);
      this.places.add(new THREE.LineSegments(new THREE.BufferGeometry().setFromPoints(points), new THREE.LineBasicMaterial({ color: COLORS.places })));
      counts.placeEdges = edges.length;
    }
    this._floor(scene);
    Object.assign(this.container.dataset, { state: "drawn", ...Object.fromEntries(Object.entries(counts).map(([k, v]) => [k, String(v)])) });
    if (!this.fitted) { this.fit(); this.fitted = true; }
    this._resize();
  }

  clear() {
    for (const group of [this.content, this.places]) {
      for (const child of [...group.children]) {
        group.remove(child);
        child.traverse?.((node) => { node.geometry?.dispose?.(); node.material?.dispose?.(); });
      }
    }
    this.pickable = [];
    this.bounds = null;
    this.draw();
  }

  setPlacesVisible(visible) {
    this.places.visible = visible;
    this.draw();
  }

  _floor(scene) {
    const xs = [], ys = [];
    for (const o of scene.objects) { xs.push(o.x); ys.push(o.y); }
    for (const p of scene.trajectory || []) { xs.push(p.x); ys.push(p.y); }
    if (!xs.length) { xs.push(-1, 1); ys.push(-1, 1); }
    this.bounds = { x0: Math.min(...xs), x1: Math.max(...xs), y0: Math.min(...ys), y1: Math.max(...ys) };
    const b = this.bounds;
    const size = Math.ceil(Math.max(b.x1 - b.x0, b.y1 - b.y0) + 4);
    const grid = new THREE.GridHelper(size, size, 0xc8c1b3, 0xe2ddd2);
    grid.rotation.x = Math.PI / 2; // GridHelper lies in x-z; the floor here is x-y
    grid.position.set(Math.round((b.x0 + b.x1) / 2), Math.round((b.y0 + b.y1) / 2), 0);
    this.content.add(grid);
  }

  /** Look at the whole scene from the south, about 50° down. */
  fit() {
    const b = this.bounds || { x0: -1, x1: 1, y0: -1, y1: 1 };
    const center = new THREE.Vector3((b.x0 + b.x1) / 2, (b.y0 + b.y1) / 2, 0);
    const span = Math.max(b.x1 - b.x0, b.y1 - b.y0, 2);
    this.controls.target.copy(center);
    this.camera.position.set(center.x, center.y - span * 0.9, span * 1.05);
    this.controls.update();
    this.draw();
  }

  zoom(factor) {
    const offset = this.camera.position.clone().sub(this.controls.target).multiplyScalar(factor);
    this.camera.position.copy(this.controls.target).add(offset);
    this.controls.update();
    this.draw();
  }

  draw() {
    this.renderer.render(this.scene, this.camera);
    this.container.dataset.frames = String(Number(this.container.dataset.frames || 0) + 1);
  }

  _resize() {
    const { clientWidth: w, clientHeight: h } = this.container;
    if (!w || !h) return;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.draw();
  }

  _picking() {
    const ray = new THREE.Raycaster();
    let down = null;
    const canvas = this.renderer.domElement;
    canvas.addEventListener("pointerdown", (e) => { down = { x: e.clientX, y: e.clientY }; });
    canvas.addEventListener("pointerup", (e) => {
      if (!down || Math.hypot(e.clientX - down.x, e.clientY - down.y) > 4) return; // a drag orbits, a click picks
      const rect = canvas.getBoundingClientRect();
      ray.setFromCamera(new THREE.Vector2(((e.clientX - rect.left) / rect.width) * 2 - 1, -((e.clientY - rect.top) / rect.height) * 2 + 1), this.camera);
      const hit = ray.intersectObjects(this.pickable, false)[0];
      if (hit) this.onSelect(hit.object.userData.objectId);
    });
  }
}
