// Play the rotation animations of a .glb with three.js (GLTFLoader + AnimationMixer, npm
// `three` pinned in package.json): the independent player of tests/test_reduce_wiring.py.
// Usage: node tests/three_playback.mjs FILE.glb TIMES.json
//   TIMES.json: {"<animation name>": [t0, t1, ...]}
// Prints one JSON object: {"<animation name>": {"<node name>": [[x, y, z, w], ...]}} with the
// node's quaternion after mixer.setTime(t) for each time (nodes animated by rotation only).
// Textures are not decoded (no DOM in Node): images are dropped before parsing.
import fs from 'node:fs';
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { withoutImages } from './three_images.mjs';

const [file, timesFile] = process.argv.slice(2);
if (!file || !timesFile) {
  console.error('usage: node three_playback.mjs FILE.glb TIMES.json');
  process.exit(2);
}
const ab = withoutImages(file);

const times = JSON.parse(fs.readFileSync(timesFile, 'utf8'));
new GLTFLoader().parse(ab, '', (gltf) => {
  const out = {};
  for (const clip of gltf.animations) {
    const ts = times[clip.name];
    if (!ts) continue;
    const mixer = new THREE.AnimationMixer(gltf.scene);
    const action = mixer.clipAction(clip);
    action.setLoop(THREE.LoopOnce);   // the last key holds at the clip's end (no wrap to 0)
    action.clampWhenFinished = true;
    action.play();
    const names = clip.tracks.filter((t) => t.name.endsWith('.quaternion'))
      .map((t) => t.name.slice(0, -'.quaternion'.length));
    const nodes = names.map((n) => gltf.scene.getObjectByName(n));
    const res = Object.fromEntries(names.map((n) => [n, []]));
    for (const t of ts) {
      mixer.setTime(t);
      nodes.forEach((node, i) => {
        const q = node.quaternion;
        res[names[i]].push([q.x, q.y, q.z, q.w]);
      });
    }
    out[clip.name] = res;
  }
  process.stdout.write(JSON.stringify(out));
}, (err) => { console.error(String(err)); process.exit(2); });
