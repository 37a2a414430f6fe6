// Reading and checking an episode file (format "pedigree-episode", version 1),
// plus the per-frame quantities the panels show (totals, returns, counts).

export const FORMAT = 'pedigree-episode';
export const VERSION = 1;

function fail(msg) {
  throw new Error(`episode.json: ${msg}`);
}

function isNum(x) {
  return typeof x === 'number' && Number.isFinite(x);
}

function numArray(v, len, what) {
  if (!Array.isArray(v)) fail(`${what} must be an array`);
  if (len !== undefined && v.length !== len) fail(`${what} has ${v.length} numbers, expected ${len}`);
  return v;
}

// What is wrong with robot.meshes[i], or null: positions are x,y,z triples,
// indices triples naming vertices that exist.
function meshProblem(m) {
  if (!m || typeof m !== 'object') return 'is not an object';
  if (!Array.isArray(m.positions) || m.positions.length % 3 !== 0 || !m.positions.every(isNum)) {
    return 'positions must be x,y,z numbers';
  }
  const n = m.positions.length / 3;
  if (!Array.isArray(m.indices) || m.indices.length % 3 !== 0 || m.indices.length === 0
      || !m.indices.every((i) => Number.isInteger(i) && i >= 0 && i < n)) {
    return `indices must be triangles of vertices 0..${n - 1}`;
  }
  return null;
}

// A shape the page cannot draw (a zero radius, a broken mesh) is drawn as a
// marker at its origin, with a warning: the page still starts.
function checkVisual(v, where, warnings, meshes) {
  if (!v || typeof v !== 'object') fail(`${where} is not an object`);
  const pos = (r) => isNum(r) && r > 0;
  let problem = null;
  switch (v.shape) {
    case 'box':
      if (!Array.isArray(v.size) || v.size.length !== 3 || !v.size.every(pos)) problem = 'box needs size [x,y,z] > 0';
      break;
    case 'sphere':
      if (!pos(v.radius)) problem = 'sphere needs radius > 0';
      break;
    case 'cylinder':
    case 'capsule':
      if (!pos(v.radius) || !(isNum(v.length) && v.length >= 0)) problem = `${v.shape} needs radius > 0 and length >= 0`;
      break;
    case 'mesh':
      if (!Number.isInteger(v.mesh) || !meshes[v.mesh]) problem = `mesh ${JSON.stringify(v.mesh)} is not in robot.meshes`;
      else if (meshes[v.mesh].problem) problem = `robot.meshes[${v.mesh}] ${meshes[v.mesh].problem}`;
      break;
    case 'marker':
      problem = v.why ? String(v.why) : 'not drawn by this viewer';
      break;
    default:
      problem = `unknown shape ${JSON.stringify(v.shape)}`;
  }
  if (problem) {
    const msg = `${where}: ${problem}; drawn as a marker`;
    warnings.push(msg);
    console.warn(`episode.json: ${msg}`);
    v.shape = 'marker';
  }
  if (v.xyz != null && !(Array.isArray(v.xyz) && v.xyz.length === 3)) fail(`${where}: xyz must be [x,y,z]`);
  if (v.quat != null && !(Array.isArray(v.quat) && v.quat.length === 4)) fail(`${where}: quat must be [x,y,z,w]`);
  if (v.rgba != null && !(Array.isArray(v.rgba) && v.rgba.length === 4)) fail(`${where}: rgba must be null or [r,g,b,a]`);
}

