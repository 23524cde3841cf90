// Sample rotation tracks as three.js plays them (an independent glTF reader, with three's own
// meshopt decoder). Usage: node tests/three_tracks.mjs FILE STEP
// Loads FILE (.glb, or .gltf with its buffers) from bytes with GLTFLoader.parse and prints one
// JSON array: per animation clip {name, duration, tracks: [{name, times, values}]} where
// `values` are the quaternion tracks' interpolated values at k*STEP seconds (k = 0.. up to
// the clip duration, plus the duration itself) and `times` those sample times.
// Only animation playback is of interest: meshes, skins, materials are removed from the JSON
// before parsing (so Draco meshes and textures need no decoder here), and KHR_animation_pointer
// channels aiming at /nodes/N/rotation are given to three as plain node rotation channels (three
// has no pointer support of its own); other pointers are dropped.
import fs from 'node:fs';
import path from 'node:path';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';
import { MeshoptDecoder } from 'three/examples/jsm/libs/meshopt_decoder.module.js';

function readGltf(file) {
  const data = fs.readFileSync(file);
  if (data.subarray(0, 4).toString('latin1') === 'glTF') {
    const jlen = data.readUInt32LE(12);
    const json = JSON.parse(data.subarray(20, 20 + jlen).toString('utf8'));
    let bin = null;
    if (data.length > 20 + jlen + 8) {
      const blen = data.readUInt32LE(20 + jlen);
      bin = data.subarray(28 + jlen, 28 + jlen + blen);
    }
    return { json, bin };
  }
  return { json: JSON.parse(data.toString('utf8').replace(/^\uFEFF/, '')), bin: null };
}

function strip(json, dir) {
  delete json.meshes; delete json.skins; delete json.materials; delete json.textures;
  delete json.images; delete json.samplers; delete json.cameras;
  for (const n of json.nodes || []) { delete n.mesh; delete n.skin; delete n.camera; delete n.extensions; }
  const keep = ['EXT_meshopt_compression', 'KHR_meshopt_compression', 'KHR_mesh_quantization'];
  if (json.extensionsRequired) json.extensionsRequired = json.extensionsRequired.filter((e) => keep.includes(e));
  if (json.extensionsUsed) json.extensionsUsed = json.extensionsUsed.filter((e) => keep.includes(e));
  delete json.extensions;
  for (const a of json.animations || []) {
    const channels = [];
    for (const ch of a.channels || []) {
      const t = ch.target || {};
      if (t.path === 'pointer') {
        const p = t.extensions && t.extensions.KHR_animation_pointer && t.extensions.KHR_animation_pointer.pointer;
        const m = typeof p === 'string' && p.match(/^\/nodes\/(\d+)\/rotation$/);
        if (m) channels.push({ sampler: ch.sampler, target: { node: Number(m[1]), path: 'rotation' } });
      } else if (t.node !== undefined) {
        channels.push(ch);
      }
    }
    a.channels = channels;
  }
  // external buffers become data URIs (three fetches them; node's fetch reads data: URLs)
  for (const b of json.buffers || []) {
    if (typeof b.uri === 'string' && !b.uri.startsWith('data:')) {
      const bytes = fs.readFileSync(path.resolve(dir, decodeURIComponent(b.uri)));
      b.uri = 'data:application/octet-stream;base64,' + bytes.toString('base64');
    }
  }
  return json;
}

function toGlb(json, bin) {
  const enc = Buffer.from(JSON.stringify(json), 'utf8');
  const jpad = (4 - (enc.length % 4)) % 4;
  const jchunk = Buffer.concat([enc, Buffer.alloc(jpad, 0x20)]);
  const parts = [null, Buffer.alloc(8), jchunk];
  parts[1].writeUInt32LE(jchunk.length, 0); parts[1].writeUInt32LE(0x4E4F534A, 4);
  if (bin) {
    const bpad = (4 - (bin.length % 4)) % 4;
    const bchunk = Buffer.concat([bin, Buffer.alloc(bpad)]);
    const h = Buffer.alloc(8); h.writeUInt32LE(bchunk.length, 0); h.writeUInt32LE(0x004E4942, 4);
    parts.push(h, bchunk);
  }
  const total = 12 + parts.slice(1).reduce((s, p) => s + p.length, 0);
  parts[0] = Buffer.alloc(12); parts[0].write('glTF', 0, 'latin1');
  parts[0].writeUInt32LE(2, 4); parts[0].writeUInt32LE(total, 8);
  const out = Buffer.concat(parts);
  return out.buffer.slice(out.byteOffset, out.byteOffset + out.length);
}

// three's FileLoader (used for the data: URIs above) reports progress with the DOM's
// ProgressEvent, which node lacks
if (typeof globalThis.ProgressEvent === 'undefined') {
  globalThis.ProgressEvent = class ProgressEvent extends Event {
    constructor(type, init = {}) { super(type); Object.assign(this, init); }
  };
}

async function main() {
  const [file, stepArg] = process.argv.slice(2);
  if (!file || !stepArg) { console.error('usage: node three_tracks.mjs FILE STEP'); process.exit(2); }
  const step = Number(stepArg);
  const { json, bin } = readGltf(file);
  const bytes = toGlb(strip(json, path.dirname(path.resolve(file))), bin);
  await MeshoptDecoder.ready;
  const loader = new GLTFLoader();
  loader.setMeshoptDecoder(MeshoptDecoder);
  const gltf = await loader.parseAsync(bytes, '');
  const out = [];
  for (const clip of gltf.animations) {
    const times = [];
    for (let k = 0; k * step < clip.duration - 1e-9; k++) times.push(k * step);
    times.push(clip.duration);
    const tracks = [];
    for (const track of clip.tracks) {
      if (!track.name.endsWith('.quaternion')) continue;
      const interp = track.createInterpolant(new Float32Array(4));
      const values = times.map((t) => Array.from(interp.evaluate(t)));
      tracks.push({ name: track.name, times, values });
    }
    out.push({ name: clip.name, duration: clip.duration, tracks });
  }
  process.stdout.write(JSON.stringify(out));
}

main().catch((e) => { console.error(`three_tracks: ${e && e.stack || e}`); process.exit(2); });
