// The legibml viewer: the workspace of /api/scene in three.js, plain 3-D or an immersive AR session (WebXR).
//
// The workspace frame is metres with x, y on the table (or floor) and z up; three.js, like glTF, has y up:
// a workspace point (x, y, z) is drawn at (x, z, -y), as `legibml export --format glb` writes it.
//
// URL parameters: state=K shows task state K (numbered from 1, as the panel does), view=top looks straight down with an
// orthographic camera fitted to the workspace, hud=0 hides the panel.

import * as THREE from './vendor/three.module.js';
import { ARButton } from './vendor/ARButton.js';

const SLAB = 0.01;           // thickness of the table slab, metres (as ar.py)
const DONE_COLOR = 0x8a8a8a; // items whose subtask is done
const BARRIER_OPACITY = 0.55;
const POLL_MS = 100;         // how often the page asks for the predictor's latest belief

const params = new URLSearchParams(location.search);
const data = await (await fetch('api/scene')).json();
const message = data.message;
const states = data.states;
const [[x0, y0], [x1, y1]] = message.bounds;
const span = Math.max(x1 - x0, y1 - y0);
const centre = new THREE.Vector3((x0 + x1) / 2, 0, -(y0 + y1) / 2);

/** A workspace point as a three.js point. */
function at(x, y, z = 0) {
  return new THREE.Vector3(x, z, -y);
}

/** A vertical prism over a workspace polygon from z = bottom to z = top, in three.js axes. */
function prism(polygon, bottom, top) {
  const shape = new THREE.Shape(polygon.map(([x, y]) => new THREE.Vector2(x, y)));
  const geometry = new THREE.ExtrudeGeometry(shape, { depth: top - bottom, bevelEnabled: false });
  geometry.rotateX(-Math.PI / 2); // shape (x, y, z) -> (x, z, -y)
  geometry.translate(0, bottom, 0);
  return geometry;
}

// ---------------------------------------------------------------- the scene
const renderer = new THREE.WebGLRenderer({ antialias: true, alpha: true });
renderer.setPixelRatio(window.devicePixelRatio);
renderer.setSize(window.innerWidth, window.innerHeight);
renderer.setClearColor(0x1d2026, 1);
renderer.xr.enabled = true;
document.body.appendChild(renderer.domElement);

const world = new THREE.Scene();
world.add(new THREE.HemisphereLight(0xffffff, 0x444444, 2.0));
const sun = new THREE.DirectionalLight(0xffffff, 1.5);
sun.position.set(-1, 2, 1.5);
world.add(sun);

// Outside an AR session the page renders when something changes; in one, every frame (setAnimationLoop).
let pending = false;
function render() {
  pending = false;
  renderer.render(world, camera);
}
function requestRender() {
  if (!pending && !renderer.xr.isPresenting) {
    pending = true;
    requestAnimationFrame(render);
  }
}

const workspace = new THREE.Group(); // the workspace frame: placed by the two-corner anchoring in AR
world.add(workspace);

const table = new THREE.Mesh(prism([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], -SLAB, 0),
                             new THREE.MeshLambertMaterial({ color: 0xd9c8a9 }));
workspace.add(table);

const items = new Map(); // id -> {mesh, bar (the belief's), color, label}
for (const item of message.items) {
  const [[x, y], [w, d]] = [item.position, item.size];
  const height = Math.min(w, d);
  const geometry = item.shape === 'circle'
    ? new THREE.CylinderGeometry(w / 2, w / 2, height, 32).translate(0, height / 2, 0)
    : new THREE.BoxGeometry(w, height, d).translate(0, height / 2, 0);
  const mesh = new THREE.Mesh(geometry, new THREE.MeshLambertMaterial({ color: item.color, transparent: true }));
  mesh.position.copy(at(x, y));
  mesh.rotation.y = ((item.angle || 0) * Math.PI) / 180; // about the workspace's z, counter-clockwise from above
  workspace.add(mesh);
  const bar = new THREE.Mesh(new THREE.BoxGeometry(w / 3, 1, w / 3).translate(0, 0.5, 0),
                             new THREE.MeshLambertMaterial({ color: item.color }));
  bar.position.copy(at(x, y, height));
  bar.visible = false;
  workspace.add(bar);
  items.set(item.id, { mesh, bar, color: new THREE.Color(item.color), label: item.label || item.id });
}

for (const obstacle of message.obstacles) {
  workspace.add(new THREE.Mesh(prism(obstacle.polygon, 0, obstacle.height),
                               new THREE.MeshLambertMaterial({ color: 0x808080 })));
}

const shown = new THREE.Group(); // the current state's barriers and paths
workspace.add(shown);