/** Parses and checks the episode document; returns it with derived data attached. */
export function loadEpisodeDoc(doc) {
  if (!doc || typeof doc !== 'object') fail('not a JSON object');
  if (doc.format !== FORMAT) fail(`format is ${JSON.stringify(doc.format)}, expected "${FORMAT}"`);
  if (doc.version !== VERSION) fail(`version ${doc.version} is not supported (this viewer reads version ${VERSION})`);
  if (!isNum(doc.dt) || doc.dt <= 0) fail('dt must be a positive number');

  const t = doc.terrain;
  if (!t || typeof t !== 'object') fail('terrain missing');
  const n = t.points_per_side;
  if (!Number.isInteger(n) || n < 2) fail('terrain.points_per_side must be an integer >= 2');
  if (!isNum(t.resolution) || t.resolution <= 0) fail('terrain.resolution must be > 0');
  if (!Array.isArray(t.origin) || t.origin.length !== 2) fail('terrain.origin must be [x, y]');
  numArray(t.heights, n * n, 'terrain.heights');

  const r = doc.robot;
  if (!r || !Array.isArray(r.links) || r.links.length < 1) fail('robot.links must list at least the base');
  doc.warnings = [];
  if (r.meshes == null) r.meshes = [];
  if (!Array.isArray(r.meshes)) fail('robot.meshes must be an array');
  const meshes = r.meshes.map((m) => ({ problem: meshProblem(m) }));
  r.links.forEach((link, i) => {
    if (!Array.isArray(link.visuals)) fail(`robot.links[${i}].visuals must be an array`);
    link.visuals.forEach((v, j) => checkVisual(v, `robot.links[${i}].visuals[${j}]`, doc.warnings, meshes));
  });
  const L = r.links.length;

  if (!Array.isArray(doc.episodes) || doc.episodes.length < 1) fail('episodes must list at least one episode');
  const N = doc.episodes[0].frames;
  if (!Number.isInteger(N) || N < 1) fail('episodes[0].frames must be a positive integer');
  doc.episodes.forEach((ep, e) => {
    const at = `episodes[${e}]`;
    if (ep.frames !== N) fail(`${at}.frames is ${ep.frames}, but episodes[0] has ${N} (all episodes must have the same frame count)`);
    numArray(ep.poses, N * L * 7, `${at}.poses`);
    numArray(ep.treat, N * 2, `${at}.treat`);
    numArray(ep.ring_center, N * 2, `${at}.ring_center`);
    numArray(ep.d, N, `${at}.d`);
    if (!Array.isArray(ep.contacts) || ep.contacts.length !== N) fail(`${at}.contacts must hold ${N} lists`);
    if (!Array.isArray(ep.reward_terms)) fail(`${at}.reward_terms must be an array`);
    numArray(ep.rewards, N * ep.reward_terms.length, `${at}.rewards`);
    if (!Array.isArray(ep.resets)) fail(`${at}.resets must be an array`);
    if (!Array.isArray(ep.fetches)) fail(`${at}.fetches must be an array`);
    ep.derived = derive(ep, N);
  });
  return doc;
}

/** Per-frame running quantities, computed once. */
function derive(ep, N) {
  const K = ep.reward_terms.length;
  const total = new Float64Array(N);
  const ret = new Float64Array(N); // return since the last reset, including this frame
  const lastReset = new Int32Array(N);
  const resetCount = new Int32Array(N);
  const fetchCount = new Int32Array(N);
  const isReset = new Uint8Array(N);
  const isFetch = new Uint8Array(N);
  for (const f of ep.resets) if (f >= 0 && f < N) isReset[f] = 1;
  for (const f of ep.fetches) if (f >= 0 && f < N) isFetch[f] = 1;
  let last = 0, rc = 0, fc = 0, acc = 0;
  for (let f = 0; f < N; f++) {
    let s = 0;
    for (let k = 0; k < K; k++) s += ep.rewards[f * K + k];
    total[f] = s;
    if (isReset[f] && f > 0) { last = f; rc++; acc = 0; }
    if (isFetch[f]) fc++;
    acc += s;
    ret[f] = acc;
    lastReset[f] = last;
    resetCount[f] = rc;
    fetchCount[f] = fc;
  }
  return { total, ret, lastReset, resetCount, fetchCount, isReset, isFetch };
}
