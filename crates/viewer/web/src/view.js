// One viewport per episode: its scene (shared terrain geometry, its own robot,
// treat, ring and trail), its camera following its base, and its HUD panel.
import * as THREE from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
import { Robot } from './robot.js';
import { terrainObject } from './terrain.js';

const TREAT_COLOR = '#ffd21f';
const TRAIL_COLOR = '#1ad4f2';
const RING_COLOR = '#f2f6fa';
const SKY = '#dde7ee';
const TRAIL_SECONDS = 4;
const RING_SEGMENTS = 192;
const RING_WIDTH = 0.035;
const TREAT_RADIUS = 0.06;
const FOLLOW_TAU = 0.18; // s, time constant of the camera's pursuit of the base
const SNAP_DISTANCE = 1.5; // m; farther jumps (resets, seeks) snap the camera

function el(tag, cls, text) {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text;
  return e;
}

// null stands for a non-finite number (serde_json writes NaN and ±inf as null)
function fmt(x) {
  if (typeof x !== 'number' || !Number.isFinite(x)) return '—';
  const a = Math.abs(x);
  if (a !== 0 && (a < 1e-3 || a >= 1e4)) return x.toExponential(2);
  return x.toFixed(a >= 100 ? 1 : a >= 10 ? 2 : 4);
}

export class EpisodeView {
  constructor({ doc, ep, index, hf, terrainGeo, terrainMat, container }) {
    this.doc = doc;
    this.ep = ep;
    this.index = index;
    this.hf = hf;
    this.N = ep.frames;
    this.L = doc.robot.links.length;
    this.dt = doc.dt;
    this.trailFrames = Math.max(2, Math.round(TRAIL_SECONDS / doc.dt));
    this.follow = true;
    this.frame = -1;

    // ---- scene
    const scene = (this.scene = new THREE.Scene());
    scene.background = new THREE.Color(SKY);
    scene.fog = new THREE.Fog(SKY, 18, 45);
    this.terrain = terrainObject(terrainGeo, terrainMat);
    scene.add(this.terrain);

    scene.add(new THREE.HemisphereLight('#eef4fb', '#55644f', 1.6));
    const sun = (this.sun = new THREE.DirectionalLight('#ffffff', 2.2));
    sun.castShadow = true;
    sun.shadow.mapSize.set(1024, 1024);
    const sc = sun.shadow.camera;
    sc.left = -2.5; sc.right = 2.5; sc.top = 2.5; sc.bottom = -2.5;
    sc.near = 0.1; sc.far = 20;
    sun.shadow.bias = -0.0005;
    sun.shadow.normalBias = 0.01;
    this.sunOffset = new THREE.Vector3(2.5, -1.5, 6);
    scene.add(sun, sun.target);

    this.robot = new Robot(doc.robot);
    scene.add(this.robot.group);

    // treat: a sphere on the ground and a faint pole above it to find it from afar
    this.treat = new THREE.Group();
    const ball = new THREE.Mesh(
      new THREE.SphereGeometry(TREAT_RADIUS, 24, 16),
      new THREE.MeshStandardMaterial({ color: TREAT_COLOR, emissive: TREAT_COLOR, emissiveIntensity: 0.35, roughness: 0.4 }),
    );
    ball.position.z = TREAT_RADIUS;
    ball.castShadow = true;
    const pole = new THREE.Mesh(
      new THREE.CylinderGeometry(0.006, 0.006, 0.9, 8).rotateX(Math.PI / 2).translate(0, 0, 0.45 + TREAT_RADIUS),
      new THREE.MeshBasicMaterial({ color: TREAT_COLOR, transparent: true, opacity: 0.55 }),
    );
    this.treat.add(ball, pole);
    scene.add(this.treat);

    // ring: a thin ribbon draped on the terrain
    this.ringPos = new Float32Array((RING_SEGMENTS + 1) * 2 * 3);
    const ringGeo = new THREE.BufferGeometry();
    ringGeo.setAttribute('position', new THREE.BufferAttribute(this.ringPos, 3));
    const ringIdx = [];
    for (let s = 0; s < RING_SEGMENTS; s++) {
      const a = 2 * s, b = a + 1, c = a + 2, d = a + 3;
      ringIdx.push(a, c, b, b, c, d);
    }
    ringGeo.setIndex(ringIdx);
    this.ring = new THREE.Mesh(
      ringGeo,
      new THREE.MeshBasicMaterial({ color: RING_COLOR, side: THREE.DoubleSide, transparent: true, opacity: 0.9, polygonOffset: true, polygonOffsetFactor: -2, polygonOffsetUnits: -2 }),
    );
    this.ring.frustumCulled = false;
    this.ringKey = '';
    scene.add(this.ring);

    // trail of the base
    this.trailPos = new Float32Array((this.trailFrames + 1) * 3);
    const trailGeo = new THREE.BufferGeometry();
    trailGeo.setAttribute('position', new THREE.BufferAttribute(this.trailPos, 3));
    this.trail = new THREE.Line(trailGeo, new THREE.LineBasicMaterial({ color: TRAIL_COLOR }));
    this.trail.frustumCulled = false;
    scene.add(this.trail);

    // ---- DOM: viewport, orbit surface, label, panel
    this.root = el('div', 'view');
    this.hit = el('div', 'hit');
    this.root.append(this.hit);
    const label = el('div', 'label');
    label.append(el('div', 'label-main', ep.label || `episode ${index + 1}`));
    const meta = [];
    if (ep.policy) meta.push(`policy ${ep.policy}`);
    if (ep.seed !== undefined && ep.seed !== null) meta.push(`seed ${ep.seed}`);
    if (doc.terrain.genome) meta.push(doc.terrain.genome);
    label.append(el('div', 'label-meta', meta.join(' · ')));
    this.root.append(label);
    this.panel = el('div', 'panel');
    this.root.append(this.panel);
    this.buildPanel();
    container.append(this.root);

    // ---- camera
    const cam = (this.camera = new THREE.PerspectiveCamera(50, 1, 0.02, 200));
    cam.up.set(0, 0, 1);
    this.controls = new OrbitControls(cam, this.hit);
    this.controls.enableDamping = true;
    this.controls.dampingFactor = 0.15;
    this.controls.minDistance = 0.25;
    this.controls.maxDistance = 60;
    this.controls.maxPolarAngle = Math.PI * 0.495;
    this.controls.zoomToCursor = false;
    this.placeCamera(0);
  }

