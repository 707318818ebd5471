// The viewer: follows the server by polling GET /status about once a second and refreshes the
// map tiles and the 3-D data when scans arrive (throttled), without reloading the page.
import { getStatus, getTileJson, getPath, getLastScan, getVoxels, getImagePixels, ApiError } from './api.js';
import { MapView } from './map_view.js';
import { SceneView } from './scene_view.js';
import { StatusPanel } from './status_panel.js';
import { FleetView } from './fleet_view.js';
import { decodeTerrarium, placeHeightmap } from './heightmap.js';
import { fetchFarTerrain } from './far_terrain.js';

const POLL_MS = 1000;
const TILE_REFRESH_MS = 1500; // at most this often, while scans arrive
const SCENE_REFRESH_MS = 2500;
const MAX_POINTS = 150000;
const MAX_VOXELS = 250000;
// Obstacle voxels are asked for in a square around where the 3-D view looks (live tree and
// store: GET /octree/voxels.bin?min=&max=), at least this half side: above octree.keep_radius_m
// (150 m by default), so around the vehicle the view holds the whole live tree as before.
const VOXEL_HALF_M = 160;
// The terrain beyond the live window (with a store): the tiles of a square around where the 3-D
// view looks, at least this half side (far_terrain.js), asked again when the view moves or
// every FAR_REFRESH_MS while scans arrive (the store changes only as the vehicle leaves cells).
const FAR_HALF_M = 300;
const FAR_REFRESH_MS = 10000;

const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

const badge = document.getElementById('connection');
const statusError = document.getElementById('status-error');

const emptyState = document.getElementById('empty-state');
document.getElementById('empty-state-curl').textContent =
  `curl -X POST '${location.origin}/api/v1/scans?fields=xyzi&pose=1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1' \\\n` +
  `     -H 'Content-Type: application/octet-stream' --data-binary @scan.bin`;
function showEmptyState(show) {
  emptyState.hidden = !show;
}

function setConnection(state, text) {
  badge.dataset.state = state;
  badge.textContent = text;
}

// What the page shows, for people who script it (and the browser test).
const viewer = {
  status: null,
  map: null,
  scene: null,
  polls: 0,
  tileRefreshes: 0,
  sceneRefreshes: 0,
  sceneVersion: null,
  errors: [],
};
window.terragrid = viewer;

async function loadTileJson() {
  for (let attempt = 0; ; ++attempt) {
    try {
      return await getTileJson();
    } catch (err) {
      setConnection('error', `no server (${err.message})`);
      await sleep(Math.min(5000, 500 * (attempt + 1)));
    }
  }
}

// How the 3-D terrain is coloured: by height over the map legend's absolute range, or by
// confidence (the heightmap's confidence layer, decoded like the heights).
function terrainColouringChoice() {
  const mode = document.getElementById('terrain-colour').value;
  const lo = Number(document.getElementById('legend-min').value);
  const hi = Number(document.getElementById('legend-max').value);
  return { mode, lo, hi };
}

async function terrainWithColouring() {
  const colouring = terrainColouringChoice();
  const img = await getImagePixels('terrain/heightmap.png', { encoding: 'terrarium' });
  if (colouring.mode === 'confidence') {
    const conf = await getImagePixels('terrain/heightmap.png', { encoding: 'terrarium', layer: 'confidence' });
    if (conf.width === img.width && conf.height === img.height) colouring.confidence = decodeTerrarium(conf).heights;
  }
  return { img, colouring };
}

// The obstacle voxels around where the 3-D view looks; an answer for an older ask than the last
// one is dropped (the view moved on meanwhile). A box over more stored regions than the server
// reads for one answer (400 box_too_large) is asked again at half the size.
let voxelAsks = 0;
async function refreshVoxels() {
  const scene = viewer.scene;
  let box = scene.viewBox(VOXEL_HALF_M);
  const ask = ++voxelAsks;
  let v;
  for (;;) {
    try {
      v = await getVoxels(MAX_VOXELS, box);
      break;
    } catch (err) {
      if (!(err instanceof ApiError && err.code === 'box_too_large' && box.half > 20)) throw err;
      const [cx, cy] = box.centre;
      const half = box.half / 2;
      box = { min: [cx - half, cy - half, box.min[2]], max: [cx + half, cy + half, box.max[2]], centre: box.centre, half };
    }
  }
  if (ask !== voxelAsks) return;
  scene.setVoxels(v);
  viewer.voxelBox = box;
  const [lo, hi] = scene.voxelRange;
  document.getElementById('voxel-range').textContent = v.count > 0 ? `${lo.toFixed(1)} … ${hi.toFixed(1)} m` : '';
}

