// The 3D motion player shared by the viewer and the study pages: stick figures (bones, joints),
// a floor grid, each clip's root trail, an orbit/zoom camera, play/pause, scrub, speed and a
// frame counter.  Several clips play side by side (or overlaid) on one clock, each at its own
// frame rate, so a source take at 120 fps and its 5 fps canonical clip stay in step.
//
// A clip is the JSON that animgan.web.clips.payload() writes:
//   {title, fps, n_frames, n_points, bones: [[point, parent point], ...], positions: [T*n_points*3]}
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const COLOURS = [0x2b6cb0, 0xc53030, 0x2f855a, 0xb7791f, 0x6b46c1, 0x00838f];

function fmt(t) {
  return t.toFixed(2) + " s";
}

export class Player {
  constructor(element, { layout = "side", loop = true, speed = 1, controls = true, height = 420 } = {}) {
    this.element = element;
    this.layout = layout;
    this.loop = loop;
    this.speed = speed;
    this.time = 0;
    this.playing = false;
    this.clips = [];
    this.figures = [];
    this.listeners = [];
    element.classList.add("animgan-player");

    this.canvas = document.createElement("canvas");
    this.canvas.style.width = "100%";
    this.canvas.style.height = height + "px";
    this.canvas.style.display = "block";
    element.appendChild(this.canvas);
    this.legend = document.createElement("div");
    this.legend.className = "player-legend";
    element.appendChild(this.legend);
    if (controls) this.buildControls();

    // preserveDrawingBuffer: a test (or a user) can read the drawn pixels back
    this.renderer = new THREE.WebGLRenderer({ canvas: this.canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0xf7f7f5);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x888888, 2.5));
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.05, 500);
    this.orbit = new OrbitControls(this.camera, this.canvas);
    this.orbit.addEventListener("change", () => this.render());
    this.world = new THREE.Group();
    this.scene.add(this.world);
    new ResizeObserver(() => this.resize()).observe(this.canvas);
    this.resize();
    this.last = null;
    const tick = (now) => {
      if (this.playing && this.last !== null) this.advance(((now - this.last) / 1000) * this.speed);
      this.last = now;
      requestAnimationFrame(tick);
    };
    requestAnimationFrame(tick);
  }

  buildControls() {
    const bar = document.createElement("div");
    bar.className = "player-controls";
    this.playButton = document.createElement("button");
    this.playButton.type = "button";
    this.playButton.className = "player-play";
    this.playButton.textContent = "Play";
    this.playButton.addEventListener("click", () => (this.playing ? this.pause() : this.play()));
    this.scrub = document.createElement("input");
    this.scrub.type = "range";
    this.scrub.className = "player-scrub";
    this.scrub.min = 0;
    this.scrub.step = "any";
    this.scrub.addEventListener("input", () => this.seek(parseFloat(this.scrub.value)));
    this.speedSelect = document.createElement("select");
    this.speedSelect.className = "player-speed";
    for (const s of [0.25, 0.5, 1, 2, 4]) {
      const o = document.createElement("option");
      o.value = s;
      o.textContent = s + "x";
      if (s === this.speed) o.selected = true;
      this.speedSelect.appendChild(o);
    }
    this.speedSelect.addEventListener("change", () => (this.speed = parseFloat(this.speedSelect.value)));
    this.counter = document.createElement("span");
    this.counter.className = "player-frame";
    bar.append(this.playButton, this.scrub, this.speedSelect, this.counter);
    this.element.appendChild(bar);
  }

  get duration() {
    return Math.max(0, ...this.clips.map((c) => (c.n_frames - 1) / c.fps));
  }

  // The frame of clip `i` shown at the current time (a shorter clip holds its last frame).
  frameOf(i, time = this.time) {
    const c = this.clips[i];
    return Math.min(c.n_frames - 1, Math.max(0, Math.floor(time * c.fps + 1e-6)));
  }

  setClips(clips) {
    this.clips = clips;
    for (const f of this.figures) this.world.remove(f.group);
    this.figures = [];
    this.legend.textContent = "";
    // Side by side: each clip is centred on its own mean root (x, z), then laid out along x.
    const extents = clips.map((c) => this.extent(c));
    const width = Math.max(1.0, ...extents.map((e) => e.maxX - e.minX)) + 0.6;
    clips.forEach((c, i) => {
      const e = extents[i];
      const shift =
        this.layout === "side"
          ? new THREE.Vector3((i - (clips.length - 1) / 2) * width - e.cx, 0, -e.cz)
          : new THREE.Vector3(-extents[0].cx, 0, -extents[0].cz);
      this.figures.push(this.figure(c, COLOURS[i % COLOURS.length], shift));
      const item = document.createElement("span");
      item.className = "player-legend-item";
      item.style.color = "#" + COLOURS[i % COLOURS.length].toString(16).padStart(6, "0");
      item.textContent = "\u25A0 " + c.title;
      this.legend.appendChild(item);
    });
    this.frameCamera(clips.length ? width * clips.length : 2, extents);
    if (this.scrub) this.scrub.max = this.duration;
    this.seek(0);
  }

  extent(c) {
    const p = c.positions;
    let minX = Infinity, maxX = -Infinity, maxY = 0, sx = 0, sz = 0;
    for (let k = 0; k < p.length; k += 3) {
      minX = Math.min(minX, p[k]);
      maxX = Math.max(maxX, p[k]);
      maxY = Math.max(maxY, p[k + 1]);
    }
    for (let t = 0; t < c.n_frames; t++) {
      sx += p[t * c.n_points * 3];
      sz += p[t * c.n_points * 3 + 2];
    }
    return { minX, maxX, maxY, cx: sx / c.n_frames, cz: sz / c.n_frames };
  }

  figure(c, colour, shift) {
    const group = new THREE.Group();
    group.position.copy(shift);
    const bones = new THREE.BufferGeometry();
    bones.setAttribute("position", new THREE.BufferAttribute(new Float32Array(c.bones.length * 6), 3));
    const lines = new THREE.LineSegments(bones, new THREE.LineBasicMaterial({ color: colour, linewidth: 2 }));
    const joints = new THREE.InstancedMesh(
      new THREE.SphereGeometry(0.025, 10, 8),
      new THREE.MeshLambertMaterial({ color: colour }),
      c.n_points
    );
    const trail = new THREE.BufferGeometry();
    const tp = new Float32Array(c.n_frames * 3);
    for (let t = 0; t < c.n_frames; t++) {
      tp[t * 3] = c.positions[t * c.n_points * 3];
      tp[t * 3 + 1] = 0.002;
      tp[t * 3 + 2] = c.positions[t * c.n_points * 3 + 2];
    }
    trail.setAttribute("position", new THREE.BufferAttribute(tp, 3));
    const trailLine = new THREE.Line(trail, new THREE.LineBasicMaterial({ color: colour, transparent: true, opacity: 0.45 }));
    group.add(lines, joints, trailLine);
    this.world.add(group);
    return { group, bones, joints, clip: c };
  }

  frameCamera(span, extents) {
    if (this.grid) this.scene.remove(this.grid);
    const size = Math.ceil(Math.max(4, span + 1.5) / 2) * 2;
    this.grid = new THREE.GridHelper(size, size * 2, 0xb0b0b0, 0xdedede);
    this.scene.add(this.grid);
    const h = Math.max(1.8, ...extents.map((e) => e.maxY));
    const d = Math.max(span * 0.85, h * 1.5) + 0.6;
    this.orbit.target.set(0, h * 0.45, 0);
    this.camera.position.set(d * 0.35, h * 0.75, d);
    this.orbit.update();
  }

  pose() {
    this.figures.forEach((f, i) => {
      const c = f.clip;
      const base = this.frameOf(i) * c.n_points * 3;
      const p = c.positions;
      const a = f.bones.attributes.position.array;
      c.bones.forEach(([j, q], b) => {
        for (let k = 0; k < 3; k++) {
          a[b * 6 + k] = p[base + j * 3 + k];
          a[b * 6 + 3 + k] = p[base + q * 3 + k];
        }
      });
      f.bones.attributes.position.needsUpdate = true;
      const m = new THREE.Matrix4();
      for (let j = 0; j < c.n_points; j++) {
        m.makeTranslation(p[base + j * 3], p[base + j * 3 + 1], p[base + j * 3 + 2]);
        f.joints.setMatrixAt(j, m);
      }
      f.joints.instanceMatrix.needsUpdate = true;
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
    this.seek(t);
  }

  seek(t) {
    this.time = Math.max(0, Math.min(t, this.duration));
    this.pose();
    if (this.scrub) this.scrub.value = this.time;
    if (this.counter && this.clips.length) {
      const c = this.clips[0];
      this.counter.textContent = `frame ${this.frameOf(0) + 1} / ${c.n_frames} \u00b7 ${fmt(this.time)} / ${fmt(this.duration)}`;
    }
    this.render();
    for (const fn of this.listeners) fn(this.time);
  }

  onTime(fn) {
    this.listeners.push(fn);
  }

  play() {
    this.playing = true;
    this.last = null;
    if (this.playButton) this.playButton.textContent = "Pause";
  }

  pause() {
    this.playing = false;
    if (this.playButton) this.playButton.textContent = "Play";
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
}
