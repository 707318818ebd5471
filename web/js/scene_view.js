// The 3-D view: terrain surface, obstacle octree voxels and the last scan, in the map frame
// (z up, metres). It renders on demand (data arrived, camera moved), not every frame: the
// machine it runs next to is busy mapping.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

// The canvas background (sRGB, as it lands in the drawing buffer).
const BACKGROUND = 0x0d0f12;
const BACKGROUND_RGB = [0x0d, 0x0f, 0x12];

// Point label codes (ARCHITECTURE, Label codes) → colour.
export const LABEL_COLOURS = {
  0: 0x8a8a8a, // unclassified
  1: 0x3fbf5f, // ground
  2: 0xff3b30, // obstacle
  3: 0x00e5ff, // below-ground outlier
};

// Voxel heights: the upper part of matplotlib's "plasma" (blue-violet → pink → orange →
// yellow); it keeps away from the label colours of the points (green, red, cyan).
const RAMP = [
  [0.0, [0.28, 0.12, 0.66]],
  [0.25, [0.55, 0.04, 0.65]],
  [0.5, [0.8, 0.28, 0.47]],
  [0.75, [0.97, 0.58, 0.25]],
  [1.0, [0.94, 0.98, 0.13]],
];

function ramp(t, out) {
  t = Math.min(1, Math.max(0, t));
  for (let k = 1; k < RAMP.length; ++k) {
    if (t <= RAMP[k][0]) {
      const [t0, c0] = RAMP[k - 1];
      const [t1, c1] = RAMP[k];
      const u = (t - t0) / (t1 - t0);
      out[0] = c0[0] + (c1[0] - c0[0]) * u;
      out[1] = c0[1] + (c1[1] - c0[1]) * u;
      out[2] = c0[2] + (c1[2] - c0[2]) * u;
      return out;
    }
  }
  return out;
}

// OpenCV's turbo ramp, sampled at the stops the map legend draws (web/css/viewer.css), for
// the terrain: the tiles' encoding=color uses the same ramp.
const TURBO = ['#30123b', '#4686fb', '#1ae4b6', '#a2fc3c', '#fabb39', '#e4460a', '#7a0403'].map((h) => [
  parseInt(h.slice(1, 3), 16) / 255,
  parseInt(h.slice(3, 5), 16) / 255,
  parseInt(h.slice(5, 7), 16) / 255,
]);

export function turbo(t, out) {
  t = Math.min(1, Math.max(0, t)) * (TURBO.length - 1);
  const k = Math.min(TURBO.length - 2, Math.floor(t));
  const u = t - k;
  for (let c = 0; c < 3; ++c) out[c] = TURBO[k][c] + (TURBO[k + 1][c] - TURBO[k][c]) * u;
  return out;
}

// Robust range of values (2nd to 98th percentile of a sample), so one stray voxel does not wash
// out the colours.
function robustRange(values) {
  const finite = values.filter(Number.isFinite);
  if (finite.length === 0) return [0, 1];
  finite.sort((a, b) => a - b);
  const lo = finite[Math.floor(0.02 * (finite.length - 1))];
  const hi = finite[Math.ceil(0.98 * (finite.length - 1))];
  return hi > lo ? [lo, hi] : [lo - 0.5, lo + 0.5];
}

// True when WebGL runs on a CPU rasterizer.
function softwareRenderer() {
  try {
    const gl = document.createElement('canvas').getContext('webgl2') || document.createElement('canvas').getContext('webgl');
    if (!gl) return false;
    const info = gl.getExtension('WEBGL_debug_renderer_info');
    const name = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
    gl.getExtension('WEBGL_lose_context')?.loseContext();
    return /swiftshader|llvmpipe|softpipe|software/i.test(name);
  } catch (_) {
    return false;
  }
}

