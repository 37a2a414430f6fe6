// pedigree episode viewer: reads the episode embedded in the page
// (<script type="application/json" id="episode">), draws one viewport per
// episode side by side, and plays them in sync under one slider.
import * as THREE from 'three';
import { loadEpisodeDoc } from './episode.js';
import { Heightfield, terrainChunks, terrainMaterial } from './terrain.js';
import { EpisodeView } from './view.js';

const SPEEDS = [0.25, 0.5, 1, 2, 4];

function showError(err) {
  const box = document.getElementById('error') || document.body.appendChild(document.createElement('pre'));
  box.id = 'error';
  box.hidden = false;
  box.textContent = `The episode viewer could not start.\n\n${err && err.message ? err.message : err}`;
}

function readEmbedded() {
  const node = document.getElementById('episode');
  if (!node) throw new Error('no <script id="episode"> element in the page');
  const text = node.textContent.trim();
  if (!text.startsWith('{')) throw new Error('the page holds no episode data (was the template filled in?)');
  return JSON.parse(text);
}

/** Returns null without WebGL 2, else {software} (a CPU rasteriser such as SwiftShader or llvmpipe). */
function probeWebgl() {
  try {
    const gl = document.createElement('canvas').getContext('webgl2');
    if (!gl) return null;
    const ext = gl.getExtension('WEBGL_debug_renderer_info');
    const name = String(gl.getParameter(ext ? ext.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
    const lose = gl.getExtension('WEBGL_lose_context');
    if (lose) lose.loseContext();
    return { renderer: name, software: /swiftshader|llvmpipe|softpipe|software/i.test(name) };
  } catch (e) {
    return null;
  }
}

class Player {
  constructor(doc, timings, gpu) {
    this.doc = doc;
    this.timings = timings || {};
    this.dt = doc.dt;
    this.N = doc.episodes[0].frames;
    this.playing = false;
    this.speed = 1;
    this.loop = true;
    this.time = 0; // seconds into the recording
    this.frame = 0;
    this.renderedFrame = -1;
    this.ready = false;
    this.dirty = true;
    this.snap = true;
    this.last = null;

    document.title = doc.title ? `${doc.title} — pedigree viewer` : 'pedigree viewer';
    const titleEl = document.getElementById('title');
    if (titleEl) titleEl.textContent = doc.title || '';
    // Shapes drawn as markers are said on the page, not only in the console.
    const warnEl = document.getElementById('warnings');
    if (warnEl && doc.warnings.length) {
      warnEl.hidden = false;
      warnEl.textContent = `⚠ ${doc.warnings.length} shape(s) drawn as markers`;
      warnEl.title = doc.warnings.join('\n');
    }

    this.stage = document.getElementById('stage');
    this.views_el = document.getElementById('views');
    // MSAA costs a software rasteriser (headless Chromium) about a fifth of each frame
    this.renderer = new THREE.WebGLRenderer({ antialias: !(gpu && gpu.software), powerPreference: 'high-performance' });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.shadowMap.enabled = true;
    this.renderer.shadowMap.type = THREE.PCFShadowMap;
    this.renderer.setScissorTest(true);
    this.renderer.domElement.id = 'gl';
    this.stage.prepend(this.renderer.domElement);

    const hf = (this.hf = new Heightfield(doc.terrain));
    const terrainGeo = terrainChunks(hf);
    const terrainMat = terrainMaterial();
    this.views = doc.episodes.map(
      (ep, index) => new EpisodeView({ doc, ep, index, hf, terrainGeo, terrainMat, container: this.views_el }),
    );
    for (const v of this.views) v.controls.addEventListener('change', () => { this.dirty = true; });
    // the panels' header folds them all; the cameras re-centre on what is left
    new MutationObserver(() => { this.dirty = true; }).observe(document.body, { attributes: true, attributeFilter: ['class'] });

    this.bindControls();
    this.buildMarks();
    this.resize();
    new ResizeObserver(() => this.resize()).observe(this.stage);
    window.addEventListener('resize', () => this.resize());
    // no catching up on the time spent in a background tab
    document.addEventListener('visibilitychange', () => { this.last = null; });
    this.applyFrame(0, true);
    requestAnimationFrame((t) => this.tick(t));
  }

  // ---- controls

  bindControls() {
    const $ = (id) => document.getElementById(id);
    this.playBtn = $('play');
    this.slider = $('time');
    this.readout = $('readout');
    this.speedSel = $('speed');
    this.loopBox = $('loop');
    this.followBox = $('follow');

    this.slider.min = '0';
    this.slider.max = String(this.N - 1);
    this.slider.step = '1';
    this.slider.value = '0';
    const seek = () => this.setFrame(Number(this.slider.value));
    this.slider.addEventListener('input', seek);
    this.slider.addEventListener('change', seek);

    this.speedSel.innerHTML = '';
    for (const s of SPEEDS) {
      const o = document.createElement('option');
      o.value = String(s);
      o.textContent = `${s}×`;
      if (s === 1) o.selected = true;
      this.speedSel.append(o);
    }
    this.speedSel.addEventListener('change', () => {
      this.speed = Number(this.speedSel.value);
      this.speedSel.blur();
    });

    this.playBtn.addEventListener('click', () => {
      this.toggle();
      this.playBtn.blur();
    });
    this.loopBox.checked = this.loop;
    this.loopBox.addEventListener('change', () => { this.loop = this.loopBox.checked; });
    this.followBox.checked = true;
    this.followBox.addEventListener('change', () => {
      for (const v of this.views) v.follow = this.followBox.checked;
      this.dirty = true;
    });

    window.addEventListener('keydown', (e) => {
      const tag = e.target && e.target.tagName;
      if (tag === 'SELECT' || tag === 'TEXTAREA' || (tag === 'INPUT' && e.target.type === 'text')) return;
      if (e.code === 'Space' || e.key === ' ') {
        e.preventDefault();
        this.toggle();
      } else if (tag !== 'INPUT' && (e.key === 'ArrowRight' || e.key === 'ArrowLeft')) {
        e.preventDefault();
        this.pause();
        const step = (e.shiftKey ? 10 : 1) * (e.key === 'ArrowRight' ? 1 : -1);
        this.setFrame(this.frame + step);
      } else if (tag !== 'INPUT' && e.key === 'Home') {
        this.setFrame(0);
      } else if (tag !== 'INPUT' && e.key === 'End') {
        this.setFrame(this.N - 1);
      }
    });
  }

  /** Ticks under the slider: fetches (yellow) and resets (white), one row per episode. */
  buildMarks() {
    const marks = document.getElementById('marks');
    if (!marks) return;
    marks.innerHTML = '';
    const span = Math.max(this.N - 1, 1);
    this.doc.episodes.forEach((ep) => {
      const row = document.createElement('div');
      row.className = 'mark-row';
      const add = (f, cls) => {
        if (!(f >= 0 && f < this.N) || (cls === 'reset' && f === 0)) return;
        const m = document.createElement('span');
        m.className = `mark ${cls}`;
        m.style.left = `${(100 * f) / span}%`;
        row.append(m);
      };
      ep.resets.forEach((f) => add(f, 'reset'));
      ep.fetches.forEach((f) => add(f, 'fetch'));
      marks.append(row);
    });
  }

  updateReadout() {
    const f = this.frame;
    const tot = (this.N - 1) * this.dt;
    this.readout.textContent = `frame ${f} / ${this.N - 1}  ·  t ${(f * this.dt).toFixed(2)} / ${tot.toFixed(2)} s`;
    this.playBtn.textContent = this.playing ? '❚❚ pause' : '▶ play';
    this.playBtn.setAttribute('aria-pressed', String(this.playing));
  }

  // ---- playback

  play() {
    if (this.frame >= this.N - 1) this.setFrame(0);
    this.playing = true;
    this.last = null;
    this.updateReadout();
  }

  pause() {
    this.playing = false;
    this.updateReadout();
  }

  toggle() {
    if (this.playing) this.pause();
    else this.play();
  }

  /** Jumps to frame i (clamped); the cameras snap to the robots. */
  setFrame(i) {
    const f = Math.min(Math.max(Math.round(Number(i) || 0), 0), this.N - 1);
    this.time = f * this.dt;
    this.applyFrame(f, true);
  }

  applyFrame(f, snap) {
    if (snap) this.snap = true;
    if (f === this.frame && this.renderedFrame !== -1 && !snap) return;
    this.frame = f;
    for (const v of this.views) v.setFrame(f);
    if (Number(this.slider.value) !== f) this.slider.value = String(f);
    this.updateReadout();
    this.dirty = true;
  }

  tick(now) {
    requestAnimationFrame((t) => this.tick(t));
    // real seconds since the last tick; slow (software) renderers skip frames to keep time
    const realDt = this.last === null ? 0 : Math.min((now - this.last) / 1000, 1.0);
    this.last = now;

    if (this.playing) {
      const end = (this.N - 1) * this.dt;
      this.time += realDt * this.speed;
      let wrapped = false;
      if (this.time > end + 1e-9) {
        if (this.loop && this.N > 1) {
          this.time = 0;
          wrapped = true;
        } else {
          this.time = end;
          this.playing = false;
        }
      }
      const f = Math.min(Math.floor(this.time / this.dt + 1e-6), this.N - 1);
      if (f !== this.frame || wrapped) this.applyFrame(f, wrapped);
      if (!this.playing) this.updateReadout();
    }

    for (const v of this.views) if (v.followBase(realDt, this.snap)) this.dirty = true;
    this.snap = false;

    // ready one animation frame after the first render, once that frame is out
    if (this.renderedFrame !== -1 && !this.ready) {
      this.timings.ready = performance.now();
      this.ready = true;
      document.body.classList.add('ready');
    }
    if (this.dirty) {
      this.render();
      this.dirty = false;
      this.renderedFrame = this.frame;
      if (!this.timings.firstRender) this.timings.firstRender = performance.now();
    }
  }

  resize() {
    const w = this.stage.clientWidth, h = this.stage.clientHeight;
    if (w === 0 || h === 0) return;
    this.renderer.setSize(w, h, false);
    const c = this.renderer.domElement;
    c.style.width = `${w}px`;
    c.style.height = `${h}px`;
    this.dirty = true;
  }

  render() {
    const r = this.renderer;
    const canvasRect = r.domElement.getBoundingClientRect();
    for (const v of this.views) {
      const { x, w, h, bottom } = v.rect(canvasRect);
      if (w <= 0 || h <= 0) continue;
      v.fitCamera(w, h);
      // WebGL's viewport origin is the bottom-left corner
      r.setViewport(x, bottom, w, h);
      r.setScissor(x, bottom, w, h);
      r.render(v.scene, v.camera);
    }
  }
}

function main() {
  let player;
  const api = {
    get ready() { return !!(player && player.ready); },
    get frame() { return player ? player.frame : 0; },
    get renderedFrame() { return player ? player.renderedFrame : -1; },
    get frames() { return player ? player.N : 0; },
    get episodes() { return player ? player.views.length : 0; },
    get playing() { return !!(player && player.playing); },
    get warnings() { return player ? player.doc.warnings : []; },
    get speed() { return player ? player.speed : 1; },
    error: null,
    timings: { start: performance.now() }, // ms since navigation: start, parsed, built, firstRender, ready
    setFrame(i) { if (player) player.setFrame(i); },
    play() { if (player) player.play(); },
    pause() { if (player) player.pause(); },
  };
  window.pedigreeViewer = api;
  try {
    const gpu = probeWebgl();
    if (!gpu) throw new Error('this browser offers no WebGL 2 (enable hardware acceleration, or software WebGL)');
    api.renderer = gpu.renderer;
    const doc = loadEpisodeDoc(readEmbedded());
    api.timings.parsed = performance.now();
    player = new Player(doc, api.timings, gpu);
    api.timings.built = performance.now();
    api.player = player;
    const params = new URLSearchParams(window.location.search);
    if (params.get('paused') === null) player.play();
  } catch (err) {
    api.error = String(err && err.message ? err.message : err);
    showError(err);
    console.error(err);
  }
}

if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', main);
else main();