// The 3-D terrain beyond the live window around where the view looks, from the store (a server
// without one has nothing there); an answer for an older ask than the last one is dropped.
let farAsks = 0;
async function refreshFarTerrain() {
  const scene = viewer.scene;
  if (!viewer.status || !viewer.status.store || !viewer.status.store.enabled) return;
  const box = scene.viewBox(FAR_HALF_M);
  const ask = ++farAsks;
  const window = scene.terrainData || null;
  const hm = await fetchFarTerrain(viewer.tileJson, box, window, 'height');
  if (terrainColouringChoice().mode === 'confidence') {
    hm.confidence = (await fetchFarTerrain(viewer.tileJson, box, window, 'confidence')).heights;
  }
  if (ask !== farAsks) return;
  scene.setFarTerrain(hm);
  viewer.farTerrainBox = box;
  viewer.farTerrainAt = performance.now();
}

// The 3-D view moved: the voxels of the new place at once when it left the middle of the box
// shown (or zoomed out of it), not only at the next data version.
function viewMoved() {
  const shown = viewer.voxelBox;
  const now = viewer.scene.viewBox(VOXEL_HALF_M);
  if (shown && Math.hypot(now.centre[0] - shown.centre[0], now.centre[1] - shown.centre[1]) < 0.25 * shown.half &&
      now.half <= shown.half) {
    return;
  }
  refreshVoxels().catch((err) => {
    viewer.errors.push(String(err && err.message));
    console.warn('terragrid: voxels:', err);
  });
  refreshFarTerrain().catch((err) => {
    viewer.errors.push(String(err && err.message));
    console.warn('terragrid: far terrain:', err);
  });
}

// The far terrain is asked again with a scene refresh when it is FAR_REFRESH_MS old, when none
// is shown yet, or when the view has left the middle of the square shown.
function farTerrainDue() {
  const shown = viewer.farTerrainBox;
  if (!shown || !(performance.now() - viewer.farTerrainAt < FAR_REFRESH_MS)) return true;
  const now = viewer.scene.viewBox(FAR_HALF_M);
  return Math.hypot(now.centre[0] - shown.centre[0], now.centre[1] - shown.centre[1]) >= 0.25 * shown.half || now.half > shown.half;
}

// The 3-D data of one version: terrain, voxels, last scan, driven path. Each part fails alone.
async function refreshScene(status) {
  const scene = viewer.scene;
  const started = performance.now();
  const timings = {};
  const timed = (name, promise) =>
    promise.finally(() => {
      timings[name] = Math.round(performance.now() - started);
    });
  const jobs = [
    timed('terrain', terrainWithColouring().then(({ img, colouring }) => {
      if (status.grid && status.grid.cells > 0) scene.setTerrain(placeHeightmap(decodeTerrarium(img), img.headers, status.grid), colouring);
    })),
    timed('voxels', refreshVoxels()),
    timed('far terrain', farTerrainDue() ? refreshFarTerrain() : Promise.resolve()),
    timed('points', getLastScan(MAX_POINTS).then((p) => scene.setPoints(p))),
    timed('path', getPath().then((p) => {
      const points = Array.isArray(p.points) ? p.points : [];
      scene.setPath(points);
      viewer.map.setPath(points);
    })),
    timed('fleet', viewer.fleet.refreshPaths(getPath)),
  ];
  const results = await Promise.allSettled(jobs);
  for (const r of results) {
    // A 404 before the first scan is expected; anything else is worth seeing.
    if (r.status === 'rejected' && !(r.reason instanceof ApiError && r.reason.status === 404)) {
      viewer.errors.push(String(r.reason && r.reason.message));
      console.warn('terragrid: 3-D refresh:', r.reason);
    }
  }
  timings.total = Math.round(performance.now() - started);
  viewer.sceneTimings = timings; // ms from the start of the refresh until each part was built
  viewer.sceneRefreshes += 1;
}

