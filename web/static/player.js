// The 3D motion player shared by the viewer and the study pages: figures with solid bones and
// joints, a floor grid, each clip's root trail, an orbit/zoom camera, play/pause, frame steps,
// scrub, speed and a frame counter.  Several clips play side by side (or overlaid) on one clock,
// each at its own frame rate, so a source take at 120 fps and its 5 fps canonical clip stay in step.
//
// A clip is the JSON that animgan.web.clips.payload() writes:
//   {title, fps, n_frames, n_points, bones: [[point, parent point], ...], positions: [T*n_points*3]}
// and may carry `style: {colour: "#rrggbb", opacity: 0..1, radius: metres}` (an overlaid source
// drawn thinner and see-through, say), `start` (seconds on the player's clock of its first
// frame), `nearest` (show the frame nearest the clock, not the last one begun) and `root` (the
// point taken as the figure's root for its trail, shadow, following and in place; 0 if absent).
//
// API: new Player(element, {layout: "side"|"overlay", loop, speed, controls, height, follow, inPlace,
// interpolate}); setClips([clip, ...]), setLayout(layout), setInPlace(on), setFollow(on),
// setInterpolate(mode), fit(), play(), pause(), seek(seconds), step(frames), duration, frameOf(i),
// instant(), points(i), onTime(fn), dispose().  `follow` ("auto", true, false): the camera keeps
// the figures in view as they travel ("auto": when their paths leave a 3 m box); Fit frames every
// figure over the whole clip instead and holds the view still.  `inPlace`: each figure's root
// stays over its place (the travel taken out), so clips whose paths part can still be compared
// stride by stride.  `interpolate` (false, true, "auto": clips under 15 fps): a clip is drawn
// between its frames, each bone slerped from one frame's direction to the next.
// Over 400 lines: one class, the page API both the viewer and the study pages rely on.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const COLOURS = ["#2563eb", "#dc2626", "#16a34a", "#d97706", "#7c3aed", "#0891b2", "#db2777", "#4d7c0f"];
const BACKGROUND = 0xf7f7f5;
const BONE_RADIUS = 0.018;
const FOLLOW_BOX_M = 3.0;
const UP = new THREE.Vector3(0, 1, 0);
const VIEW = new THREE.Vector3(0.22, 0.22, 1).normalize(); // the camera's side of the target: right, above, front
// "auto" draws clips under this rate between their frames: a 5 fps clip visibly steps, while a
// take at 24 fps and more is smooth already and is best shown as recorded.
const SMOOTH_BELOW_FPS = 15;
const ORDERS = new WeakMap(); // clip -> its points parents first, each with its parent (-1: none)

// A clip's points ordered parents before children, as [point, parent] pairs.
function treeOrder(c) {
  let order = ORDERS.get(c);
  if (order) return order;
  const parent = new Int32Array(c.n_points).fill(-1), kids = Array.from({ length: c.n_points }, () => []);
  for (const [j, q] of c.bones) {
    parent[j] = q;
    kids[q].push(j);
  }
  order = [];
  const seen = new Uint8Array(c.n_points);
  const visit = (j) => {
    const stack = [j];
    while (stack.length) {
      const k = stack.pop();
      if (seen[k]) continue;
      seen[k] = 1;
      order.push([k, seen[parent[k]] ? parent[k] : -1]); // a parent not yet placed (a cycle): treat as a root
      stack.push(...kids[k]);
    }
  };
  for (let j = 0; j < c.n_points; j++) if (parent[j] < 0) visit(j);
  for (let j = 0; j < c.n_points; j++) visit(j); // points on a cycle, if a payload had one
  ORDERS.set(c, order);
  return order;
}