export class SceneView {
  constructor(element) {
    this.element = element;
    // preserveDrawingBuffer: the browser test reads the canvas back after drawing. On a software
    // rasterizer (no GPU: SwiftShader, llvmpipe) multisampling costs more than the whole map.
    this.software = softwareRenderer();
    this.renderer = new THREE.WebGLRenderer({ antialias: !this.software, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(this.software ? 1 : Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.setClearColor(new THREE.Color(BACKGROUND), 1);
    element.appendChild(this.renderer.domElement);

    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(55, 1, 0.1, 2000);
    this.camera.up.set(0, 0, 1);
    this.camera.position.set(-35, -35, 40);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.target.set(0, 0, 0);
    this.controls.screenSpacePanning = false;
    this.controls.maxPolarAngle = Math.PI * 0.49;
    this.controls.addEventListener('change', () => this.requestRender());
    // Called when the user has moved the view (a drag ended, lookAt): the obstacle voxels of the
    // new place are asked for.
    this.onViewMoved = null;
    this.controls.addEventListener('end', () => this.onViewMoved && this.onViewMoved());

    this.scene.add(new THREE.HemisphereLight(0xdde8ff, 0x30281c, 1.4));
    this.sun = new THREE.DirectionalLight(0xffffff, 1.6);
    this.sun.position.set(-0.4, -0.6, 1.0);
    this.scene.add(this.sun);

    this.terrain = null;
    this.farTerrain = null; // the map beyond the live window (far_terrain.js), coarser
    this.voxels = null;
    this.points = null;
    this.pathLine = null;
    this.vehicle = new THREE.Mesh(
      new THREE.ConeGeometry(0.9, 2.2, 16).rotateX(Math.PI / 2),
      new THREE.MeshLambertMaterial({ color: 0xffd23f, emissive: 0x332200 }),
    );
    this.vehicle.visible = false;
    this.scene.add(this.vehicle);
    this.vehiclePosition = null;

    // What was drawn, for the browser test and the page's own readouts.
    this.stats = { voxels: 0, points: 0, terrainCells: 0, terrainTriangles: 0, farTerrainCells: 0, farTerrainTriangles: 0, terrainColouring: 'height', renders: 0 };
    this.visibility = { terrain: true, voxels: true, points: true };

    this.pending = false;
    new ResizeObserver(() => this.resize()).observe(element);
    this.resize();
  }

  resize() {
    const w = Math.max(1, this.element.clientWidth);
    const h = Math.max(1, this.element.clientHeight);
    this.renderer.setSize(w, h, true);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.requestRender();
  }

  requestRender() {
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      this.render();
    });
  }

  render() {
    const t = performance.now();
    this.renderer.render(this.scene, this.camera);
    this.stats.renders += 1;
    this.stats.renderMs = Math.round(performance.now() - t);
  }

  setVisible(what, on) {
    this.visibility[what] = on;
    const object = this[what];
    if (object) object.visible = on;
    if (what === 'terrain' && this.farTerrain) this.farTerrain.visible = on;
    this.requestRender();
  }

  // Terrain surface from a placed heightmap (heightmap.js): one vertex per known cell, two
  // triangles per 2×2 block of known cells, shaded by the sun. Coloured like the map's legend:
  // by height over the legend's absolute range, or by confidence (0–1), with the same turbo ramp
  // as the tiles, so a colour means the same in both views.
  setTerrain(hm, colouring = this.terrainColouring) {
    this.terrainData = hm;
    this.terrainColouring = colouring || { mode: 'height' };
    const triangles = this.setSurface('terrain', hm);
    this.stats.terrainCells = hm.known;
    this.stats.terrainTriangles = triangles;
  }

  // The map beyond the live window (far_terrain.js: coarser tiles, the window's square left
  // out), drawn and coloured like the window's surface; `hm.confidence` its confidence layer.
  setFarTerrain(hm) {
    this.farTerrainData = hm;
    const triangles = this.setSurface('farTerrain', hm);
    this.stats.farTerrainCells = hm.known;
    this.stats.farTerrainTriangles = triangles;
    this.stats.farTerrainZoom = hm.zoom;
  }

  // Builds (or rebuilds) the mesh this[name] from a placed heightmap; returns its triangles.
  setSurface(name, hm) {
    const { width, height, heights } = hm;
    const positions = new Float32Array(width * height * 3);
    for (let i = 0; i < height; ++i) {
      for (let j = 0; j < width; ++j) {
        const k = i * width + j;
        const [x, y] = hm.centre(i, j);
        const z = heights[k];
        positions[3 * k] = x;
        positions[3 * k + 1] = y;
        positions[3 * k + 2] = Number.isFinite(z) ? z : 0;
      }
    }
    const index = [];
    for (let i = 0; i + 1 < height; ++i) {
      for (let j = 0; j + 1 < width; ++j) {
        const a = i * width + j;
        const b = a + 1;
        const c = a + width;
        const d = c + 1;
        const ka = Number.isFinite(heights[a]);
        const kb = Number.isFinite(heights[b]);
        const kc = Number.isFinite(heights[c]);
        const kd = Number.isFinite(heights[d]);
        // Row i+1 is south of row i; (a, c, b) and (b, c, d) wind counter-clockwise seen from +z.
        if (ka && kb && kc) index.push(a, c, b);
        if (kb && kc && kd) index.push(b, c, d);
      }
    }
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(positions, 3));
    geometry.setAttribute('color', new THREE.BufferAttribute(this.terrainColours(hm), 3));
    geometry.setIndex(index);
    geometry.computeVertexNormals();
    if (this[name]) {
      this[name].geometry.dispose();
      this[name].geometry = geometry;
    } else {
      this[name] = new THREE.Mesh(
        geometry,
        new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide }),
      );
      this.scene.add(this[name]);
    }
    this[name].visible = this.visibility.terrain;
    this.requestRender();
    return index.length / 3;
  }

  // Per-vertex colours of the terrain for the current colouring: {mode: 'height', lo, hi} (the
  // legend's range; without one, the heights' own 2–98 % range) or {mode: 'confidence',
  // confidence: Float32Array per pixel of the heightmap, or the heightmap's own `confidence`}.
  // Unknown values are grey.
  terrainColours(hm) {
    const { heights } = hm;
    const c = this.terrainColouring;
    const colours = new Float32Array(heights.length * 3);
    let lo = Number(c.lo);
    let hi = Number(c.hi);
    if (c.mode !== 'confidence' && !(Number.isFinite(lo) && Number.isFinite(hi) && hi > lo)) {
      [lo, hi] = robustRange(Array.from(heights.filter((_, i) => i % 7 === 0)));
    }
    const rgb = [0, 0, 0];
    const confidence = hm.confidence || c.confidence;
    for (let k = 0; k < heights.length; ++k) {
      const v = c.mode === 'confidence' ? (confidence ? confidence[k] : NaN) : heights[k];
      if (!Number.isFinite(v)) {
        rgb[0] = rgb[1] = rgb[2] = 0.55;
      } else {
        turbo(c.mode === 'confidence' ? v : (v - lo) / (hi - lo), rgb);
      }
      colours[3 * k] = rgb[0];
      colours[3 * k + 1] = rgb[1];
      colours[3 * k + 2] = rgb[2];
    }
    return colours;
  }

  // New colouring of the terrain already shown (the legend changed, or height ↔ confidence).
  recolourTerrain(colouring) {
    this.terrainColouring = colouring;
    this.stats.terrainColouring = colouring.mode;
    if (this.terrain && this.terrainData) {
      this.terrain.geometry.setAttribute('color', new THREE.BufferAttribute(this.terrainColours(this.terrainData), 3));
    }
    if (this.farTerrain && this.farTerrainData) {
      this.farTerrain.geometry.setAttribute('color', new THREE.BufferAttribute(this.terrainColours(this.farTerrainData), 3));
    }
    this.requestRender();
  }

  // Occupied voxels (centre x, y, z, edge) as one InstancedMesh of unit boxes, coloured by z.
  setVoxels({ count, data }) {
    if (!this.voxels || this.voxels.instanceMatrix.count < count) {
      if (this.voxels) {
        this.scene.remove(this.voxels);
        this.voxels.dispose();
      }
      const capacity = Math.max(1024, Math.ceil(count * 1.5));
      this.voxels = new THREE.InstancedMesh(
        new THREE.BoxGeometry(1, 1, 1),
        new THREE.MeshLambertMaterial({ color: 0xffffff }),
        capacity,
      );
      this.voxels.setColorAt(0, new THREE.Color(1, 1, 1)); // allocates instanceColor
      this.voxels.frustumCulled = false;
      this.scene.add(this.voxels);
    }
    const zs = [];
    for (let i = 0; i < count; i += Math.max(1, Math.floor(count / 5000))) zs.push(data[4 * i + 2]);
    const [lo, hi] = robustRange(zs);
    this.voxelRange = [lo, hi];
    const m = new THREE.Matrix4();
    const colour = new THREE.Color();
    const rgb = [0, 0, 0];
    for (let i = 0; i < count; ++i) {
      const x = data[4 * i];
      const y = data[4 * i + 1];
      const z = data[4 * i + 2];
      // A hair smaller than the voxel so neighbours stay distinguishable.
      const s = data[4 * i + 3] * 0.92;
      m.makeScale(s, s, s).setPosition(x, y, z);
      this.voxels.setMatrixAt(i, m);
      ramp((z - lo) / (hi - lo), rgb);
      this.voxels.setColorAt(i, colour.setRGB(rgb[0], rgb[1], rgb[2]));
    }
    this.voxels.count = count;
    this.voxels.instanceMatrix.needsUpdate = true;
    if (this.voxels.instanceColor) this.voxels.instanceColor.needsUpdate = true;
    this.voxels.visible = this.visibility.voxels;
    this.stats.voxels = count;
    this.requestRender();
  }

  // The last scan's points (x, y, z, label code), coloured by label.
  setPoints({ count, data }) {
    const positions = new Float32Array(count * 3);
    const colours = new Float32Array(count * 3);
    const palette = {};
    for (const [code, hex] of Object.entries(LABEL_COLOURS)) palette[code] = new THREE.Color(hex);
    const counts = { 0: 0, 1: 0, 2: 0, 3: 0 };
    for (let i = 0; i < count; ++i) {
      positions[3 * i] = data[4 * i];
      positions[3 * i + 1] = data[4 * i + 1];
      positions[3 * i + 2] = data[4 * i + 2];
      const code = Math.round(data[4 * i + 3]);
      const c = palette[code] || palette[0];
      counts[code in counts ? code : 0] += 1;
      colours[3 * i] = c.r;
      colours[3 * i + 1] = c.g;
      colours[3 * i + 2] = c.b;
    }
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(positions, 3));
    geometry.setAttribute('color', new THREE.BufferAttribute(colours, 3));
    if (this.points) {
      this.points.geometry.dispose();
      this.points.geometry = geometry;
    } else {
      this.points = new THREE.Points(
        geometry,
        new THREE.PointsMaterial({ size: 2, sizeAttenuation: false, vertexColors: true }),
      );
      this.scene.add(this.points);
    }
    this.points.visible = this.visibility.points;
    this.stats.points = count;
    this.stats.pointLabels = counts;
    this.requestRender();
  }

  setPath(points) {
    const geometry = new THREE.BufferGeometry().setFromPoints(points.map((p) => new THREE.Vector3(p[0], p[1], p[2])));
    if (this.pathLine) {
      this.pathLine.geometry.dispose();
      this.pathLine.geometry = geometry;
    } else {
      this.pathLine = new THREE.Line(geometry, new THREE.LineBasicMaterial({ color: 0xffd23f }));
      this.pathLine.frustumCulled = false;
      this.scene.add(this.pathLine);
    }
    this.requestRender();
  }

  // Moves the vehicle marker; the camera follows it (keeping the user's angle and distance).
  setVehicle(v) {
    if (!v || !Number.isFinite(v.x) || !Number.isFinite(v.y)) return;
    const p = new THREE.Vector3(v.x, v.y, Number.isFinite(v.z) ? v.z : 0);
    if (this.vehiclePosition && this.vehiclePosition.equals(p)) return; // nothing to redraw
    if (!this.vehiclePosition) {
      this.vehiclePosition = p.clone();
      this.lookAtVehicle();
    } else {
      const delta = p.clone().sub(this.vehiclePosition);
      this.camera.position.add(delta);
      this.controls.target.add(delta);
      this.vehiclePosition.copy(p);
      this.controls.update();
    }
    this.vehicle.position.copy(p);
    this.vehicle.visible = true;
    this.requestRender();
  }

  lookAtVehicle() {
    const p = this.vehiclePosition || new THREE.Vector3();
    this.lookAt(p.x, p.y, p.z);
  }

  // Looks at map (x, y, z) from the default angle and distance.
  lookAt(x, y, z = 0) {
    this.controls.target.set(x, y, z);
    this.camera.position.set(x - 55, y - 45, z + 50);
    this.controls.update();
    this.requestRender();
    if (this.onViewMoved) this.onViewMoved();
  }

  // The square of map metres whose obstacle voxels the view shows: centred where the camera looks,
  // half a side of at least `minHalf` (around the vehicle: the whole live tree, as before the
  // store), growing with the camera's distance up to 2 × minHalf (each stored region in it is
  // read for the answer); every height.
  viewBox(minHalf) {
    const t = this.controls.target;
    const half = Math.min(2 * minHalf, Math.max(minHalf, 1.5 * this.camera.position.distanceTo(t)));
    return { min: [t.x - half, t.y - half, -100000], max: [t.x + half, t.y + half, 100000], centre: [t.x, t.y], half };
  }

  // Share of canvas pixels that differ from the background, for the browser test.
  drawnFraction() {
    this.render();
    const gl = this.renderer.getContext();
    const w = gl.drawingBufferWidth;
    const h = gl.drawingBufferHeight;
    const pixels = new Uint8Array(w * h * 4);
    gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, pixels);
    const bg = BACKGROUND_RGB;
    let differ = 0;
    for (let p = 0; p < pixels.length; p += 4) {
      if (Math.abs(pixels[p] - bg[0]) > 6 || Math.abs(pixels[p + 1] - bg[1]) > 6 || Math.abs(pixels[p + 2] - bg[2]) > 6) ++differ;
    }
    return differ / (w * h);
  }
}