async function main() {
  setConnection('connecting', 'connecting…');
  const tileJson = await loadTileJson();
  viewer.tileJson = tileJson;
  viewer.map = new MapView(document.getElementById('map'), tileJson, document.getElementById('map-readout'));
  viewer.scene = new SceneView(document.getElementById('scene'));
  const panel = new StatusPanel(document.getElementById('status-panel'));
  viewer.fleet = new FleetView(viewer.map, document.getElementById('vehicle-list'));

  for (const what of ['terrain', 'voxels', 'points']) {
    const box = document.getElementById(`show-${what}`);
    box.addEventListener('change', () => viewer.scene.setVisible(what, box.checked));
  }
  const follow = document.getElementById('follow-vehicle');
  follow.addEventListener('change', () => (viewer.map.follow = follow.checked));
  document.getElementById('scene-reset').addEventListener('click', () => viewer.scene.lookAtVehicle());
  // The 3-D view at the middle of the 2-D map (wherever the user took it: stored obstacles too).
  document.getElementById('scene-map').addEventListener('click', () => {
    const c = viewer.map.map.getCenter();
    viewer.scene.lookAt(c.lng, c.lat, viewer.scene.vehiclePosition ? viewer.scene.vehiclePosition.z : 0);
  });
  viewer.scene.onViewMoved = viewMoved;

  let tileVersion = null;
  let lastTileRefresh = 0;
  let lastSceneRefresh = 0;
  let sceneBusy = false;
  let lastInMap = null;
  // The height legend: an absolute range, first the window's heights when the map fills, then
  // whatever the user types; the terrain tiles are drawn over it.
  const legendMin = document.getElementById('legend-min');
  const legendMax = document.getElementById('legend-max');
  let legendSet = false;
  const applyLegend = () => {
    if (viewer.map.setHeightRange(Number(legendMin.value), Number(legendMax.value))) tileVersion = null;
    if (terrainColouringChoice().mode === 'height') viewer.scene.recolourTerrain(terrainColouringChoice());
  };
  // Height ↔ confidence colouring of the 3-D terrain: refetch the 3-D data at once.
  document.getElementById('terrain-colour').addEventListener('change', () => {
    viewer.scene.recolourTerrain(terrainColouringChoice());
    viewer.sceneVersion = null;
    viewer.farTerrainBox = null; // its confidence layer (or none) with the next refresh
    lastSceneRefresh = 0;
  });
  legendMin.addEventListener('change', applyLegend);
  legendMax.addEventListener('change', applyLegend);

  for (;;) {
    const started = performance.now();
    try {
      const status = await getStatus();
      viewer.status = status;
      viewer.polls += 1;
      panel.update(status);
      statusError.hidden = true;
      // Scans in the current map (after a reset the map starts over; scans_processed does not).
      const inMap = status.grid && Number.isFinite(status.grid.scans) ? status.grid.scans : status.scans_processed;
      setConnection('live', `live · ${inMap} scans in the map`);
      // Any vehicle's window counts (a server fed only by named vehicles is not empty).
      const anyWindow = Array.isArray(status.vehicles) && status.vehicles.some((v) => v.grid_initialized);
      showEmptyState(!anyWindow && (!(status.grid && status.grid.initialized) || inMap === 0));
      // A reset (fewer scans in the map than before): refetch tiles and 3-D data at once, or
      // the old map would stay on screen.
      if (lastInMap !== null && inMap < lastInMap) {
        tileVersion = null;
        lastTileRefresh = 0;
        viewer.sceneVersion = null;
        lastSceneRefresh = 0;
      }
      lastInMap = inMap;
      if (!legendSet && status.grid && status.grid.initialized && inMap > 0) {
        const tj = await getTileJson({ encoding: 'color' }).catch(() => null);
        if (tj && Array.isArray(tj.color_range)) {
          legendMin.value = Math.floor(tj.color_range[0]);
          legendMax.value = Math.ceil(tj.color_range[1]);
          legendSet = true;
          applyLegend();
        }
      }

      viewer.map.updateGeometry(status);
      viewer.fleet.update(status);
      viewer.scene.setVehicle(status.vehicle);

      // A data version changes with every processed scan and every octree insertion.
      const octree = status.octree || {};
      const version = `${status.scans_processed}.${octree.scans_inserted ?? 0}`;
      const now = performance.now();
      if (version !== tileVersion && now - lastTileRefresh >= TILE_REFRESH_MS) {
        tileVersion = version;
        lastTileRefresh = now;
        viewer.map.refreshTiles(version);
        viewer.tileRefreshes += 1;
      }
      if (!sceneBusy && version !== viewer.sceneVersion && now - lastSceneRefresh >= SCENE_REFRESH_MS && status.scans_processed > 0) {
        sceneBusy = true;
        lastSceneRefresh = now;
        const target = version;
        refreshScene(status).finally(() => {
          viewer.sceneVersion = target;
          sceneBusy = false;
        });
      }
    } catch (err) {
      setConnection('error', 'server unreachable');
      statusError.hidden = false;
      statusError.textContent = `status: ${err.message}`;
    }
    await sleep(Math.max(100, POLL_MS - (performance.now() - started)));
  }
}

main();