// Clip c's points at the fractional frame x into `out`.  Between two frames a point without a
// parent (the root) moves in a straight line and every bone turns from one frame's direction to
// the next along the great circle (slerp), its length blended: the figure keeps its bone
// lengths, which blending positions would not (a limb swinging through would shorten).
export function pointsAt(c, x, out = new Float64Array(c.n_points * 3)) {
  const n = c.n_points * 3, p = c.positions;
  const k = Math.max(0, Math.min(Math.floor(x), c.n_frames - 1)), w = x - k;
  const a = k * n, b = a + n;
  if (w < 1e-6 || k >= c.n_frames - 1) {
    for (let q = 0; q < n; q++) out[q] = p[a + q];
    return out;
  }
  for (const [j, q] of treeOrder(c)) {
    const J = j * 3;
    if (q < 0) {
      for (let e = 0; e < 3; e++) out[J + e] = p[a + J + e] + (p[b + J + e] - p[a + J + e]) * w;
      continue;
    }
    const Q = q * 3;
    const u = [0, 1, 2].map((e) => p[a + J + e] - p[a + Q + e]), v = [0, 1, 2].map((e) => p[b + J + e] - p[b + Q + e]);
    const lu = Math.hypot(...u), lv = Math.hypot(...v);
    let d;
    const dot = lu > 1e-9 && lv > 1e-9 ? (u[0] * v[0] + u[1] * v[1] + u[2] * v[2]) / (lu * lv) : 1;
    const theta = Math.acos(Math.max(-1, Math.min(1, dot)));
    if (theta < 1e-4 || Math.PI - theta < 1e-3) d = u.map((x0, e) => x0 + (v[e] - x0) * w); // straight (or opposite): no arc to follow
    else {
      const s0 = Math.sin((1 - w) * theta) / Math.sin(theta), s1 = Math.sin(w * theta) / Math.sin(theta);
      const len = lu + (lv - lu) * w;
      d = u.map((x0, e) => (s0 * (x0 / lu) + s1 * (v[e] / lv)) * len);
    }
    for (let e = 0; e < 3; e++) out[J + e] = out[Q + e] + d[e];
  }
  return out;
}

function fmt(t) {
  return t.toFixed(2) + " s";
}

function button(label, title, cls) {
  const b = document.createElement("button");
  b.type = "button";
  b.className = cls;
  b.textContent = label;
  b.title = title;
  return b;
}

