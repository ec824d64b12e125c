// Plays a glTF animation with three.js (GLTFLoader + AnimationMixer, as a web page would) in Node and prints the
// world position of the given nodes at every keyframe, so tests can compare what three.js shows with what was
// written.
//
// Usage: node play_three.mjs FILE.glb ANIMATION_INDEX FPS NODE_INDEX...
// Prints one JSON line: {"frames": T, "positions": {"NODE_INDEX": [[x, y, z] per frame]}}.
// Exit status 3 when the `three` package is not installed (run `npm install` here first).
import { readFile } from 'node:fs/promises';

let THREE, GLTFLoader;
try {
  THREE = await import('three');
  ({ GLTFLoader } = await import('three/examples/jsm/loaders/GLTFLoader.js'));
} catch (e) {
  console.error(`three package not installed (run "npm install" in this folder): ${e.message}`);
  process.exit(3);
}

// Node has no DOM to decode images with; textures do not take part in playback, so image loads return a blank.
THREE.ImageLoader.prototype.load = function (url, onLoad) {
  const image = { width: 1, height: 1 };
  if (onLoad) setTimeout(() => onLoad(image), 0);
  return image;
};
globalThis.self ??= globalThis;

const [file, animArg, fpsArg, ...nodeArgs] = process.argv.slice(2);
if (!file || animArg === undefined || !fpsArg) {
  console.error('usage: node play_three.mjs FILE.glb ANIMATION_INDEX FPS NODE_INDEX...');
  process.exit(2);
}
const bytes = await readFile(file);
const data = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
const gltf = await new Promise((resolve, reject) => new GLTFLoader().parse(data, '', resolve, reject));
const clip = gltf.animations[Number(animArg)];
if (!clip) {
  console.error(`${file}: no animation ${animArg} (it has ${gltf.animations.length})`);
  process.exit(1);
}
const fps = Number(fpsArg);
const mixer = new THREE.AnimationMixer(gltf.scene);
const action = mixer.clipAction(clip);
action.setLoop(THREE.LoopOnce, 1);
action.clampWhenFinished = true;
action.play();
const nodes = await Promise.all(nodeArgs.map((i) => gltf.parser.getDependency('node', Number(i))));
const frames = Math.round(clip.duration * fps) + 1;
const positions = Object.fromEntries(nodeArgs.map((i) => [i, []]));
const v = new THREE.Vector3();
for (let f = 0; f < frames; f++) {
  mixer.setTime(f / fps);
  gltf.scene.updateMatrixWorld(true);
  nodes.forEach((n, k) => {
    n.getWorldPosition(v);
    positions[nodeArgs[k]].push([v.x, v.y, v.z]);
  });
}
console.log(JSON.stringify({ frames, positions }));