/** Barriers: translucent prisms in their fill colour (cyan), their edges as lines in the edge colour (red). */
function addBarriers(barriers) {
  for (const barrier of barriers) {
    const geometry = prism(barrier.polygon, 0, barrier.height);
    const fill = new THREE.MeshBasicMaterial({ color: barrier.colors.fill, transparent: true,
                                               opacity: BARRIER_OPACITY, depthWrite: false,
                                               side: THREE.DoubleSide });
    shown.add(new THREE.Mesh(geometry, fill));
    const edges = new THREE.LineSegments(new THREE.EdgesGeometry(geometry),
                                         new THREE.LineBasicMaterial({ color: barrier.colors.edge, transparent: true }));
    edges.renderOrder = 1; // drawn after the translucent fills, so over them
    shown.add(edges);
  }
}

/** The human model's optimal paths to the valid goals, just above the table, in the goals' colours. */
function addPaths(state) {
  const lift = 0.003 * span;
  for (const [goal, points] of Object.entries(state.paths)) {
    const line = points.map((p) => at(p[0], p[1], (p[2] || 0) + lift));
    shown.add(new THREE.Line(new THREE.BufferGeometry().setFromPoints(line),
                             new THREE.LineBasicMaterial({ color: items.get(goal).color })));
  }
  const marker = new THREE.Mesh(new THREE.SphereGeometry(0.012 * span, 16, 8),
                                new THREE.MeshLambertMaterial({ color: 0xffffff }));
  marker.position.copy(at(state.start[0], state.start[1], 0.012 * span));
  shown.add(marker);
}

// ------------------------------------------------------------------ camera
const aspect = () => window.innerWidth / window.innerHeight;
let camera;
const orbit = { azimuth: 0, elevation: 0.9, distance: 1.1 * span };

/** The perspective camera on its orbit around the workspace's centre (from the person's side at azimuth 0). */
function placeCamera() {
  const { azimuth, elevation, distance } = orbit;
  camera.position.set(centre.x + distance * Math.cos(elevation) * Math.sin(azimuth),
                      distance * Math.sin(elevation),
                      centre.z + distance * Math.cos(elevation) * Math.cos(azimuth));
  camera.lookAt(centre);
}

/** The top view's frustum: the workspace fills 1/1.1 of the side that limits it. */
function fitTop() {
  const half = 0.55 * Math.max(y1 - y0, (x1 - x0) / aspect());
  Object.assign(camera, { left: -half * aspect(), right: half * aspect(), top: half, bottom: -half });
  camera.updateProjectionMatrix();
}

if (params.get('view') === 'top') {
  // Straight down, screen up = the workspace's +y.
  camera = new THREE.OrthographicCamera(-1, 1, 1, -1, 0.01, 100 * span);
  fitTop();
  camera.position.set(centre.x, 10 * span, centre.z);
  camera.up.set(0, 0, -1);
  camera.lookAt(centre);
} else {
  camera = new THREE.PerspectiveCamera(50, aspect(), 0.01 * span, 100 * span);
  placeCamera();
  let drag = null;
  renderer.domElement.addEventListener('pointerdown', (event) => { drag = [event.clientX, event.clientY]; });
  window.addEventListener('pointerup', () => { drag = null; });
  window.addEventListener('pointermove', (event) => {
    if (!drag) return;
    orbit.azimuth -= (event.clientX - drag[0]) * 0.01;
    orbit.elevation = Math.min(Math.max(orbit.elevation + (event.clientY - drag[1]) * 0.01, 0.05), 1.55);
    drag = [event.clientX, event.clientY];
    placeCamera();
    requestRender();
  });
  renderer.domElement.addEventListener('wheel', (event) => {
    orbit.distance = Math.min(Math.max(orbit.distance * Math.exp(event.deltaY * 0.001), 0.2 * span), 5 * span);
    placeCamera();
    requestRender();
  }, { passive: true });
}

window.addEventListener('resize', () => {
  renderer.setSize(window.innerWidth, window.innerHeight);
  if (camera.isPerspectiveCamera) {
    camera.aspect = aspect();
    camera.updateProjectionMatrix();
  } else {
    fitTop();
  }
  requestRender();
});

// ------------------------------------------------------------ task states
const hud = document.getElementById('hud');
if (params.get('hud') === '0') hud.style.display = 'none';
document.getElementById('title').textContent = message.scene || 'legibml viewer';
document.getElementById('model').textContent = `human model: ${data.model}`;

let current = 0;
let belief = null;

/** Show task state k: its barriers, paths, done items greyed, the valid goals listed. */
function showState(k) {
  current = Math.min(Math.max(k, 0), states.length - 1);
  const state = states[current];
  for (const child of [...shown.children]) {
    shown.remove(child);
    child.geometry.dispose();
    child.material.dispose();
  }
  addBarriers(state.barriers);
  addPaths(state);
  for (const [id, item] of items) {
    const done = state.done.includes(id);
    item.mesh.material.color.set(done ? DONE_COLOR : item.color);
    item.mesh.material.opacity = done ? 0.5 : 1;
  }
  document.getElementById('state').textContent =
    `state ${current + 1} of ${states.length}: done {${state.done.join(', ')}}`;
  document.getElementById('goals').textContent = `valid goals: ${state.valid.join(', ')}` +
    (state.barriers_from === 'state' ? ' (barriers of this state)' : '');
  showBelief();
  requestRender();
}

