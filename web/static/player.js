// The 3D motion player shared by the viewer and the study pages: figures with solid bones and
// joints, a floor grid, each clip's root trail, an orbit/zoom camera, play/pause, frame steps,
// scrub, speed and a frame counter.  Several clips play side by side (or overlaid) on one clock,
// each at its own frame rate, so a source take at 120 fps and its 5 fps canonical clip stay in step.
//
// A clip is the JSON that animgan.web.clips.payload() writes:
//   {title, fps, n_frames, n_points, bones: [[point, parent point], ...], positions: [T*n_points*3]}
// and may carry `style: {colour: "#rrggbb", opacity: 0..1, radius: metres}` (an overlaid source
// drawn thinner and see-through, say), `start` (seconds on the player's clock of its first
// frame) and `nearest` (show the frame nearest the clock, not the last one begun).
//
// API: new Player(element, {layout: "side"|"overlay", loop, speed, controls, height, follow, inPlace});
// setClips([clip, ...]), setLayout(layout), setInPlace(on), play(), pause(), seek(seconds),
// step(frames), duration, frameOf(i), onTime(fn), dispose().  `follow` ("auto", true, false): the
// camera keeps the figures in view as they travel ("auto": when their paths leave a 3 m box).
// `inPlace`: each figure's root stays over its place (the travel taken out), so clips whose paths
// part can still be compared stride by stride.
// Over 400 lines: one class, the page API both the viewer and the study pages rely on.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const COLOURS = ["#2563eb", "#dc2626", "#16a34a", "#d97706", "#7c3aed", "#0891b2", "#db2777", "#4d7c0f"];
const BACKGROUND = 0xf7f7f5;
const BONE_RADIUS = 0.018;
const FOLLOW_BOX_M = 3.0;
const UP = new THREE.Vector3(0, 1, 0);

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
  constructor(element, { layout = "side", loop = true, speed = 1, controls = true, height = 420, follow = "auto", inPlace = false } = {}) {
    this.element = element;
    this.layout = layout;
    this.loop = loop;
    this.speed = speed;
    this.follow = follow;
    this.inPlace = inPlace;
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
    const reset = button("Fit", "frame the figures again", "player-reset");
    reset.addEventListener("click", () => this.frameCamera());
    this.placeButton = button("In place", "take the travel out: each figure stays over its place", "player-inplace");
    this.placeButton.setAttribute("aria-pressed", String(this.inPlace));
    this.placeButton.addEventListener("click", () => this.setInPlace(!this.inPlace));
    this.counter = document.createElement("span");
    this.counter.className = "player-frame";
    bar.append(this.playButton, back, fwd, this.scrub, this.speedSelect, reset, this.placeButton, this.counter);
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

  // The frame of clip `i` shown at the current time (a shorter clip holds its last frame).  A
  // clip may start later (`start`, seconds) and show its nearest frame (`nearest`: a source
  // take at its own rate beside a 5 fps clip shows the instant the clip's frame stands for).
  frameOf(i, time = this.time) {
    const c = this.clips[i];
    const x = (time - (c.start || 0)) * c.fps;
    return Math.min(c.n_frames - 1, Math.max(0, c.nearest ? Math.round(x) : Math.floor(x + 1e-6)));
  }

  setLayout(layout) {
    this.layout = layout;
    const t = this.time;
    this.setClips(this.clips);
    this.seek(t);
  }

  setInPlace(on) {
    this.inPlace = !!on;
    if (this.placeButton) this.placeButton.setAttribute("aria-pressed", String(this.inPlace));
    const t = this.time;
    this.setClips(this.clips);
    this.seek(t);
  }

  // Where figure f's group stands at frame t: its layout place, less its root's travel in place.
  offset(f, t) {
    if (!this.inPlace) return f.slot;
    const c = f.clip, base = t * c.n_points * 3;
    return new THREE.Vector3(f.slot.x - c.positions[base], 0, f.slot.z - c.positions[base + 2]);
  }

  setClips(clips) {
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
    this.followOn = this.follow === true || (this.follow === "auto" && this.box.path > FOLLOW_BOX_M);
    this.frameCamera();
    if (this.scrub) this.scrub.max = this.duration;
    this.seek(0);
  }

  extent(c) {
    const p = c.positions;
    let minX = Infinity, maxX = -Infinity, maxY = 0, sx = 0, sz = 0, lo = Infinity, hi = -Infinity;
    for (let k = 0; k < p.length; k += 3) {
      minX = Math.min(minX, p[k]);
      maxX = Math.max(maxX, p[k]);
      maxY = Math.max(maxY, p[k + 1]);
      const rx = p[k] - p[Math.floor(k / (3 * c.n_points)) * 3 * c.n_points]; // x from its root
      lo = Math.min(lo, rx);
      hi = Math.max(hi, rx);
    }
    for (let t = 0; t < c.n_frames; t++) {
      sx += p[t * c.n_points * 3];
      sz += p[t * c.n_points * 3 + 2];
    }
    return { minX, maxX, maxY, reachX: hi - lo, cx: sx / c.n_frames, cz: sz / c.n_frames, x0: p[0] || 0, z0: p[2] || 0 };
  }

  // The box every figure's points pass through, in world coordinates (after the layout shift).
  bounds() {
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (const f of this.figures) {
      const c = f.clip, p = c.positions;
      for (let t = 0; t < c.n_frames; t++) {
        const s = this.offset(f, t), off = [s.x, s.y, s.z];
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
      const c = f.clip, p = c.positions;
      let x0 = Infinity, x1 = -Infinity, z0 = Infinity, z1 = -Infinity;
      for (let t = 0; t < c.n_frames; t++) {
        const x = p[t * c.n_points * 3], z = p[t * c.n_points * 3 + 2];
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
    const tp = new Float32Array(c.n_frames * 3);
    for (let t = 0; t < c.n_frames; t++) {
      tp[t * 3] = c.positions[t * c.n_points * 3];
      tp[t * 3 + 1] = 0.003;
      tp[t * 3 + 2] = c.positions[t * c.n_points * 3 + 2];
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
    return { group, slot: shift.clone(), bones, joints, shadow, clip: c, radius, jointRadius: radius * 1.55, dispose };
  }

  frameCamera() {
    const b = this.box || this.bounds();
    if (this.grid) this.scene.remove(this.grid);
    const span = this.followOn ? 12 : Math.max(b.sx, b.sz);
    const size = Math.ceil(Math.max(6, span + 3) / 2) * 2;
    this.grid = new THREE.GridHelper(size, size * 2, 0xb4b4ae, 0xdcdcd6);
    this.grid.material.transparent = true;
    this.scene.add(this.grid);
    const h = Math.max(1.8, b.hi[1]);
    // Far enough that the box (or, following, the row of figures) fits the view both ways, seen
    // slightly from the right and above; the box's depth moves its front nearer.
    const row = (this.figures.length - 1) * (this.spacing || 0) + 1.8;
    const w = this.followOn ? row : Math.max(b.sx, 1.6), depth = this.followOn ? 1.5 : b.sz;
    const vhalf = THREE.MathUtils.degToRad(this.camera.fov / 2);
    const hhalf = Math.atan(Math.tan(vhalf) * this.camera.aspect);
    const dist = Math.max(w / 2 / Math.tan(hhalf), (h * 0.6) / Math.tan(vhalf)) + depth / 2 + 0.2;
    const cx = this.followOn ? 0 : (b.lo[0] + b.hi[0]) / 2, cz = this.followOn ? 0 : (b.lo[2] + b.hi[2]) / 2;
    this.orbit.target.set(cx, h * 0.48, cz);
    this.camera.position.copy(this.orbit.target).addScaledVector(new THREE.Vector3(0.22, 0.22, 1).normalize(), dist);
    this.orbit.update();
    if (this.followOn) this.track(true);
  }

  // Keep the orbit target over the figures' mean root (the camera keeps its offset from it).
  track(jump = false) {
    if (!this.figures.length) return;
    let x = 0, z = 0;
    this.figures.forEach((f, i) => {
      const base = this.frameOf(i) * f.clip.n_points * 3;
      x += f.clip.positions[base] + f.group.position.x;
      z += f.clip.positions[base + 2] + f.group.position.z;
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
    this.figures.forEach((f, i) => {
      const c = f.clip;
      const base = this.frameOf(i) * c.n_points * 3;
      const p = c.positions;
      c.bones.forEach(([j, k], n) => {
        a.set(p[base + j * 3], p[base + j * 3 + 1], p[base + j * 3 + 2]);
        b.set(p[base + k * 3], p[base + k * 3 + 1], p[base + k * 3 + 2]);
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
        a.set(p[base + j * 3], p[base + j * 3 + 1], p[base + j * 3 + 2]);
        f.joints.setMatrixAt(j, m.compose(a, q, s));
      }
      f.joints.instanceMatrix.needsUpdate = true;
      f.shadow.position.set(p[base], 0.002, p[base + 2]);
      if (this.inPlace) f.group.position.copy(this.offset(f, this.frameOf(i)));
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
    // Between frames nothing moves: a 5 fps clip is drawn 5 times a second, not at the display's
    // rate (WebGL on the CPU, as in a headless browser, is slow).  The follow camera glides.
    if (!this.followOn && this.clips.every((c, i) => this.frameOf(i, t) === this.frameOf(i))) {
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
