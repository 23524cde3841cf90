// The glTF of a file without its images, for three.js in Node (no DOM to decode textures):
// material texture references, textures, images and samplers removed. A .glb comes back as
// an ArrayBuffer of the rewritten GLB, a .gltf as its JSON text; both go to GLTFLoader.parse.
// Shared by tests/three_skin.mjs and tests/three_playback.mjs.
import fs from 'node:fs';

export function stripImages(doc) {
  for (const m of doc.materials || []) {
    for (const k of Object.keys(m)) if (k.endsWith('Texture')) delete m[k];
    if (m.pbrMetallicRoughness) {
      delete m.pbrMetallicRoughness.baseColorTexture;
      delete m.pbrMetallicRoughness.metallicRoughnessTexture;
    }
  }
  delete doc.textures; delete doc.images; delete doc.samplers;
  return doc;
}

export function withoutImages(file) {
  const data = fs.readFileSync(file);
  if (data.subarray(0, 4).toString('latin1') !== 'glTF') {   // .gltf (data-URI buffers)
    return JSON.stringify(stripImages(JSON.parse(data.toString('utf8'))));
  }
  const jsonLen = data.readUInt32LE(12);
  const doc = stripImages(JSON.parse(data.subarray(20, 20 + jsonLen).toString('utf8')));
  let json = Buffer.from(JSON.stringify(doc), 'utf8');
  json = Buffer.concat([json, Buffer.alloc((4 - (json.length % 4)) % 4, 0x20)]);
  const rest = data.subarray(20 + jsonLen);
  const head = Buffer.alloc(20);
  head.write('glTF', 0); head.writeUInt32LE(2, 4);
  head.writeUInt32LE(20 + json.length + rest.length, 8);
  head.writeUInt32LE(json.length, 12); head.writeUInt32LE(0x4E4F534A, 16);
  const glb = Buffer.concat([head, json, rest]);
  return glb.buffer.slice(glb.byteOffset, glb.byteOffset + glb.byteLength);
}