/** The live belief: a bar over each valid goal as tall as its probability, and the numbers in the panel. */
function showBelief() {
  const list = document.getElementById('belief');
  list.replaceChildren();
  for (const item of items.values()) item.bar.visible = false;
  if (!belief) return;
  for (const [id, p] of Object.entries(belief.probabilities)) {
    const item = items.get(id);
    if (!item) continue;
    item.bar.visible = p > 0;
    item.bar.scale.y = Math.max(p, 1e-3) * 0.25 * span;
    const row = document.createElement('div');
    const bar = document.createElement('span');
    bar.className = 'bar';
    bar.style.width = `${Math.round(80 * p)}px`;
    bar.style.background = `#${item.color.getHexString()}`;
    row.textContent = `${item.label} ${p.toFixed(2)}` + (belief.committed === id ? ' (committed)' : '');
    row.appendChild(bar);
    list.appendChild(row);
  }
}

/** The state a live feed is in: the one with the most subtasks done among those whose done set it has done. */
function liveState(done) {
  let best = 0;
  states.forEach((state, k) => {
    const reached = state.done.every((id) => done.includes(id));
    const last = state.last === null || state.last === done[done.length - 1];
    if (reached && last && state.done.length >= states[best].done.length) best = k;
  });
  return best;
}

document.getElementById('prev').onclick = () => showState(current - 1);
document.getElementById('next').onclick = () => showState(current + 1);
window.addEventListener('keydown', (event) => {
  if (event.key === 'ArrowLeft') showState(current - 1);
  if (event.key === 'ArrowRight') showState(current + 1);
});
showState((Number.parseInt(params.get('state'), 10) || 1) - 1);

/** Follow the predictor: poll the server's snapshot of its stream until the stream ends. */
async function follow(seq = -1) {
  try {
    const snapshot = await (await fetch('api/live')).json();
    if (snapshot.seq !== seq) {
      belief = snapshot.belief;
      document.getElementById('error').textContent = snapshot.error || '';
      const k = liveState(snapshot.done);
      if (k !== current) {
        showState(k);
      } else {
        showBelief();
        requestRender();
      }
    }
    if (snapshot.ended) return;
    setTimeout(() => follow(snapshot.seq), POLL_MS);
  } catch {
    document.getElementById('error').textContent = 'lost the server; reload the page';
  }
}
if (data.live) follow();

// ---------------------------------------------------------- AR (WebXR)
// Anchoring, as the AR message's frame.anchor says: touch the first anchor corner of the real workspace with a
// controller (or hand) and select, then the second; the first fixes the origin, the second the direction of x.
const anchorPoints = message.frame.anchor.points.map(([x, y]) => at(x, y));
const controller = renderer.xr.getController(0);
world.add(controller);
let marked = [];

function placeWorkspace() {
  const [p, q] = marked;
  const direction = new THREE.Vector3().subVectors(q, p).setY(0).normalize();
  workspace.rotation.set(0, Math.atan2(-direction.z, direction.x), 0);
  const offset = anchorPoints[0].clone().applyEuler(workspace.rotation);
  workspace.position.subVectors(p, offset);
}

function anchorHint() {
  const [[ax, ay], [bx, by]] = message.frame.anchor.points;
  const next = marked.length === 0 ? `(${ax}, ${ay})` : `(${bx}, ${by})`;
  document.getElementById('anchor').textContent = marked.length < 2
    ? `anchor: touch the workspace corner ${next} and select`
    : 'anchored (select twice more to anchor again)';
}

controller.addEventListener('select', () => {
  if (marked.length === 2) marked = [];
  marked.push(new THREE.Vector3().setFromMatrixPosition(controller.matrixWorld));
  if (marked.length === 2) placeWorkspace();
  anchorHint();
});

renderer.xr.addEventListener('sessionstart', () => {
  renderer.setAnimationLoop(render);
  renderer.setClearAlpha(0); // the real world shows through
  table.visible = false; // the real table is there
  marked = [];
  // Until anchored: the workspace's near edge 0.4 m ahead of the viewer and 0.4 m below the eyes (ARButton asks
  // for the 'local' reference space, whose origin is where the viewer's head starts).
  workspace.rotation.set(0, 0, 0);
  workspace.position.set(-centre.x, -0.4, -0.4 + y0);
  anchorHint();
});
renderer.xr.addEventListener('sessionend', () => {
  renderer.setAnimationLoop(null);
  renderer.setClearAlpha(1);
  requestRender();
  table.visible = true;
  workspace.position.set(0, 0, 0);
  workspace.rotation.set(0, 0, 0);
  document.getElementById('anchor').textContent = '';
});

if (!window.isSecureContext) {
  document.getElementById('anchor').textContent = 'AR needs HTTPS (legibml view --cert/--key) or localhost';
} else if (navigator.xr && await navigator.xr.isSessionSupported('immersive-ar').catch(() => false)) {
  document.body.appendChild(ARButton.createButton(renderer, { optionalFeatures: ['dom-overlay'],
                                                              domOverlay: { root: hud } }));
}

requestRender();
