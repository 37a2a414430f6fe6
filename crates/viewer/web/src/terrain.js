// The heightfield: sampling heights and building the lit, height-coloured
// terrain mesh with a 1 m / 5 m grid drawn in the fragment shader.
import * as THREE from 'three';

export class Heightfield {
  constructor(t) {
    this.n = t.points_per_side;
    this.res = t.resolution;
    this.x0 = t.origin[0];
    this.y0 = t.origin[1];
    this.h = Float32Array.from(t.heights);
    let lo = Infinity, hi = -Infinity;
    for (const z of this.h) { if (z < lo) lo = z; if (z > hi) hi = z; }
    this.min = lo;
    this.max = hi;
  }

  get size() {
    return (this.n - 1) * this.res;
  }

  get center() {
    const s = this.size / 2;
    return [this.x0 + s, this.y0 + s];
  }

  /** Bilinear height at world (x, y), clamped to the grid's edge. */
  heightAt(x, y) {
    const n = this.n;
    let u = (x - this.x0) / this.res;
    let v = (y - this.y0) / this.res;
    u = Math.min(Math.max(u, 0), n - 1);
    v = Math.min(Math.max(v, 0), n - 1);
    const i = Math.min(Math.floor(u), n - 2);
    const j = Math.min(Math.floor(v), n - 2);
    const fu = u - i, fv = v - j;
    const h = this.h;
    const a = h[j * n + i], b = h[j * n + i + 1];
    const c = h[(j + 1) * n + i], d = h[(j + 1) * n + i + 1];
    return (a * (1 - fu) + b * fu) * (1 - fv) + (c * (1 - fu) + d * fu) * fv;
  }
}

// Low to high: slate blue, teal green, grass green, sage, light grey.
// (Kept free of red/orange hues so the orange base stands out.)
const PALETTE = ['#41607a', '#3f7a6a', '#5f9055', '#93a58a', '#c9cdca'].map((c) => new THREE.Color(c));

function paletteAt(s, out) {
  const x = Math.min(Math.max(s, 0), 1) * (PALETTE.length - 1);
  const i = Math.min(Math.floor(x), PALETTE.length - 2);
  return out.copy(PALETTE[i]).lerp(PALETTE[i + 1], x - i);
}

export function terrainMaterial() {
  const mat = new THREE.MeshLambertMaterial({ vertexColors: true });
  mat.onBeforeCompile = (shader) => {
    shader.vertexShader = shader.vertexShader
      .replace('#include <common>', '#include <common>\nvarying vec3 vGridPos;')
      .replace('#include <begin_vertex>', '#include <begin_vertex>\nvGridPos = (modelMatrix * vec4(transformed, 1.0)).xyz;');
    shader.fragmentShader = shader.fragmentShader
      .replace('#include <common>', `#include <common>
varying vec3 vGridPos;
float pgGrid(vec2 p, float spacing, float width) {
  vec2 q = p / spacing;
  vec2 w = fwidth(q);
  vec2 g = abs(fract(q - 0.5) - 0.5) / max(w, vec2(1e-6));
  float line = 1.0 - min(min(g.x, g.y) / width, 1.0);
  // fade out where the lines get denser than a few pixels (far away)
  float fade = 1.0 - smoothstep(0.15, 0.5, max(w.x, w.y));
  return line * fade;
}`)
      .replace('#include <color_fragment>', `#include <color_fragment>
{
  float minor = pgGrid(vGridPos.xy, 1.0, 1.0);
  float major = pgGrid(vGridPos.xy, 5.0, 1.6);
  diffuseColor.rgb *= 1.0 - 0.28 * max(minor, major * 1.6);
}`);
  };
  return mat;
}

const CHUNK_CELLS = 24; // cells per chunk side at full resolution
const LOD_STEPS = [1, 2, 4, 8]; // grid steps of the levels of detail
const LOD_DISTANCES = [0, 6, 11, 20]; // m from the camera to a chunk's centre where each level starts

/** Height-derived normal at grid point (i, j), from central differences. */
function gridNormal(hf, i, j, out) {
  const n = hf.n, h = hf.h;
  const i0 = Math.max(i - 1, 0), i1 = Math.min(i + 1, n - 1);
  const j0 = Math.max(j - 1, 0), j1 = Math.min(j + 1, n - 1);
  const dzdx = (h[j * n + i1] - h[j * n + i0]) / ((i1 - i0) * hf.res);
  const dzdy = (h[j1 * n + i] - h[j0 * n + i]) / ((j1 - j0) * hf.res);
  return out.set(-dzdx, -dzdy, 1).normalize();
}

function steps(a, b, s) {
  const out = [];
  for (let k = a; k < b; k += s) out.push(k);
  out.push(b);
  return out;
}

