// The report page's viewer (pipelines/report_page.py inlines this file as the page's module script).
// Reads the JSON in #report-data: positions as uint16 over the frame's box, colours as sRGB bytes.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const body = document.body;
const msg = document.getElementById('msg');
const data = JSON.parse(document.getElementById('report-data').textContent);
const F = data.frame;

function bytes(s) {
  const bin = atob(s);
  const u = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) u[i] = bin.charCodeAt(i);
  return u;
}
function positions(s) {
  const q = new Uint16Array(bytes(s).buffer);
  const out = new Float32Array(q.length);
  for (let i = 0; i < q.length; i++) out[i] = F.lo[i % 3] + q[i] * F.step;
  return out;
}
const LIN = new Float32Array(256);  // sRGB byte -> linear (three.js's working colour space)
for (let i = 0; i < 256; i++) { const c = i / 255; LIN[i] = c <= 0.04045 ? c / 12.92 : Math.pow((c + 0.055) / 1.055, 2.4); }
function colours(s) {
  const u = bytes(s);
  const out = new Float32Array(u.length);
  for (let i = 0; i < u.length; i++) out[i] = LIN[u[i]];
  return out;
}
function webgl2() {
  try { return !!document.createElement('canvas').getContext('webgl2'); } catch (e) { return false; }
}

