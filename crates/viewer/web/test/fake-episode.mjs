// Writes a synthetic episode.json (format "pedigree-episode", version 1):
// the pup (same links and visuals as configs/robots/pup.urdf) trotting toward
// treats on a rough heightfield, with a fall and a reset in the first episode.
//   node test/fake-episode.mjs OUT.json [--episodes E] [--frames N] [--seed S] [--flat]
import { writeFileSync } from 'node:fs';

const args = process.argv.slice(2);
const opt = { episodes: 1, frames: 750, seed: 7, flat: false };
const pos = [];
for (let i = 0; i < args.length; i++) {
  const a = args[i];
  if (a === '--episodes') opt.episodes = Number(args[++i]);
  else if (a === '--frames') opt.frames = Number(args[++i]);
  else if (a === '--seed') opt.seed = Number(args[++i]);
  else if (a === '--flat') opt.flat = true;
  else pos.push(a);
}
if (pos.length !== 1 || !(opt.episodes >= 1) || !(opt.frames >= 2)) {
  console.error('usage: node test/fake-episode.mjs OUT.json [--episodes E] [--frames N] [--seed S] [--flat]');
  process.exit(2);
}

// ---- small deterministic random numbers (xorshift32)
function rng(seed) {
  let s = (seed * 2654435761) >>> 0 || 1;
  return () => {
    s ^= s << 13; s >>>= 0;
    s ^= s >>> 17;
    s ^= s << 5; s >>>= 0;
    return s / 4294967296;
  };
}

// ---- quaternions [x, y, z, w] and rigid transforms {p: [x,y,z], q}
const qmul = (a, b) => [
  a[3] * b[0] + a[0] * b[3] + a[1] * b[2] - a[2] * b[1],
  a[3] * b[1] - a[0] * b[2] + a[1] * b[3] + a[2] * b[0],
  a[3] * b[2] + a[0] * b[1] - a[1] * b[0] + a[2] * b[3],
  a[3] * b[3] - a[0] * b[0] - a[1] * b[1] - a[2] * b[2],
];
const qaxis = (ax, ang) => {
  const s = Math.sin(ang / 2);
  return [ax[0] * s, ax[1] * s, ax[2] * s, Math.cos(ang / 2)];
};
const qrot = (q, v) => {
  // v' = q v q*
  const [x, y, z, w] = q;
  const tx = 2 * (y * v[2] - z * v[1]);
  const ty = 2 * (z * v[0] - x * v[2]);
  const tz = 2 * (x * v[1] - y * v[0]);
  return [v[0] + w * tx + (y * tz - z * ty), v[1] + w * ty + (z * tx - x * tz), v[2] + w * tz + (x * ty - y * tx)];
};
const compose = (T, p, q) => {
  const r = qrot(T.q, p);
  return { p: [T.p[0] + r[0], T.p[1] + r[1], T.p[2] + r[2]], q: qmul(T.q, q) };
};
const I = [0, 0, 0, 1];
const X = [1, 0, 0], Y = [0, 1, 0], Z = [0, 0, 1];

// ---- the robot (as in configs/robots/pup.urdf)
const LEGS = [
  { name: 'fl', hip: [0.19, 0.06, 0], side: 1 },
  { name: 'fr', hip: [0.19, -0.06, 0], side: -1 },
  { name: 'rl', hip: [-0.19, 0.06, 0], side: 1 },
  { name: 'rr', hip: [-0.19, -0.06, 0], side: -1 },
];
const hipQuat = qaxis(X, Math.PI / 2);
const links = [{ name: 'base', visuals: [{ shape: 'box', size: [0.45, 0.22, 0.12], xyz: [0, 0, 0], quat: [0, 0, 0, 1], rgba: null }] }];
for (const leg of LEGS) {
  links.push({ name: `${leg.name}_hip`, visuals: [{ shape: 'cylinder', radius: 0.04, length: 0.08, xyz: [0, 0.04 * leg.side, 0], quat: hipQuat, rgba: null }] });
  links.push({ name: `${leg.name}_thigh`, visuals: [{ shape: 'box', size: [0.04, 0.03, 0.2], xyz: [0, 0, -0.1], quat: [0, 0, 0, 1], rgba: null }] });
  links.push({ name: `${leg.name}_calf`, visuals: [
    { shape: 'box', size: [0.025, 0.025, 0.2], xyz: [0, 0, -0.1], quat: [0, 0, 0, 1], rgba: null },
    { shape: 'sphere', radius: 0.025, xyz: [0, 0, -0.2], quat: [0, 0, 0, 1], rgba: null },
  ] });
}
const L = links.length; // 13
const FEET = LEGS.map((_, i) => 3 + 3 * i);