/**
 * One chunk of the terrain at one grid step, in coordinates relative to
 * (cx, cy, 0), with skirts hanging from its edges to hide the cracks
 * between neighbours drawn at different levels.
 */
function chunkGeometry(hf, i0, i1, j0, j1, step, cx, cy, skirt) {
  const is = steps(i0, i1, step), js = steps(j0, j1, step);
  const nx = is.length, ny = js.length;
  const span = hf.max - hf.min;
  const pos = [], nor = [], col = [], idx = [];
  const c = new THREE.Color(), nv = new THREE.Vector3();
  const vert = (i, j, drop) => {
    const z = hf.h[j * hf.n + i];
    pos.push(hf.x0 + i * hf.res - cx, hf.y0 + j * hf.res - cy, z - drop);
    gridNormal(hf, i, j, nv);
    nor.push(nv.x, nv.y, nv.z);
    paletteAt(span > 1e-6 ? (z - hf.min) / span : 0.5, c);
    col.push(c.r, c.g, c.b);
    return pos.length / 3 - 1;
  };
  for (let b = 0; b < ny; b++) for (let a = 0; a < nx; a++) vert(is[a], js[b], 0);
  for (let b = 0; b < ny - 1; b++) {
    for (let a = 0; a < nx - 1; a++) {
      const p = b * nx + a, q = p + 1, r = p + nx, t = r + 1;
      idx.push(p, q, t, p, t, r); // counter-clockwise seen from +z
    }
  }
  // skirts: both windings, so they hide cracks seen from either side
  const edge = (list) => {
    for (let k = 0; k < list.length - 1; k++) {
      const [a0, b0] = list[k], [a1, b1] = list[k + 1];
      const top0 = b0 * nx + a0, top1 = b1 * nx + a1;
      const lo0 = vert(is[a0], js[b0], skirt), lo1 = vert(is[a1], js[b1], skirt);
      idx.push(top0, lo0, top1, top1, lo0, lo1, top0, top1, lo0, top1, lo1, lo0);
    }
  };
  edge(Array.from({ length: nx }, (_, a) => [a, 0]));
  edge(Array.from({ length: nx }, (_, a) => [a, ny - 1]));
  edge(Array.from({ length: ny }, (_, b) => [0, b]));
  edge(Array.from({ length: ny }, (_, b) => [nx - 1, b]));

  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.Float32BufferAttribute(pos, 3));
  g.setAttribute('normal', new THREE.Float32BufferAttribute(nor, 3));
  g.setAttribute('color', new THREE.Float32BufferAttribute(col, 3));
  g.setIndex(idx);
  g.computeBoundingSphere();
  return g;
}

/**
 * The terrain as square chunks, each with a few levels of detail (full grid
 * near the camera, coarser far away): distant triangles would be smaller than
 * pixels, and software rasterisers (headless Chromium) pay per triangle.
 * Returns [{center: [x, y], levels: [{geometry, distance}]}]; geometries can be
 * shared between scenes.
 */
export function terrainChunks(hf) {
  const cells = hf.n - 1;
  const skirt = Math.max(0.15, Math.min(1.0, (hf.max - hf.min) * 0.5));
  const chunks = [];
  for (let j0 = 0; j0 < cells; j0 += CHUNK_CELLS) {
    for (let i0 = 0; i0 < cells; i0 += CHUNK_CELLS) {
      const i1 = Math.min(i0 + CHUNK_CELLS, cells), j1 = Math.min(j0 + CHUNK_CELLS, cells);
      const cx = hf.x0 + ((i0 + i1) / 2) * hf.res, cy = hf.y0 + ((j0 + j1) / 2) * hf.res;
      const levels = [];
      LOD_STEPS.forEach((s, k) => {
        if (k > 0 && s > Math.max(i1 - i0, j1 - j0)) return;
        levels.push({ geometry: chunkGeometry(hf, i0, i1, j0, j1, s, cx, cy, skirt), distance: LOD_DISTANCES[k] });
      });
      chunks.push({ center: [cx, cy], levels });
    }
  }
  return chunks;
}

/** A group of LOD objects (one per chunk) drawing the terrain in one scene. */
export function terrainObject(chunks, material) {
  const group = new THREE.Group();
  group.name = 'terrain';
  for (const ch of chunks) {
    const lod = new THREE.LOD();
    lod.position.set(ch.center[0], ch.center[1], 0);
    for (const lv of ch.levels) {
      const m = new THREE.Mesh(lv.geometry, material);
      m.receiveShadow = true;
      lod.addLevel(m, lv.distance, 0.1);
    }
    group.add(lod);
  }
  return group;
}