export class Player {
  constructor(element, { layout = "side", loop = true, speed = 1, controls = true, height = 420, follow = "auto", inPlace = false, interpolate = false } = {}) {
    this.element = element;
    this.layout = layout;
    this.loop = loop;
    this.speed = speed;
    this.follow = follow;
    this.inPlace = inPlace;
    this.interpolate = interpolate;
    this.time = 0;
    this.playing = false;
    this.clips = [];
    this.figures = [];
    this.listeners = [];
    this.alive = true;
    element.classList.add("animgan-player");
    if (!element.hasAttribute("tabindex")) element.tabIndex = 0; // keys: space, arrows

    this.canvas = document.createElement("canvas");
    this.canvas.style.width = "100%";
    this.canvas.style.height = height + "px";
    this.canvas.style.display = "block";
    element.appendChild(this.canvas);
    this.legend = document.createElement("div");
    this.legend.className = "player-legend";
    element.appendChild(this.legend);
    if (controls) this.buildControls();
    element.addEventListener("keydown", (e) => this.key(e));

    // preserveDrawingBuffer: a test (or a user) can read the drawn pixels back
    this.renderer = new THREE.WebGLRenderer({ canvas: this.canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(BACKGROUND);
    this.scene.fog = new THREE.Fog(BACKGROUND, 14, 40); // the grid fades out instead of ending
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8a80, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(3, 6, 4);
    this.scene.add(sun);
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.05, 500);
    this.orbit = new OrbitControls(this.camera, this.canvas);
    this.orbit.enableDamping = false;
    this.orbit.addEventListener("change", () => this.render());
    this.world = new THREE.Group();
    this.scene.add(this.world);
    this.boneGeometry = new THREE.CylinderGeometry(1, 1, 1, 10, 1); // unit: scaled per bone
    this.jointGeometry = new THREE.SphereGeometry(1, 14, 10);
    this.shadowGeometry = new THREE.CircleGeometry(1, 32);
    this.resizer = new ResizeObserver(() => this.resize());
    this.resizer.observe(this.canvas);
    this.resize();
    this.last = null;
    const tick = (now) => {
      if (!this.alive) return;
      if (this.playing && this.last !== null) this.advance(((now - this.last) / 1000) * this.speed);
      this.last = now;
      requestAnimationFrame(tick);
    };
    requestAnimationFrame(tick);
  }

  buildControls() {
    const bar = document.createElement("div");
    bar.className = "player-controls";
    this.playButton = button("Play", "play / pause (space)", "player-play");
    this.playButton.addEventListener("click", () => (this.playing ? this.pause() : this.play()));
    const back = button("\u25C0", "one frame back (\u2190)", "player-step");
    back.addEventListener("click", () => this.step(-1));
    const fwd = button("\u25B6", "one frame on (\u2192)", "player-step");
    fwd.addEventListener("click", () => this.step(1));
    this.scrub = document.createElement("input");
    this.scrub.type = "range";
    this.scrub.className = "player-scrub";
    this.scrub.min = 0;
    this.scrub.step = "any";
    this.scrub.addEventListener("input", () => this.seek(parseFloat(this.scrub.value)));
    this.speedSelect = document.createElement("select");
    this.speedSelect.className = "player-speed";
    this.speedSelect.title = "playback speed";
    for (const s of [0.1, 0.25, 0.5, 1, 2, 4]) {
      const o = document.createElement("option");
      o.value = s;
      o.textContent = s + "\u00d7";
      if (s === this.speed) o.selected = true;
      this.speedSelect.appendChild(o);
    }
    this.speedSelect.addEventListener("change", () => (this.speed = parseFloat(this.speedSelect.value)));
    const reset = button("Fit", "frame every figure over the whole clip (the view then holds still)", "player-reset");
    reset.addEventListener("click", () => this.fit());
    this.followButton = button("Follow", "the camera follows the figures as they travel", "player-follow");
    this.followButton.addEventListener("click", () => this.setFollow(!this.followOn));
    this.smoothButton = button("Smooth", "draw between frames (each bone slerped): a low-rate clip moves smoothly; off: each recorded frame held", "player-smooth");
    this.smoothButton.addEventListener("click", () => this.setInterpolate(!this.smoothing()));
    this.placeButton = button("In place", "take the travel out: each figure stays over its place", "player-inplace");
    this.placeButton.setAttribute("aria-pressed", String(this.inPlace));
    this.placeButton.addEventListener("click", () => this.setInPlace(!this.inPlace));
    this.counter = document.createElement("span");
    this.counter.className = "player-frame";
    bar.append(this.playButton, back, fwd, this.scrub, this.speedSelect, reset, this.followButton, this.placeButton);
    // only where the page offers drawing between frames: a study shows its clips one fixed way
    if (this.interpolate !== false) bar.append(this.smoothButton);
    bar.append(this.counter);
    this.element.appendChild(bar);
  }

  key(e) {
    if (e.target.tagName === "INPUT" || e.target.tagName === "SELECT") return;
    if (e.key === " ") (this.playing ? this.pause() : this.play());
    else if (e.key === "ArrowLeft") this.step(-1);
    else if (e.key === "ArrowRight") this.step(1);
    else return;
    e.preventDefault();
  }

  get duration() {
    return Math.max(0, ...this.clips.map((c) => (c.start || 0) + (c.n_frames - 1) / c.fps));
  }

  // Whether clip c is drawn between its frames.
  smooths(c) {
    return this.interpolate === true || (this.interpolate === "auto" && c.fps < SMOOTH_BELOW_FPS);
  }

  smoothing() {
    return this.clips.some((c) => !c.nearest && this.smooths(c));
  }

  // Clip i's frame at the instant tau: fractional where it is drawn between frames, else the
  // frame begun (the nearest one for a `nearest` clip); a shorter clip holds its last frame.
  frameAt(i, tau) {
    const c = this.clips[i], x = (tau - (c.start || 0)) * c.fps;
    const f = c.nearest ? Math.round(x) : this.smooths(c) ? x : Math.floor(x + 1e-6);
    return Math.min(c.n_frames - 1, Math.max(0, f));
  }

  // The instant every figure is posed at, at clock time t.  A `nearest` clip (a source take at
  // its own rate beside its 5 fps clip) and the clip it is compared with are shown at one
  // instant: the source frame's, the clip interpolated to it; or, when the clip is not drawn
  // between frames, the clip's held frame's, the source at its frame nearest that instant.
  instant(t = this.time) {
    const k = this.clips.findIndex((c) => c.nearest);
    if (k < 0 || this.clips.length < 2) return t;
    const other = this.clips[k === 0 ? 1 : 0];
    const c = this.smooths(other) ? this.clips[k] : other; // the clip whose frames set the instant
    const x = (t - (c.start || 0)) * c.fps;
    const f = Math.min(c.n_frames - 1, Math.max(0, c.nearest ? Math.round(x) : Math.floor(x + 1e-6)));
    return (c.start || 0) + f / c.fps;
  }

  // The frame of clip `i` shown at time `time` (counted whole; a shorter clip holds its last).
  frameOf(i, time = this.time) {
    return Math.floor(this.frameAt(i, this.instant(time)) + 1e-6);
  }

  // Figure i's points as drawn now, in world coordinates (x, y, z per point).
  points(i) {
    const f = this.figures[i], g = f.group.position;
    return Array.from(f.now, (v, q) => v + [g.x, g.y, g.z][q % 3]);
  }

  setLayout(layout) {
    this.layout = layout;
    const t = this.time;
    this.setClips(this.clips);
    this.seek(t);
  }

  setInterpolate(mode) {
    this.interpolate = mode;
    this.updateButtons();
    this.seek(this.time);
  }

  setFollow(on) {
    this.followOn = this.chosenFollow = !!on;
    this.updateButtons();
    this.frameCamera();
    this.render();
  }

  fit() {
    this.setFollow(false);
  }

  updateButtons() {
    if (this.followButton) this.followButton.setAttribute("aria-pressed", String(!!this.followOn));
    if (this.smoothButton) {
      this.smoothButton.setAttribute("aria-pressed", String(this.smoothing()));
      this.smoothButton.hidden = !this.clips.some((c) => !c.nearest); // a review's source alone: nothing to smooth
    }
  }

  setInPlace(on) {
    this.inPlace = !!on;
    if (this.placeButton) this.placeButton.setAttribute("aria-pressed", String(this.inPlace));
    const t = this.time;
    this.setClips(this.clips);
    this.seek(t);
  }

  // Where figure f's group stands when its root is at (x, z): its layout place, less its root's travel in place.
  offset(f, x, z) {
    if (!this.inPlace) return f.slot;
    return new THREE.Vector3(f.slot.x - x, 0, f.slot.z - z);
  }

  setClips(clips) {
    const same = clips === this.clips; // a new layout of the same clips keeps a Follow or Fit the user chose
    if (!same) this.chosenFollow = null;
    this.clips = clips;
    for (const f of this.figures) {
      this.world.remove(f.group);
      f.dispose();
    }
    this.figures = [];
    this.legend.textContent = "";
    // Side by side: each clip starts with its root over its own place on a line along x, so
    // clips that travel set off together (and overlaid ones share the first clip's start).
    const extents = clips.map((c) => this.extent(c));
    // in place, a figure needs only its own reach; travelling, its path's width too (to 2 m)
    const reach = extents.map((e) => (this.inPlace ? e.reachX : Math.min(2.0, e.maxX - e.minX)));
    const width = Math.max(1.0, ...reach) + (this.inPlace ? 0.35 : 0.7);
    this.spacing = this.layout === "side" ? width : 0;
    this.legendItems = [];
    clips.forEach((c, i) => {
      const e = extents[i];
      const shift =
        this.layout === "side"
          ? new THREE.Vector3((i - (clips.length - 1) / 2) * width - e.x0, 0, -e.z0)
          : new THREE.Vector3(-extents[0].x0, 0, -extents[0].z0);
      const style = c.style || {};
      const colour = style.colour || COLOURS[i % COLOURS.length];
      this.figures.push(this.figure(c, colour, style, shift));
      const item = document.createElement("span");
      item.className = "player-legend-item";
      const swatch = document.createElement("i");
      swatch.style.background = colour;
      const name = document.createElement("span");
      name.textContent = c.title;
      const frame = document.createElement("span");
      frame.className = "player-legend-frame";
      item.append(swatch, name, frame);
      this.legend.appendChild(item);
      this.legendItems.push(frame);
    });
    this.box = this.bounds();
    this.followOn = this.chosenFollow ?? (this.follow === true || (this.follow === "auto" && this.box.path > FOLLOW_BOX_M));
    this.updateButtons();
    this.frameCamera();
    if (this.scrub) this.scrub.max = this.duration;
    this.seek(0);
  }

  extent(c) {
    const p = c.positions, r = 3 * (c.root || 0);
    let minX = Infinity, maxX = -Infinity, maxY = 0, sx = 0, sz = 0, lo = Infinity, hi = -Infinity;
    for (let k = 0; k < p.length; k += 3) {
      minX = Math.min(minX, p[k]);
      maxX = Math.max(maxX, p[k]);
      maxY = Math.max(maxY, p[k + 1]);
      const rx = p[k] - p[Math.floor(k / (3 * c.n_points)) * 3 * c.n_points + r]; // x from its root
      lo = Math.min(lo, rx);
      hi = Math.max(hi, rx);
    }
    for (let t = 0; t < c.n_frames; t++) {
      sx += p[t * c.n_points * 3 + r];
      sz += p[t * c.n_points * 3 + r + 2];
    }
    return { minX, maxX, maxY, reachX: hi - lo, cx: sx / c.n_frames, cz: sz / c.n_frames, x0: p[r] || 0, z0: p[r + 2] || 0 };
  }

  // The box every figure's points pass through, in world coordinates (after the layout shift).
  bounds() {
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (const f of this.figures) {
      const c = f.clip, p = c.positions, r = 3 * (c.root || 0);
      for (let t = 0; t < c.n_frames; t++) {
        const base = t * c.n_points * 3;
        const s = this.offset(f, p[base + r], p[base + r + 2]), off = [s.x, s.y, s.z];
        for (let k = t * c.n_points * 3; k < (t + 1) * c.n_points * 3; k += 3)
          for (let a = 0; a < 3; a++) {
            const v = p[k + a] + off[a];
            if (v < lo[a]) lo[a] = v;
            if (v > hi[a]) hi[a] = v;
          }
      }
    }
    // how far the roots travel (the figures' own reach aside): what decides following
    let path = 0;
    for (const f of this.figures) {
      const c = f.clip, p = c.positions, r = 3 * (c.root || 0);
      let x0 = Infinity, x1 = -Infinity, z0 = Infinity, z1 = -Infinity;
      for (let t = 0; t < c.n_frames; t++) {
        const x = p[t * c.n_points * 3 + r], z = p[t * c.n_points * 3 + r + 2];
        x0 = Math.min(x0, x); x1 = Math.max(x1, x); z0 = Math.min(z0, z); z1 = Math.max(z1, z);
      }
      if (!this.inPlace) path = Math.max(path, x1 - x0, z1 - z0);
    }
    if (!this.figures.length) return { lo: [-1, 0, -1], hi: [1, 1.8, 1], sx: 2, sz: 2, path: 0 };
    return { lo, hi, sx: hi[0] - lo[0], sz: hi[2] - lo[2], path };
  }

  figure(c, colour, style, shift) {
    const group = new THREE.Group();
    group.position.copy(shift);
    const opacity = style.opacity ?? 1;
    const see = opacity < 1;
    const radius = style.radius ?? BONE_RADIUS;
    const boneMat = new THREE.MeshLambertMaterial({ color: colour, transparent: see, opacity, depthWrite: !see });
    const jointMat = new THREE.MeshLambertMaterial({ color: colour, transparent: see, opacity, depthWrite: !see });
    jointMat.color.offsetHSL(0, 0, -0.12); // joints a shade darker than the bones read as joints
    const bones = new THREE.InstancedMesh(this.boneGeometry, boneMat, Math.max(1, c.bones.length));
    const joints = new THREE.InstancedMesh(this.jointGeometry, jointMat, Math.max(1, c.n_points));
    bones.frustumCulled = joints.frustumCulled = false; // instances move: no stale bounding sphere
    const trail = new THREE.BufferGeometry();
    const tp = new Float32Array(c.n_frames * 3), r = 3 * (c.root || 0);
    for (let t = 0; t < c.n_frames; t++) {
      tp[t * 3] = c.positions[t * c.n_points * 3 + r];
      tp[t * 3 + 1] = 0.003;
      tp[t * 3 + 2] = c.positions[t * c.n_points * 3 + r + 2];
    }
    trail.setAttribute("position", new THREE.BufferAttribute(tp, 3));
    const trailMat = new THREE.LineBasicMaterial({ color: colour, transparent: true, opacity: 0.5 * opacity });
    const trailLine = new THREE.Line(trail, trailMat);
    const shadowMat = new THREE.MeshBasicMaterial({ color: 0x000000, transparent: true, opacity: 0.1 * opacity, depthWrite: false });
    const shadow = new THREE.Mesh(this.shadowGeometry, shadowMat);
    shadow.rotation.x = -Math.PI / 2;
    shadow.scale.setScalar(0.28);
    trailLine.visible = !this.inPlace; // a path that no longer moves the figure would mislead
    group.add(trailLine, shadow, bones, joints);
    this.world.add(group);
    const dispose = () => {
      trail.dispose();
      for (const m of [boneMat, jointMat, trailMat, shadowMat]) m.dispose();
      bones.dispose();
      joints.dispose();
    };
    const now = new Float64Array(c.n_points * 3); // the points as posed now (pose())
    return { group, slot: shift.clone(), bones, joints, shadow, clip: c, radius, jointRadius: radius * 1.55, now, dispose };
  }

  frameCamera() {
    const b = this.box || this.bounds();
    if (this.followOn) this.frameFollowing(b);
    else this.frameWhole(b);
    if (this.followOn) {
      this.pose(); // track() reads the posed roots
      this.track(true);
    }
  }

  // Following: far enough that the row of figures fits the view both ways; the target then
  // moves with them (track), the grid with it.
  frameFollowing(b) {
    const h = Math.max(1.8, b.hi[1]);
    const row = (this.figures.length - 1) * (this.spacing || 0) + 1.8;
    const vhalf = THREE.MathUtils.degToRad(this.camera.fov / 2);
    const hhalf = Math.atan(Math.tan(vhalf) * this.camera.aspect);
    const dist = Math.max(row / 2 / Math.tan(hhalf), (h * 0.6) / Math.tan(vhalf)) + 0.75 + 0.2;
    this.orbit.target.set(0, h * 0.48, 0);
    this.place(dist, 12);
  }

  // The whole clip: the box every figure's points pass through over all its frames (root paths
  // included), from the usual side, at the nearest distance that has all eight of its corners
  // in view.  The view is convex, so every point in the box is in view too.
  frameWhole(b) {
    const pad = 0.1; // joint spheres and a margin about the points
    const lo = [b.lo[0] - pad, Math.min(0, b.lo[1]) - pad, b.lo[2] - pad];
    const hi = [b.hi[0] + pad, Math.max(1.0, b.hi[1]) + pad, b.hi[2] + pad];
    const centre = new THREE.Vector3((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2);
    const right = new THREE.Vector3().crossVectors(UP, VIEW).normalize(); // the camera's axes as lookAt makes them
    const up = new THREE.Vector3().crossVectors(VIEW, right);
    const tanV = Math.tan(THREE.MathUtils.degToRad(this.camera.fov / 2)) * 0.94, tanH = tanV * this.camera.aspect;
    let dist = 1.5;
    const v = new THREE.Vector3();
    for (let k = 0; k < 8; k++) {
      v.set(k & 1 ? hi[0] : lo[0], k & 2 ? hi[1] : lo[1], k & 4 ? hi[2] : lo[2]).sub(centre);
      // a corner at depth dist - v.VIEW is in view when its offsets across fit within that depth's half-widths
      dist = Math.max(dist, v.dot(VIEW) + Math.max(Math.abs(v.dot(right)) / tanH, Math.abs(v.dot(up)) / tanV));
    }
    this.orbit.target.copy(centre);
    this.place(dist, Math.max(b.sx, b.sz));
  }

  // The camera `dist` from the orbit target on the VIEW side; a grid and fog that cover `span`.
  place(dist, span) {
    if (this.grid) this.scene.remove(this.grid);
    const size = Math.ceil(Math.max(6, span + 3) / 2) * 2;
    this.grid = new THREE.GridHelper(size, size * 2, 0xb4b4ae, 0xdcdcd6);
    this.grid.material.transparent = true;
    this.grid.position.set(Math.round(this.orbit.target.x), 0, Math.round(this.orbit.target.z));
    this.scene.add(this.grid);
    // the fog fades the grid's far part, never a figure: it starts behind the farthest point framed
    this.scene.fog.near = dist + span / 2 + 2;
    this.scene.fog.far = this.scene.fog.near + 26;
    this.camera.far = Math.max(500, this.scene.fog.far + 10);
    this.camera.updateProjectionMatrix();
    this.camera.position.copy(this.orbit.target).addScaledVector(VIEW, dist);
    this.orbit.update();
  }

  // Keep the orbit target over the figures' mean root (the camera keeps its offset from it).
  track(jump = false) {
    if (!this.figures.length) return;
    let x = 0, z = 0;
    this.figures.forEach((f) => {
      const r = 3 * (f.clip.root || 0);
      x += f.now[r] + f.group.position.x;
      z += f.now[r + 2] + f.group.position.z;
    });
    x /= this.figures.length;
    z /= this.figures.length;
    const dx = x - this.orbit.target.x, dz = z - this.orbit.target.z;
    const k = jump ? 1 : 0.25; // eased: a 5 fps clip does not jerk the view
    this.orbit.target.x += dx * k;
    this.orbit.target.z += dz * k;
    this.camera.position.x += dx * k;
    this.camera.position.z += dz * k;
    if (this.grid) this.grid.position.set(Math.round(this.orbit.target.x), 0, Math.round(this.orbit.target.z));
    this.orbit.update();
  }

  pose() {
    const m = new THREE.Matrix4(), q = new THREE.Quaternion(), s = new THREE.Vector3();
    const a = new THREE.Vector3(), b = new THREE.Vector3(), mid = new THREE.Vector3(), dir = new THREE.Vector3();
    const tau = this.instant();
    this.figures.forEach((f, i) => {
      const c = f.clip;
      const p = pointsAt(c, this.frameAt(i, tau), f.now);
      c.bones.forEach(([j, k], n) => {
        a.set(p[j * 3], p[j * 3 + 1], p[j * 3 + 2]);
        b.set(p[k * 3], p[k * 3 + 1], p[k * 3 + 2]);
        dir.subVectors(a, b);
        const len = dir.length();
        q.setFromUnitVectors(UP, len > 1e-9 ? dir.divideScalar(len) : UP);
        mid.addVectors(a, b).multiplyScalar(0.5);
        s.set(f.radius, Math.max(len, 1e-6), f.radius);
        f.bones.setMatrixAt(n, m.compose(mid, q, s));
      });
      f.bones.instanceMatrix.needsUpdate = true;
      q.identity();
      s.setScalar(f.jointRadius);
      for (let j = 0; j < c.n_points; j++) {
        a.set(p[j * 3], p[j * 3 + 1], p[j * 3 + 2]);
        f.joints.setMatrixAt(j, m.compose(a, q, s));
      }
      f.joints.instanceMatrix.needsUpdate = true;
      const r = 3 * (c.root || 0);
      f.shadow.position.set(p[r], 0.002, p[r + 2]);
      if (this.inPlace) f.group.position.copy(this.offset(f, p[r], p[r + 2]));
    });
  }

  advance(dt) {
    let t = this.time + dt;
    const d = this.duration;
    if (t > d) {
      if (this.loop && d > 0) t = t % d;
      else {
        t = d;
        this.pause();
      }
    }
    // Between frames nothing moves unless drawn between them: a held 5 fps clip is drawn 5 times
    // a second, not at the display's rate (WebGL on the CPU, as in a headless browser, is slow).
    // The follow camera glides.
    const now = this.instant(), then = this.instant(t);
    if (!this.followOn && this.clips.every((c, i) => this.frameAt(i, then) === this.frameAt(i, now))) {
      this.time = t;
      if (this.scrub) this.scrub.value = t;
      return;
    }
    this.seek(t);
  }

  // Move by whole frames of the first clip (the one the counter counts).
  step(frames) {
    if (!this.clips.length) return;
    this.pause();
    const c = this.clips[0];
    const f = Math.min(c.n_frames - 1, Math.max(0, this.frameOf(0) + frames));
    this.seek(f / c.fps + 1e-4);
  }

  seek(t) {
    this.time = Math.max(0, Math.min(t, this.duration));
    this.pose();
    if (this.followOn) this.track(!this.playing);
    if (this.scrub) this.scrub.value = this.time;
    if (this.counter && this.clips.length) {
      const c = this.clips[0];
      this.counter.textContent = `frame ${this.frameOf(0) + 1} / ${c.n_frames} \u00b7 ${fmt(this.time)}`;
      this.counter.title = `${fmt(this.time)} of ${fmt(this.duration)}`;
    }
    (this.legendItems || []).forEach((el, i) => {
      const c = this.clips[i];
      el.textContent = `${this.frameOf(i) + 1}/${c.n_frames} @ ${+c.fps.toFixed(2)} fps`;
    });
    this.render();
    for (const fn of this.listeners) fn(this.time);
  }

  onTime(fn) {
    this.listeners.push(fn);
  }

  play() {
    if (this.time >= this.duration && !this.loop) this.seek(0);
    this.playing = true;
    this.last = null;
    if (this.playButton) this.playButton.textContent = "Pause";
    this.element.classList.add("playing");
  }

  pause() {
    this.playing = false;
    if (this.playButton) this.playButton.textContent = "Play";
    this.element.classList.remove("playing");
  }

  resize() {
    const w = this.canvas.clientWidth || 640, h = this.canvas.clientHeight || 420;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() {
    if (this.renderer) this.renderer.render(this.scene, this.camera);
  }

  dispose() {
    this.alive = false;
    this.pause();
    this.resizer.disconnect();
    for (const f of this.figures) f.dispose();
    this.renderer.dispose();
    this.element.textContent = "";
  }
}
