// The demo page: a scan (the bundled sample or a PLY), object boxes, POST /retrieve for the
// ranked CADs and POST /retrieve/scene for the GLB of the placed top-1 CADs.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { PLYLoader } from 'three/addons/loaders/PLYLoader.js';

const $ = (id) => document.getElementById(id);
const COLORS = [0xe6194b, 0x3cb44b, 0x4363d8, 0xf58231, 0x911eb4, 0x008080, 0xf032e6, 0x9a6324];
const state = { points: null, boxes: [], names: {}, scanUp: 'z' };

function setState(name, text) {
  document.body.dataset.state = name;
  const status = $('status');
  status.textContent = text || '';
  status.className = name === 'error' ? 'note error' : 'note';
}

// ---------------------------------------------------------------- 3D view
const view = $('view');
let renderer = null;
try {
  renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
} catch (err) {
  view.textContent = `the 3D view needs WebGL (${err.message})`;
}
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xe8ebf0);
const camera = new THREE.PerspectiveCamera(50, 1, 0.01, 200);
const world = new THREE.Group();  // the scan's frame; turned so that its up axis is three.js's +Y
scene.add(world, new THREE.HemisphereLight(0xffffff, 0x8090a0, 2.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.5);
sun.position.set(3, 6, 4);
scene.add(sun);
const layers = { scan: new THREE.Group(), boxes: new THREE.Group(), cads: new THREE.Group() };
world.add(layers.scan, layers.boxes, layers.cads);
let controls = null;

function render() { if (renderer) renderer.render(scene, camera); }

if (renderer) {
  view.appendChild(renderer.domElement);
  controls = new OrbitControls(camera, renderer.domElement);
  controls.addEventListener('change', render);
  const resize = () => {
    const w = view.clientWidth, h = view.clientHeight;
    renderer.setSize(w, h);
    camera.aspect = w / h;
    camera.updateProjectionMatrix();
    render();
  };
  new ResizeObserver(resize).observe(view);
  resize();
}

function setScanUp(up) {
  state.scanUp = up;
  world.rotation.set(up === 'z' ? -Math.PI / 2 : 0, 0, 0);
  world.updateMatrixWorld(true);
}

function frameView() {
  const box = new THREE.Box3().setFromObject(world);
  if (box.isEmpty()) return;
  const center = box.getCenter(new THREE.Vector3());
  const size = box.getSize(new THREE.Vector3()).length();
  camera.position.copy(center).add(new THREE.Vector3(0.45, 0.6, 0.6).multiplyScalar(size));
  camera.near = size / 200; camera.far = size * 20;
  camera.updateProjectionMatrix();
  if (controls) { controls.target.copy(center); controls.update(); }
  render();
}

function clear(group) {
  for (const child of [...group.children]) {
    group.remove(child);
    child.traverse((o) => { if (o.geometry) o.geometry.dispose(); });
  }
}

// ---------------------------------------------------------------- boxes
// a box as its matrix taking the cube [-1, 1]^3 into the scan's frame
function scan2cadMatrix(m) {
  const [w, x, y, z] = m.trs.rotation;
  const trs = new THREE.Matrix4().compose(new THREE.Vector3(...m.trs.translation),
    new THREE.Quaternion(x, y, z, w).normalize(), new THREE.Vector3(...m.trs.scale));
  return trs.multiply(new THREE.Matrix4().makeTranslation(...m.center))
            .multiply(new THREE.Matrix4().makeScale(...m.bbox));
}

function worldAxisMatrix(b) {
  const turn = b.up === 'z' ? new THREE.Matrix4().makeRotationZ(b.heading)
                            : new THREE.Matrix4().makeRotationY(b.heading);
  return new THREE.Matrix4().makeTranslation(...b.center).multiply(turn)
    .multiply(new THREE.Matrix4().makeScale(b.size[0] / 2, b.size[1] / 2, b.size[2] / 2));
}

function addBox(apiBox, matrix, label) {
  state.boxes.push({ apiBox, matrix, label, use: true });
  drawBoxes();
}

function drawBoxes() {
  clear(layers.boxes);
  const rows = $('boxes').querySelector('tbody');
  rows.textContent = '';
  state.boxes.forEach((b, i) => {
    const color = COLORS[i % COLORS.length];
    const lines = new THREE.LineSegments(new THREE.EdgesGeometry(new THREE.BoxGeometry(2, 2, 2)),
                                         new THREE.LineBasicMaterial({ color }));
    lines.applyMatrix4(b.matrix);
    lines.visible = b.use;
    layers.boxes.add(lines);
    const row = document.createElement('tr');
    const size = new THREE.Vector3().setFromMatrixScale(b.matrix).multiplyScalar(2);
    row.innerHTML = `<td><input type="checkbox" ${b.use ? 'checked' : ''}></td>
      <td><span class="swatch" style="background:#${color.toString(16).padStart(6, '0')}"></span> ${i}</td>
      <td>${size.toArray().map((v) => v.toFixed(2)).join(' × ')} m</td><td>${b.label}</td>`;
    row.querySelector('input').addEventListener('change', (e) => { b.use = e.target.checked; drawBoxes(); });
    rows.appendChild(row);
  });
  $('retrieve').disabled = !(state.points && state.boxes.some((b) => b.use));
  render();
}

// ---------------------------------------------------------------- scans
function showScan(geometry, description) {
  clear(layers.scan); clear(layers.cads);
  state.points = geometry.getAttribute('position').array;
  const material = new THREE.PointsMaterial({ size: 0.025, vertexColors: geometry.hasAttribute('color') });
  if (!geometry.hasAttribute('color')) material.color.set(0x7f8c9c);
  layers.scan.add(new THREE.Points(geometry, material));
  $('scan-info').textContent = `${description}: ${state.points.length / 3} points`;
  frameView();
  drawBoxes();
}

async function categoryNames() {
  try {
    const info = await (await fetch('/index')).json();
    for (const [synset, c] of Object.entries(info.categories || {})) state.names[synset] = c.name;
  } catch (err) { /* names are a nicety: synset ids stand in */ }
}

async function loadSample() {
  setState('loading', 'loading the sample scene…');
  const [ply, annotations] = await Promise.all([
    fetch('/demo/sample/scene.ply').then((r) => r.arrayBuffer()),
    fetch('/demo/sample/full_annotations.json').then((r) => r.json()),
  ]);
  $('scan-up').value = 'z'; setScanUp('z');
  state.boxes = [];
  showScan(new PLYLoader().parse(ply), 'the sample scene (simulated, seeded)');
  for (const m of annotations[0].aligned_models) {
    addBox({ trs: m.trs, bbox: m.bbox, center: m.center }, scan2cadMatrix(m),
           state.names[m.catid_cad] || m.catid_cad);
  }
  frameView();
  setState('scan', `sample loaded: ${state.boxes.length} boxes`);
}

async function loadFile(file) {
  setState('loading', `reading ${file.name}…`);
  try {
    const geometry = new PLYLoader().parse(await file.arrayBuffer());
    setScanUp($('scan-up').value);
    state.boxes = [];
    showScan(geometry, file.name);
    setState('scan', 'enter a box for each object (step 2)');
    $('box-form').open = true;
  } catch (err) { setState('error', `${file.name} is not a PLY file three.js reads: ${err.message}`); }
}

function numbers(id, n) {
  const v = $(id).value.split(/[\s,]+/).filter(Boolean).map(Number);
  if (v.length !== n || v.some((x) => !Number.isFinite(x))) throw new Error(`${id}: give ${n} numbers`);
  return v;
}

// ---------------------------------------------------------------- retrieval
// the scan's points near a box: within a sphere holding the box and the service's crop padding
// (2 of 28 voxels a side by default; up to 1/4 of the box fits), so the answer is that of the
// whole scan, in a fraction of the bytes
function pointsNear(matrix) {
  const e = matrix.elements;  // column-major: the cube's half axes, then the centre
  const cx = e[12], cy = e[13], cz = e[14];
  const half2 = e[0] ** 2 + e[1] ** 2 + e[2] ** 2 + e[4] ** 2 + e[5] ** 2 + e[6] ** 2 + e[8] ** 2 + e[9] ** 2 + e[10] ** 2;
  const r2 = 1.5 * 1.5 * half2;
  const p = state.points, out = [];
  for (let i = 0; i < p.length; i += 3) {
    const dx = p[i] - cx, dy = p[i + 1] - cy, dz = p[i + 2] - cz;
    if (dx * dx + dy * dy + dz * dz <= r2) out.push(p[i], p[i + 1], p[i + 2]);
  }
  // none near: one point far outside, so the service answers its 422 (no point in the box)
  return new Float32Array(out.length ? out : [cx + 10 * (1 + Math.sqrt(r2)), cy, cz]);
}

function base64Of(floats) {
  const bytes = new Uint8Array(floats.buffer);  // little-endian float32, as the API reads them
  let text = '';
  for (let i = 0; i < bytes.length; i += 0x8000) text += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
  return btoa(text);
}

async function post(path, body) {
  const r = await fetch(path, { method: 'POST', headers: { 'content-type': 'application/json' },
                                body: JSON.stringify(body) });
  if (!r.ok) {
    const e = (await r.json().catch(() => ({}))).error || {};
    throw new Error(`${path}: ${r.status} ${e.code || ''} ${e.message || ''}`);
  }
  return r;
}

async function retrieve() {
  const used = state.boxes.filter((b) => b.use);
  const body = { objects: used.map((b) => ({ points: { base64: base64Of(pointsNear(b.matrix)) }, box: b.apiBox })),
                 top_k: Number($('top-k').value) };
  setState('retrieving', `retrieving CADs for ${used.length} objects…`);
  $('retrieve').disabled = true;
  try {
    const answer = await (await post('/retrieve', body)).json();
    showResults(answer, used);
    setState('placing', 'placing the top-1 CADs (POST /retrieve/scene)…');
    const glb = await (await post('/retrieve/scene', body)).arrayBuffer();
    const gltf = await new GLTFLoader().parseAsync(glb, '');
    clear(layers.cads);
    layers.cads.add(gltf.scene);
    // how many objects got a CAD placed (a node object_<i> with meshes below it)
    view.dataset.placed = gltf.scene.children.filter((o) => /^object_\d+$/.test(o.name) && o.children.length).length;
    render();
    await renderThumbnails();
    setState('done', `done: ${answer.results.length} objects, index ${answer.index_version}`);
  } catch (err) {
    setState('error', err.message);
  } finally {
    $('retrieve').disabled = false;
  }
}

function showResults(answer, used) {
  const out = $('results');
  out.textContent = '';
  answer.results.forEach((result, i) => {
    const section = document.createElement('div');
    section.className = 'object';
    section.dataset.object = i;
    const color = COLORS[state.boxes.indexOf(used[i]) % COLORS.length].toString(16).padStart(6, '0');
    section.innerHTML = `<h3><span class="swatch" style="background:#${color}"></span>
      object ${i} · box label: ${used[i].label} · confidence
      <span class="confidence">${result.confidence.toFixed(2)}</span></h3><div class="matches"></div>`;
    for (const w of result.warnings) section.insertAdjacentHTML('beforeend', `<p class="note">${w}</p>`);
    const row = section.querySelector('.matches');
    if (!result.matches.length) row.textContent = 'no match above min_score';
    for (const m of result.matches) {
      const card = document.createElement('div');
      card.className = m.rank === 1 ? 'match top' : 'match';
      card.dataset.cadId = m.cad_id;
      card.innerHTML = `<img alt="${m.category} ${m.cad_id}" data-cad="${m.cad_id}">
        <div><b>#${m.rank}</b> <span class="category">${m.category}</span></div>
        <div>score <span class="score">${m.score.toFixed(3)}</span></div>
        <div class="bar"><div style="width:${(100 * m.score).toFixed(0)}%"></div></div>
        <div class="id">${m.cad_id}</div>`;
      row.appendChild(card);
    }
    out.appendChild(section);
  });
}

// ---------------------------------------------------------------- thumbnails
// every match drawn by one offscreen renderer from its GLB (GET /cads/{id}/mesh?format=glb,
// with the catalog's materials); one WebGL context for all, as browsers cap their number
let thumbs = null;
const thumbCache = new Map();

async function thumbnail(cadId) {
  if (thumbCache.has(cadId)) return thumbCache.get(cadId);
  if (!thumbs) {
    const r = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    r.setSize(140, 140);
    const s = new THREE.Scene();
    s.background = new THREE.Color(0xeef0f3);
    s.add(new THREE.HemisphereLight(0xffffff, 0x707880, 2.4));
    const d = new THREE.DirectionalLight(0xffffff, 1.4);
    d.position.set(2, 3, 2.5);
    s.add(d);
    thumbs = { renderer: r, scene: s, camera: new THREE.PerspectiveCamera(35, 1, 0.01, 10) };
  }
  const r = await fetch(`/cads/${cadId}/mesh?format=glb`);
  if (!r.ok) throw new Error(`mesh of ${cadId}: ${r.status}`);
  const gltf = await new GLTFLoader().parseAsync(await r.arrayBuffer(), '');
  const model = gltf.scene;
  const box = new THREE.Box3().setFromObject(model);
  const size = box.getSize(new THREE.Vector3()).length();
  const center = box.getCenter(new THREE.Vector3());
  // the CAD frame's front is -Z: look from the front-right, a little above
  thumbs.camera.position.copy(center).add(new THREE.Vector3(0.9, 0.7, -1.3).normalize().multiplyScalar(size * 1.5));
  thumbs.camera.lookAt(center);
  thumbs.scene.add(model);
  thumbs.renderer.render(thumbs.scene, thumbs.camera);
  const url = thumbs.renderer.domElement.toDataURL('image/png');
  thumbs.scene.remove(model);
  model.traverse((o) => { if (o.geometry) o.geometry.dispose(); });
  thumbCache.set(cadId, url);
  return url;
}

async function renderThumbnails() {
  for (const img of document.querySelectorAll('#results img[data-cad]')) {
    try {
      img.src = await thumbnail(img.dataset.cad);
      img.dataset.rendered = '1';
    } catch (err) {
      img.alt = `no picture: ${err.message}`;
    }
  }
}

// ---------------------------------------------------------------- wiring
$('load-sample').addEventListener('click', () => loadSample().catch((e) => setState('error', e.message)));
$('ply-file').addEventListener('change', (e) => { if (e.target.files[0]) loadFile(e.target.files[0]); });
$('scan-up').addEventListener('change', (e) => { setScanUp(e.target.value); frameView(); });
$('retrieve').addEventListener('click', retrieve);
$('add-box').addEventListener('click', () => {
  try {
    const b = { center: numbers('bx-center', 3), size: numbers('bx-size', 3),
                heading: numbers('bx-heading', 1)[0] * Math.PI / 180, up: state.scanUp };
    if (b.size.some((v) => v <= 0)) throw new Error('sizes must be > 0');
    addBox(b, worldAxisMatrix(b), 'entered');
  } catch (err) { setState('error', err.message); }
});
setScanUp('z');
$('boot').hidden = true;
categoryNames().then(() => setState('ready', 'load a scan to begin'));