  buildPanel() {
    const p = this.panel;
    const table = el('table', 'terms');
    this.termCells = this.ep.reward_terms.map((name) => {
      const tr = el('tr');
      tr.append(el('td', 'k', name));
      const v = el('td', 'v');
      tr.append(v);
      table.append(tr);
      return v;
    });
    const tr = el('tr', 'total');
    tr.append(el('td', 'k', 'total'));
    this.totalCell = el('td', 'v');
    tr.append(this.totalCell);
    table.append(tr);
    const tr2 = el('tr', 'ret');
    tr2.append(el('td', 'k', 'return since reset'));
    this.retCell = el('td', 'v');
    tr2.append(this.retCell);
    table.append(tr2);
    const head = el('div', 'panel-head', 'rewards (this frame)');
    head.title = 'show / hide the panels';
    head.addEventListener('click', () => document.body.classList.toggle('panels-collapsed'));
    p.append(head, table);
    const info = el('table', 'info');
    const row = (k) => {
      const r = el('tr');
      r.append(el('td', 'k', k));
      const v = el('td', 'v');
      r.append(v);
      info.append(r);
      return v;
    };
    this.dCell = row('d (ring radius)');
    this.treatCell = row('treat distance');
    this.contactCell = row('contacts');
    this.fetchCell = row('fetches so far');
    this.resetCell = row('resets so far');
    p.append(info);
  }

  basePos(f, out) {
    const o = f * this.L * 7;
    const P = this.ep.poses;
    return out.set(P[o], P[o + 1], P[o + 2]);
  }

  baseYaw(f) {
    const o = f * this.L * 7;
    const P = this.ep.poses;
    const q = new THREE.Quaternion(P[o + 3], P[o + 4], P[o + 5], P[o + 6]);
    if (q.lengthSq() < 1e-12) return 0;
    q.normalize();
    const fwd = new THREE.Vector3(1, 0, 0).applyQuaternion(q);
    return Math.atan2(fwd.y, fwd.x);
  }

  /** Puts the camera ~2 m from the base, behind and to its left, looking at it. */
  placeCamera(f) {
    const b = this.basePos(f, new THREE.Vector3());
    const yaw = this.baseYaw(f) + Math.PI * 0.72;
    const horiz = 1.75, up = 0.85;
    this.controls.target.copy(b);
    this.camera.position.set(b.x + horiz * Math.cos(yaw), b.y + horiz * Math.sin(yaw), b.z + up);
    const groundUnder = this.hf.heightAt(this.camera.position.x, this.camera.position.y);
    if (this.camera.position.z < groundUnder + 0.3) this.camera.position.z = groundUnder + 0.3;
    this.camera.lookAt(b);
    this.controls.update();
  }

  /** Applies frame f to the scene and the panel. */
  setFrame(f) {
    if (f === this.frame) return;
    const ep = this.ep;
    this.frame = f;
    this.robot.setPose(ep.poses, f);
    this.robot.setContacts(ep.contacts[f]);

    const tx = ep.treat[2 * f], ty = ep.treat[2 * f + 1];
    this.treat.position.set(tx, ty, this.hf.heightAt(tx, ty));

    const cx = ep.ring_center[2 * f], cy = ep.ring_center[2 * f + 1], d = ep.d[f];
    const key = `${cx},${cy},${d}`;
    if (key !== this.ringKey) {
      this.ringKey = key;
      this.updateRing(cx, cy, d);
    }
    this.updateTrail(f);
    this.updatePanel(f, tx, ty);
  }