function main() {
  const view = document.getElementById('view');
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  view.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(data.colors.background);
  const camera = new THREE.PerspectiveCamera(35, 1, 1e-3, 1e3);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x909090, 1.0));
  const light = new THREE.DirectionalLight(0xffffff, 2.2);
  scene.add(light, light.target);
  const layers = {};
  const fitSample = [];  // positions the camera is fitted to: the mesh's, else the clouds'
  const px = window.devicePixelRatio || 1;

  function keepSample(pos) {
    const n = pos.length / 3, stride = Math.max(1, Math.floor(n / 20000));
    for (let i = 0; i < n; i += stride) fitSample.push(pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]);
  }

  if (data.mesh) {
    const m = data.mesh;
    const g = new THREE.BufferGeometry();
    const pos = positions(m.positions);
    g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
    g.setAttribute('color', new THREE.BufferAttribute(colours(m.colors), 3));
    const ib = bytes(m.index);
    g.setIndex(new THREE.BufferAttribute(m.index_bytes === 4 ? new Uint32Array(ib.buffer) : new Uint16Array(ib.buffer), 1));
    g.computeVertexNormals();
    const nOk = (m.faces - m.invented) * 3;
    g.addGroup(0, nOk, 0);
    g.addGroup(nOk, m.invented * 3, 1);
    const valueMat = new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide });
    const invMat = new THREE.MeshLambertMaterial({ color: new THREE.Color(data.colors.invented), side: THREE.DoubleSide });
    const mesh = new THREE.Mesh(g, [valueMat, invMat]);
    scene.add(mesh);
    keepSample(pos);
    layers.mesh = (on) => { mesh.visible = on; };
    layers.invented = (on) => { mesh.material = [valueMat, on ? invMat : valueMat]; };
  }
  function cloud(d, colourB64, colour, size) {
    const g = new THREE.BufferGeometry();
    const pos = positions(d.positions);
    g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
    let mat;
    if (colourB64) {
      g.setAttribute('color', new THREE.BufferAttribute(colours(colourB64), 3));
      mat = new THREE.PointsMaterial({ size: size * px, sizeAttenuation: false, vertexColors: true });
    } else {
      mat = new THREE.PointsMaterial({ size: size * px, sizeAttenuation: false, color: new THREE.Color(colour) });
    }
    const p = new THREE.Points(g, mat);
    scene.add(p);
    if (!data.mesh) keepSample(pos);
    return p;
  }
  const psize = data.mesh ? 2 : 2.5;
  if (data.points) {
    const p = cloud(data.points, data.points.colors, null, psize);
    layers.points = (on) => { p.visible = on; };
  }
  data.extra.forEach((e, k) => {  // grey, or in its own colour and larger: points marked on the cloud
    const p = cloud(e, null, e.color || '#8a8a96', e.color ? 3 * psize : psize);
    layers['extra' + k] = (on) => { p.visible = on; };
  });
  if (data.normals) {
    const n = data.normals, start = positions(n.positions), dirs = new Int8Array(bytes(n.dirs).buffer);
    const flip = n.flipped ? bytes(n.flipped) : null;
    const pos = new Float32Array(n.count * 6), col = new Float32Array(n.count * 6);
    const ok = new THREE.Color(data.colors.normal), bad = new THREE.Color(data.colors.flipped);
    const s = n.length / 127;
    for (let i = 0; i < n.count; i++) {
      for (let a = 0; a < 3; a++) {
        pos[6 * i + a] = start[3 * i + a];
        pos[6 * i + 3 + a] = start[3 * i + a] + dirs[3 * i + a] * s;
      }
      const c = flip && flip[i] ? bad : ok;
      col.set([c.r, c.g, c.b, c.r, c.g, c.b], 6 * i);
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
    g.setAttribute('color', new THREE.BufferAttribute(col, 3));
    const lines = new THREE.LineSegments(g, new THREE.LineBasicMaterial({ vertexColors: true }));
    scene.add(lines);
    layers.normals = (on) => { lines.visible = on; };
  }
  const tileLines = [];
  if (data.tiles.length) {
    const grp = new THREE.Group();
    for (const t of data.tiles) {
      const [x0, y0, x1, y1] = t.bounds, z = t.z;
      const g = new THREE.BufferGeometry().setFromPoints([
        new THREE.Vector3(x0, y0, z), new THREE.Vector3(x1, y0, z), new THREE.Vector3(x1, y0, z), new THREE.Vector3(x1, y1, z),
        new THREE.Vector3(x1, y1, z), new THREE.Vector3(x0, y1, z), new THREE.Vector3(x0, y1, z), new THREE.Vector3(x0, y0, z)]);
      const l = new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color: t.skipped ? 0x999999 : 0x334455 }));
      grp.add(l);
      tileLines.push(l);
    }
    scene.add(grp);
    layers.tiles = (on) => { grp.visible = on; };
  }

  const controls = new OrbitControls(camera, renderer.domElement);
  controls.screenSpacePanning = true;

  const lightOffset = new THREE.Vector3();
  function render() {  // a key light above and left of the camera, aimed at the target
    const d = camera.position.distanceTo(controls.target);
    lightOffset.set(-0.5 * d, 0.7 * d, 0).applyQuaternion(camera.quaternion);
    light.position.copy(camera.position).add(lightOffset);
    light.target.position.copy(controls.target);
    renderer.render(scene, camera);
  }
  function fit() {
    const dir = new THREE.Vector3(...data.camera.direction).normalize();
    const up = new THREE.Vector3(...data.camera.up).normalize();
    if (Math.abs(dir.dot(up)) > 0.999) up.set(Math.abs(dir.z) < 0.9 ? 0 : 1, 0, Math.abs(dir.z) < 0.9 ? 1 : 0);
    const right = new THREE.Vector3().crossVectors(up, dir).normalize();
    const upv = new THREE.Vector3().crossVectors(dir, right).normalize();
    const ty = Math.tan(camera.fov * Math.PI / 360), tx = ty * camera.aspect;
    let xl = Infinity, xh = -Infinity, yl = Infinity, yh = -Infinity, zl = Infinity, zh = -Infinity;
    const p = new THREE.Vector3();
    const pts = fitSample.length ? fitSample : [0, 0, 0];
    for (let i = 0; i < pts.length; i += 3) {
      p.set(pts[i], pts[i + 1], pts[i + 2]);
      const x = p.dot(right), y = p.dot(upv), z = p.dot(dir);
      xl = Math.min(xl, x); xh = Math.max(xh, x); yl = Math.min(yl, y); yh = Math.max(yh, y); zl = Math.min(zl, z); zh = Math.max(zh, z);
    }
    const xm = (xl + xh) / 2, ym = (yl + yh) / 2, zm = (zl + zh) / 2;
    let dist = 0;
    for (let i = 0; i < pts.length; i += 3) {
      p.set(pts[i], pts[i + 1], pts[i + 2]);
      const x = p.dot(right) - xm, y = p.dot(upv) - ym, z = p.dot(dir) - zm;
      dist = Math.max(dist, z + Math.abs(x) / tx, z + Math.abs(y) / ty);
    }
    const ext = Math.max(xh - xl, yh - yl, zh - zl, 1e-9);
    dist = Math.max(dist * 1.1, ext * 0.05);
    const target = new THREE.Vector3().addScaledVector(right, xm).addScaledVector(upv, ym).addScaledVector(dir, zm);
    camera.up.copy(upv);
    camera.position.copy(target).addScaledVector(dir, dist);
    camera.near = Math.max(dist - ext * 2, dist * 1e-3, 1e-9);
    camera.far = dist + ext * 4;
    camera.updateProjectionMatrix();
    controls.target.copy(target);
    controls.update();
  }
  function resize() {
    const w = Math.max(view.clientWidth, 1), h = Math.max(view.clientHeight, 1);
    renderer.setSize(w, h, false);
    camera.aspect = w / h;
    camera.updateProjectionMatrix();
  }

  const hash = new URLSearchParams(location.hash.slice(1)).get('layers');
  const want = hash === null ? null : hash.split(',');
  document.querySelectorAll('#layers input').forEach((el) => {
    const key = el.dataset.layer, set = layers[key];
    if (want) el.checked = want.includes(key) || (key.startsWith('extra') && want.includes('extra'));
    if (!set) return;
    set(el.checked);
    el.addEventListener('change', () => { set(el.checked); render(); });
  });
  document.querySelectorAll('#tilegrid rect').forEach((r) => {
    const i = Number(r.dataset.i);
    const show = (pin) => {
      document.querySelectorAll('.tileinfo').forEach((d) => { d.hidden = d.id !== 'tile-' + i; });
      if (pin) {
        document.querySelectorAll('#tilegrid rect').forEach((o) => o.classList.toggle('sel', o === r));
        tileLines.forEach((l, k) => l.material.color.set(k === i ? 0xff8800 : (data.tiles[k].skipped ? 0x999999 : 0x334455)));
        render();
      }
    };
    r.addEventListener('mouseenter', () => show(false));
    r.addEventListener('click', () => show(true));
  });
  controls.addEventListener('change', render);
  window.addEventListener('resize', () => { resize(); render(); });
  document.getElementById('reset').addEventListener('click', () => { fit(); render(); });
  resize();
  fit();
  render();
  msg.remove();
  body.dataset.state = 'ready';
}

if (!webgl2()) {
  msg.textContent = 'This browser has no WebGL 2, so the 3D view is off; the figures, stage times and files are beside it.';
  body.dataset.state = 'no-webgl';
} else {
  try {
    main();
  } catch (e) {
    msg.textContent = 'The 3D view failed: ' + e.message + '. The figures, stage times and files are beside it.';
    body.dataset.state = 'error';
    console.error(e);
  }
}
