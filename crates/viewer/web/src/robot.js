// The robot: one group per link holding that link's visuals, posed per frame
// from episode.poses (x, y, z, qx, qy, qz, qw per link, world frame).
import * as THREE from 'three';

export const BASE_COLOR = '#ff6a00';
export const LINK_COLOR = '#555b66';
export const CONTACT_EMISSIVE = '#35f0b0';
// What a shape the page cannot draw looks like: a small magenta ball.
export const MARKER_COLOR = '#ff2bd6';
const MARKER_RADIUS = 0.015;

const geometryCache = new Map();

// A mesh of robot.meshes as a three.js geometry (positions and triangles;
// normals computed here, so a simplified mesh shades faceted but whole).
function meshGeometry(m) {
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.Float32BufferAttribute(m.positions, 3));
  g.setIndex(m.indices);
  g.computeVertexNormals();
  g.computeBoundingSphere();
  return g;
}

function visualGeometry(v, meshes) {
  const key = JSON.stringify([v.shape, v.size, v.radius, v.length, v.mesh]);
  let g = geometryCache.get(key);
  if (g) return g;
  switch (v.shape) {
    case 'box':
      g = new THREE.BoxGeometry(v.size[0], v.size[1], v.size[2]);
      break;
    case 'sphere':
      g = new THREE.SphereGeometry(v.radius, 24, 16);
      break;
    case 'cylinder':
      // three's cylinder runs along y; URDF's along z
      g = new THREE.CylinderGeometry(v.radius, v.radius, v.length, 24).rotateX(Math.PI / 2);
      break;
    case 'capsule':
      // length = the straight part between the two cap centres
      g = new THREE.CapsuleGeometry(v.radius, v.length, 6, 20).rotateX(Math.PI / 2);
      break;
    case 'mesh': {
      const m = meshes && meshes[v.mesh];
      if (!m) throw new Error(`mesh ${v.mesh} is not in robot.meshes`);
      g = meshGeometry(m);
      break;
    }
    case 'marker':
      g = new THREE.SphereGeometry(MARKER_RADIUS, 12, 8);
      break;
    default:
      throw new Error(`unknown visual shape ${v.shape}`);
  }
  geometryCache.set(key, g);
  return g;
}

export class Robot {
  constructor(robotDoc) {
    this.group = new THREE.Group();
    this.group.name = robotDoc.name || 'robot';
    this.links = [];
    robotDoc.links.forEach((link, i) => {
      const lg = new THREE.Group();
      lg.name = link.name || `link${i}`;
      const mats = [];
      for (const v of link.visuals) {
        const rgba = v.rgba;
        const mat = new THREE.MeshStandardMaterial({
          color: v.shape === 'marker'
            ? new THREE.Color(MARKER_COLOR)
            : rgba ? new THREE.Color(rgba[0], rgba[1], rgba[2]) : new THREE.Color(i === 0 ? BASE_COLOR : LINK_COLOR),
          roughness: 0.55,
          metalness: 0.05,
          transparent: !!rgba && rgba[3] < 1,
          opacity: rgba ? rgba[3] : 1,
          // URDF meshes are not always closed or consistently wound
          side: v.shape === 'mesh' ? THREE.DoubleSide : THREE.FrontSide,
        });
        const m = new THREE.Mesh(visualGeometry(v, robotDoc.meshes), mat);
        if (v.xyz) m.position.set(v.xyz[0], v.xyz[1], v.xyz[2]);
        if (v.quat) m.quaternion.set(v.quat[0], v.quat[1], v.quat[2], v.quat[3]).normalize();
        m.castShadow = true;
        m.receiveShadow = false;
        lg.add(m);
        mats.push(mat);
      }
      this.group.add(lg);
      this.links.push({ group: lg, mats, contact: false });
    });
  }

  /** Poses every link for frame f of the episode. */
  setPose(poses, f) {
    const L = this.links.length;
    const o = f * L * 7;
    for (let l = 0; l < L; l++) {
      const p = o + l * 7;
      const g = this.links[l].group;
      g.position.set(poses[p], poses[p + 1], poses[p + 2]);
      g.quaternion.set(poses[p + 3], poses[p + 4], poses[p + 5], poses[p + 6]);
      if (g.quaternion.lengthSq() < 1e-12) g.quaternion.identity();
      else g.quaternion.normalize();
    }
  }

  /** Lights up links touching the ground (the base keeps its colour). */
  setContacts(list) {
    const on = new Set(list || []);
    this.links.forEach((link, i) => {
      const c = i !== 0 && on.has(i);
      if (c === link.contact) return;
      link.contact = c;
      for (const m of link.mats) {
        m.emissive.set(c ? CONTACT_EMISSIVE : 0x000000);
        m.emissiveIntensity = c ? 0.85 : 1;
      }
    });
  }
}