  updateRing(cx, cy, r) {
    const P = this.ringPos;
    const hf = this.hf;
    const rin = Math.max(r - RING_WIDTH / 2, 0), rout = r + RING_WIDTH / 2;
    for (let s = 0; s <= RING_SEGMENTS; s++) {
      const a = (s / RING_SEGMENTS) * Math.PI * 2;
      const c = Math.cos(a), sn = Math.sin(a);
      const x0 = cx + rin * c, y0 = cy + rin * sn, x1 = cx + rout * c, y1 = cy + rout * sn;
      const o = s * 6;
      P[o] = x0; P[o + 1] = y0; P[o + 2] = hf.heightAt(x0, y0) + 0.015;
      P[o + 3] = x1; P[o + 4] = y1; P[o + 5] = hf.heightAt(x1, y1) + 0.015;
    }
    this.ring.geometry.attributes.position.needsUpdate = true;
    this.ring.visible = r > 0 && Number.isFinite(cx) && Number.isFinite(cy);
  }

  updateTrail(f) {
    const start = Math.max(this.ep.derived.lastReset[f], f - this.trailFrames);
    const P = this.ep.poses, stride = this.L * 7, T = this.trailPos;
    let w = 0;
    for (let g = start; g <= f; g++) {
      const o = g * stride;
      T[w++] = P[o]; T[w++] = P[o + 1]; T[w++] = P[o + 2];
    }
    this.trail.geometry.setDrawRange(0, f - start + 1);
    this.trail.geometry.attributes.position.needsUpdate = true;
  }

  updatePanel(f, tx, ty) {
    const ep = this.ep, K = ep.reward_terms.length, D = ep.derived;
    for (let k = 0; k < K; k++) {
      const v = ep.rewards[f * K + k];
      const cell = this.termCells[k];
      cell.textContent = fmt(v);
      cell.className = v > 0 ? 'v pos' : v < 0 ? 'v neg' : 'v';
    }
    this.totalCell.textContent = fmt(D.total[f]);
    this.retCell.textContent = fmt(D.ret[f]);
    const metres = (x) => (typeof x === 'number' && Number.isFinite(x) ? `${x.toFixed(2)} m` : '—');
    this.dCell.textContent = metres(ep.d[f]);
    const o = f * this.L * 7;
    this.treatCell.textContent = metres(Math.hypot(tx - ep.poses[o], ty - ep.poses[o + 1]));
    const names = (ep.contacts[f] || []).map((i) => (this.doc.robot.links[i] ? this.doc.robot.links[i].name : `#${i}`));
    this.contactCell.textContent = names.length ? names.join(', ') : '—';
    this.contactCell.classList.toggle('alarm', (ep.contacts[f] || []).includes(0));
    this.fetchCell.textContent = String(D.fetchCount[f]) + (D.isFetch[f] ? '  (fetch!)' : '');
    this.resetCell.textContent = String(D.resetCount[f]) + (D.isReset[f] && f > 0 ? '  (reset)' : '');
  }

  /**
   * Moves the orbit target (and the camera with it) toward the base; snaps when
   * asked to or when the base jumped. Returns whether anything moved.
   */
  followBase(realDt, snap) {
    if (this.frame < 0) return false;
    const b = this.basePos(this.frame, new THREE.Vector3());
    const t = this.controls.target;
    let moved = false;
    if (this.follow) {
      const delta = b.sub(t);
      const dist = delta.length();
      if (dist > 1e-5) {
        // ease in, but finish outright once close (saves redraws) or after a jump
        if (!snap && dist < SNAP_DISTANCE && dist > 2e-3) delta.multiplyScalar(1 - Math.exp(-realDt / FOLLOW_TAU));
        t.add(delta);
        this.camera.position.add(delta);
        moved = true;
      }
    }
    if (this.controls.update()) moved = true;
    // keep the shadow-casting light over the robot
    this.sun.position.copy(t).add(this.sunOffset);
    this.sun.target.position.copy(t);
    return moved;
  }

  /**
   * Sets the camera's aspect and shifts its image left by half the panel's
   * width, so the followed robot sits in the middle of the part left uncovered.
   */
  fitCamera(w, h) {
    const panelW = this.panel.offsetWidth && !document.body.classList.contains('panels-collapsed') ? this.panel.offsetWidth + 10 : 0;
    const shift = Math.min(panelW, w * 0.45) / 2;
    const key = `${w}x${h}/${shift}`;
    if (key === this.fitKey) return;
    this.fitKey = key;
    this.camera.aspect = w / h;
    if (shift > 0) this.camera.setViewOffset(w, h, shift, 0, w, h);
    else this.camera.clearViewOffset();
    this.camera.updateProjectionMatrix();
  }

  /** Viewport rectangle relative to the canvas. */
  rect(canvasRect) {
    const r = this.root.getBoundingClientRect();
    return { x: r.left - canvasRect.left, y: r.top - canvasRect.top, w: r.width, h: r.height, bottom: canvasRect.bottom - r.bottom };
  }
}
