// Independent world-space playback of glTF files with three.js (npm `three` pinned in
// package.json): GLTFLoader + AnimationMixer pose the nodes, SkinnedMesh.applyBoneTransform
// skins each vertex, matrixWorld places it. The independent evaluator of tests/test_world.py.
// Usage: node tests/three_skin.mjs A.glb B.glb TIMES.json
//   TIMES.json: {"probe": {"<animation index>": [t, ...]}, "sample": {"<index>": [t, ...]}}
// Prints {"<animation index>": {"max": largest |pA - pB| over all vertices and probe times,
//                    "sample": {"<node>:<mesh>:<primitive>": [[x, y, z] per vertex, per time]}}}
// (sample positions are those of A). Images are dropped before parsing (no DOM in Node).
import fs from 'node:fs';
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { withoutImages } from './three_images.mjs';

// three's FileLoader (data-URI buffers of a .gltf) reports progress with the DOM's ProgressEvent
globalThis.ProgressEvent ??= class ProgressEvent extends Event {
  constructor(type, init = {}) { super(type); Object.assign(this, init); }
};

function load(file) {
  return new Promise((resolve, reject) => new GLTFLoader().parse(withoutImages(file), '',
    resolve, reject));
}

function meshesOf(gltf) {
  const out = [];
  gltf.scene.traverse((o) => {
    if (!o.isMesh) return;
    const a = gltf.parser.associations.get(o);
    // a one-primitive mesh is its node's object; primitives of a larger one are its children
    const node = a.nodes !== undefined ? a.nodes : gltf.parser.associations.get(o.parent).nodes;
    out.push({ key: `${node}:${a.meshes}:${a.primitives}`, mesh: o });
  });
  return out.sort((x, y) => (x.key < y.key ? -1 : 1));
}

function restPose(gltf) {            // each clip plays with the other nodes at rest
  if (!gltf.rest) {
    gltf.rest = [];
    gltf.scene.traverse((o) => gltf.rest.push([o, o.position.clone(), o.quaternion.clone(),
      o.scale.clone()]));
  }
  for (const [o, p, q, s] of gltf.rest) { o.position.copy(p); o.quaternion.copy(q); o.scale.copy(s); }
}

function mixerFor(gltf, clip) {
  restPose(gltf);
  const mixer = new THREE.AnimationMixer(gltf.scene);
  const action = mixer.clipAction(clip);
  action.setLoop(THREE.LoopOnce);   // the last key holds at the clip's end
  action.clampWhenFinished = true;
  action.play();
  return mixer;
}

function pose(gltf, mixer, meshes, t) {
  mixer.setTime(t);
  gltf.scene.updateMatrixWorld(true);
  const v = new THREE.Vector3();
  const res = {};
  for (const { key, mesh } of meshes) {
    if (mesh.isSkinnedMesh) mesh.skeleton.update();
    const pos = mesh.geometry.attributes.position;
    const arr = new Float64Array(pos.count * 3);
    for (let i = 0; i < pos.count; i++) {
      v.fromBufferAttribute(pos, i);
      if (mesh.isSkinnedMesh) mesh.applyBoneTransform(i, v);
      v.applyMatrix4(mesh.matrixWorld);
      arr[3 * i] = v.x; arr[3 * i + 1] = v.y; arr[3 * i + 2] = v.z;
    }
    res[key] = arr;
  }
  return res;
}

const [fa, fb, timesFile] = process.argv.slice(2);
if (!fa || !fb || !timesFile) {
  console.error('usage: node three_skin.mjs A.glb B.glb TIMES.json');
  process.exit(2);
}
const times = JSON.parse(fs.readFileSync(timesFile, 'utf8'));
try {
  const [ga, gb] = [await load(fa), await load(fb)];
  const ma = meshesOf(ga); const mb = meshesOf(gb);
  const out = {};
  ga.animations.forEach((clip, ci) => {
    const probe = (times.probe || {})[ci]; const sample = (times.sample || {})[ci];
    if (!probe && !sample) return;
    const xa = mixerFor(ga, clip); const xb = mixerFor(gb, gb.animations[ci]);
    let max = 0;
    for (const t of probe || []) {
      const pa = pose(ga, xa, ma, t); const pb = pose(gb, xb, mb, t);
      for (const k of Object.keys(pa)) {
        const a = pa[k]; const b = pb[k];
        for (let i = 0; i < a.length; i += 3) {
          const d = Math.hypot(a[i] - b[i], a[i + 1] - b[i + 1], a[i + 2] - b[i + 2]);
          if (d > max) max = d;
        }
      }
    }
    const samples = {};
    for (const t of sample || []) {
      const pa = pose(ga, xa, ma, t);
      for (const k of Object.keys(pa)) (samples[k] = samples[k] || []).push(Array.from(pa[k]));
    }
    out[ci] = { max, sample: samples };
  });
  process.stdout.write(JSON.stringify(out));
} catch (err) {
  console.error(String(err)); process.exit(2);
}