// ---- terrain
const n = 241, res = 0.1, origin = [-12, -12];
const trand = rng(opt.seed + 1000);
const waves = Array.from({ length: 9 }, () => ({
  kx: (trand() - 0.5) * 3.2, ky: (trand() - 0.5) * 3.2, ph: trand() * 6.283, a: 0.02 + trand() * 0.03,
}));
function terrainH(x, y) {
  if (opt.flat) return 0;
  let h = 0.18 * Math.sin(x * 0.21 + 0.4) * Math.cos(y * 0.17 - 0.3); // gentle hills
  for (const w of waves) h += w.a * Math.sin(w.kx * x + w.ky * y + w.ph); // roughness
  return h;
}
const heights = new Array(n * n);
for (let iy = 0; iy < n; iy++) for (let ix = 0; ix < n; ix++) {
  heights[iy * n + ix] = Math.round(terrainH(origin[0] + ix * res, origin[1] + iy * res) * 1e4) / 1e4;
}

// ---- one episode
const TERMS = ['fetch', 'progress', 'alive', 'torque', 'action_rate', 'orientation', 'termination'];
const dt = 0.02;

function simulate(e) {
  const N = opt.frames;
  const R = rng(opt.seed * 31 + e * 977 + 5);
  const policy = ['mean', 'sample', 'zero', 'random'][e % 4];
  const speed = e === 0 ? 0.75 : 0.55;
  const noise = e === 0 ? 0.05 : 0.25;
  const fallAt = e === 0 ? Math.floor(N * 0.62) : -1; // the fall starts here, the reset follows
  const FALL = 25;

  const poses = [], treat = [], ringC = [], dd = [], contacts = [], rewards = [];
  const resets = [0], fetches = [];
  let x = (R() - 0.5) * 2, y = (R() - 0.5) * 2, yaw = R() * 6.283;
  let d = 1.0, cx = x, cy = y;
  const place = () => {
    const a = R() * 6.283;
    return [cx + d * Math.cos(a), cy + d * Math.sin(a)];
  };
  let tr = place();
  let phase = 0, fall = -1, prevDist = Math.hypot(tr[0] - x, tr[1] - y);
  const prevQ = LEGS.map(() => [0.8, -1.6]);

  for (let f = 0; f < N; f++) {
    // reset after a fall
    if (fall >= FALL) {
      resets.push(f);
      fall = -1;
      x = (R() - 0.5) * 2; y = (R() - 0.5) * 2; yaw = R() * 6.283;
      d = 1.0; cx = x; cy = y; tr = place();
      prevDist = Math.hypot(tr[0] - x, tr[1] - y);
    }
    if (f === fallAt) fall = 0;

    const r = { fetch: 0, progress: 0, alive: 0.02, torque: 0, action_rate: 0, orientation: 0, termination: 0 };
    let roll = 0, pitch = 0, lift = 0;
    if (fall < 0) {
      // steer toward the treat and trot
      const want = Math.atan2(tr[1] - y, tr[0] - x);
      let err = want - yaw;
      err = Math.atan2(Math.sin(err), Math.cos(err));
      yaw += Math.max(-1.6 * dt, Math.min(1.6 * dt, err * 2.5 * dt + (R() - 0.5) * noise * dt * 5));
      const v = speed * Math.max(0.25, Math.cos(err));
      x += v * Math.cos(yaw) * dt;
      y += v * Math.sin(yaw) * dt;
      phase += 2 * Math.PI * 2.2 * dt;
      roll = 0.035 * Math.sin(phase);
      lift = 0.012 * Math.cos(2 * phase);
      const dist = Math.hypot(tr[0] - x, tr[1] - y);
      r.progress = 2.0 * (prevDist - dist);
      prevDist = dist;
      if (dist < 0.28) {
        fetches.push(f);
        r.fetch = 10;
        cx = x; cy = y;
        d = Math.min(d + 0.35, 4.0);
        tr = place();
        prevDist = Math.hypot(tr[0] - x, tr[1] - y);
      }
    } else {
      // tipping over onto the left side
      const s = fall / FALL;
      roll = 1.45 * s * s;
      lift = -0.17 * s;
      fall++;
      if (fall === FALL) r.termination = -2.0;
    }
    // pitch follows the ground along the heading
    const hx = Math.cos(yaw), hy = Math.sin(yaw);
    pitch = -Math.atan2(terrainH(x + 0.2 * hx, y + 0.2 * hy) - terrainH(x - 0.2 * hx, y - 0.2 * hy), 0.4);
    const z = terrainH(x, y) + 0.30 + lift;
    const bq = qmul(qmul(qaxis(Z, yaw), qaxis(Y, pitch)), qaxis(X, roll));
    const base = { p: [x, y, z], q: bq };

    const framePoses = [base];
    const touching = [];
    let torque = 0, jerk = 0;
    LEGS.forEach((leg, li) => {
      const diag = li === 0 || li === 3 ? 0 : Math.PI; // trot: fl+rr, fr+rl
      let ph = (phase + diag) % (2 * Math.PI);
      if (ph < 0) ph += 2 * Math.PI;
      const swing = ph < Math.PI && fall < 0;
      let q0 = 0.04 * leg.side * Math.sin(phase);
      let q1 = 0.8 + 0.32 * Math.cos(ph);
      let q2 = -1.6 - (swing ? 0.55 * Math.sin(ph) : 0);
      if (fall >= 0) { q0 = 0.3 * leg.side; q1 = 0.5; q2 = -1.2; }
      const hip = compose(base, leg.hip, qaxis(X, q0));
      const thigh = compose(hip, [0, 0.08 * leg.side, 0], qaxis(Y, q1));
      const calf = compose(thigh, [0, 0, -0.2], qaxis(Y, q2));
      framePoses.push(hip, thigh, calf);
      if (!swing && fall < 0) touching.push(FEET[li]);
      torque += (q1 - 0.8) ** 2 + (q2 + 1.6) ** 2;
      jerk += Math.abs(q1 - prevQ[li][0]) + Math.abs(q2 - prevQ[li][1]);
      prevQ[li] = [q1, q2];
    });
    if (fall >= 0) {
      touching.push(0);
      if (fall > FALL / 2) touching.push(FEET[0], FEET[2]);
    }
    r.torque = -0.002 * (torque * 30 + 1);
    r.action_rate = -0.004 * jerk;
    r.orientation = -0.5 * (roll * roll + pitch * pitch);

    for (const T of framePoses) {
      poses.push(...T.p.map((v) => Math.round(v * 1e5) / 1e5), ...T.q.map((v) => Math.round(v * 1e5) / 1e5));
    }
    treat.push(Math.round(tr[0] * 1e4) / 1e4, Math.round(tr[1] * 1e4) / 1e4);
    ringC.push(Math.round(cx * 1e4) / 1e4, Math.round(cy * 1e4) / 1e4);
    dd.push(Math.round(d * 1e4) / 1e4);
    contacts.push(touching.sort((a, b) => a - b));
    for (const k of TERMS) rewards.push(Math.round(r[k] * 1e6) / 1e6);
  }
  return {
    label: `s${4 + e} · checkpoint ckpt_${String(500 + 250 * e).padStart(6, '0')}`,
    policy,
    seed: opt.seed + e,
    frames: N,
    poses,
    treat,
    ring_center: ringC,
    d: dd,
    contacts,
    reward_terms: TERMS,
    rewards,
    resets,
    fetches,
  };
}

const doc = {
  format: 'pedigree-episode',
  version: 1,
  title: `s4 on ${opt.flat ? 'flat' : 'rough:0.50'} (synthetic)`,
  dt,
  terrain: { genome: opt.flat ? 'flat' : 'rough:0.50', points_per_side: n, resolution: res, origin, heights },
  robot: { name: 'pup', links },
  episodes: Array.from({ length: opt.episodes }, (_, e) => simulate(e)),
};
writeFileSync(pos[0], JSON.stringify(doc));
const ep = doc.episodes[0];
console.error(`wrote ${pos[0]}: ${opt.episodes} episode(s), ${opt.frames} frames, ${L} links, ` +
  `${ep.fetches.length} fetches and ${ep.resets.length - 1} resets in episode 1`);
