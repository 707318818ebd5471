#!/usr/bin/env node
// Browser test of the web viewer against the real terragrid-server and real KITTI scans (or,
// without them, the simulated test drive the build writes, in the same format).
//
//   node viewer_test.mjs --server BIN --web DIR --shared DIR --artifacts DIR
//                        [--fallback-sequence DIR] [--keep-server]
//
// Starts the server on a free loopback port, posts SemanticKITTI scans of sequence 00 with
// their poses (T_world_velo = inv(Tr)·P_i·Tr), opens the page in headless Chromium (Debian's,
// driven by playwright-core from web/node_modules) and checks what a person would see: map
// tiles with pixels, the tile geometry of the page's CRS against the server's, a click giving
// a height, the 3-D canvas drawing voxels, the status numbers, the downloads, the page
// following a new scan without reloading, and a clean console. Screenshots of both views go to
// the artefacts folder. Exits non-zero on failure; prints "N passed, N failed" last; prints
// "skipped: ..." and exits 0 when Chromium, playwright-core or both the shared data and the
// fallback sequence are absent.
import path from 'node:path';
import { addPixelReader, check, describeError, elapsed, finish, kittiPoses, launchBrowser, openPage, parseArgs, patient, prepare, Server, watchPage } from './harness.mjs';

const args = parseArgs(process.argv.slice(2), ['keep-server']);
const SCANS_BEFORE = [0, 1, 2, 3, 4]; // posted before the page opens
const SCAN_LIVE = 5; // posted while the page is open
const VIEWPORT = { width: 1500, height: 850 };

const { sequence, web, chromium } = prepare('viewer_test.mjs', args);
const veloPose = kittiPoses(sequence);
const server = new Server(args.server, web, [], { echo: true });
let base = null;
const api = (route, init) => server.api(route, init);
const apiJson = (route) => server.apiJson(route);
// `vehicle`: a named vehicle (POST /scans?vehicle=), driving the scan shifted by `dx` metres in x.
const postScan = (i, vehicle = null, dx = 0) => server.postScan(sequence, veloPose, i, { vehicle, dx });
// Waits until every posted scan is segmented and in the octree.
const waitSettled = (scans) => server.waitSettled(scans);

// ------------------------------------------------------------------------------------- tests
async function run() {
  base = await server.start();
  console.log(`server at ${base}`);
  let status;
  let clickedAt = null; // the map position of the click on a known cell
  const browser = await launchBrowser(chromium);
  try {
    const page = await openPage(browser, { viewport: VIEWPORT });
    await addPixelReader(page);
    // The deliberate click outside the grid is a 404 of /terrain/height.
    const { consoleErrors, offline } = watchPage(page, base, (text, where) => /status of 404/.test(text) && /\/terrain\/height\?/.test(where));

    // The operator opens the page before the vehicle sends anything.
    await page.goto(`${base}/`, { waitUntil: 'load' });
    await page.evaluate(() => (window.__sameDocument = true));
    await page.waitForFunction(() => window.terragrid && window.terragrid.polls > 0, null, { timeout: patient(30000) });
    const empty = await page.evaluate(() => ({
      scans: document.querySelector('dd[data-key="scans_processed"]').textContent,
      badge: document.getElementById('connection').textContent,
    }));
    check('an empty server shows 0 scans', empty.scans === '0' && /live/.test(empty.badge), `${empty.scans}, "${empty.badge}"`);
    const emptyHint = await page.evaluate(() => {
      const e = document.getElementById('empty-state');
      return { shown: !e.hidden && e.offsetHeight > 0, text: e.textContent };
    });
    check('an empty map says how to feed data', emptyHint.shown && /curl -X POST/.test(emptyHint.text) && /api\/v1\/scans/.test(emptyHint.text), emptyHint.text.slice(0, 80));

    for (const i of SCANS_BEFORE) {
      const answer = await postScan(i);
      console.log(`posted scan ${i}: ${answer.points} points, ${answer.ground} ground, ${answer.obstacle} obstacle [${elapsed()}]`);
    }
    status = await waitSettled(SCANS_BEFORE.length);
    check('server processed the scans', status.scans_processed === SCANS_BEFORE.length, `scans_processed ${status.scans_processed}`);
    const wanted = `${status.scans_processed}.${status.octree.scans_inserted}`;
    await page.waitForFunction((v) => window.terragrid && window.terragrid.sceneVersion === v, wanted, { timeout: patient(60000) });
    await page.waitForFunction(() => window.terragrid.map.loadedTiles().length > 0, null, { timeout: patient(30000) });
    await page.waitForTimeout(500);

    // --- page assets from this server only (works offline)
    check('every request goes to the server itself', offline.length === 0, offline.slice(0, 3).join(', '));

    // --- map: tiles loaded and not empty, pixelated
    const readTiles = (layer) => page.evaluate((layer) => {
      const out = [];
      for (const { el, coords } of window.terragrid.map.loadedTiles(layer)) {
        const { data: d, width, height } = window.__testPixels(el);
        let opaque = 0;
        for (let p = 3; p < d.length; p += 4) if (d[p] > 0) ++opaque;
        out.push({ coords, opaque, w: width, h: height, src: el.src, rendering: getComputedStyle(el).imageRendering });
      }
      return out;
    }, layer);
    const tiles = await readTiles('terrain');
    const opaque = tiles.reduce((n, t) => n + t.opaque, 0);
    check('map tiles loaded', tiles.length > 0, `${tiles.length} tiles`);
    check('tiles are 256 x 256', tiles.every((t) => t.w === 256 && t.h === 256));
    check('tiles show terrain (non-transparent pixels)', opaque > 1000, `${opaque} opaque pixels`);
    check('tile URLs ask for the color encoding', tiles.every((t) => /encoding=color/.test(t.src) && /layer=height/.test(t.src)), tiles[0] && tiles[0].src);
    const legend = await page.evaluate(() => ({
      min: Number(document.getElementById('legend-min').value),
      max: Number(document.getElementById('legend-max').value),
      text: document.getElementById('legend').textContent,
    }));
    check('the height legend shows an absolute range the tiles use',
      legend.max > legend.min && /confidence/.test(legend.text) && /obstacles/.test(legend.text) &&
        tiles.every((t) => new RegExp(`min=${legend.min}&max=${legend.max}`).test(t.src)),
      `${JSON.stringify(legend)} ${tiles[0] && tiles[0].src}`);
    // The user changes the range: the terrain tiles are fetched again over it.
    await page.evaluate(() => {
      const input = document.getElementById('legend-min');
      input.value = '-10';
      input.dispatchEvent(new Event('change'));
    });
    const adjusted = await page
      .waitForFunction(() => [...document.querySelectorAll('#map .leaflet-tile-container img')].some((t) => /[?&]min=-10&/.test(t.src) && /layer=height/.test(t.src)), null, { timeout: patient(15000) })
      .then(() => true, () => false);
    check('a height range typed into the legend is what the tiles use', adjusted);
    check('terrain tiles hide cells below confidence 0.1', tiles.every((t) => /min_confidence=0\.1(&|$)/.test(t.src)), tiles[0] && tiles[0].src);
    check('tile images are not smoothed', tiles.every((t) => t.rendering === 'pixelated'), tiles[0] && tiles[0].rendering);

    // --- map: the overlays, switched on as a person would (the layer control)
    for (const overlay of ['confidence', 'obstacles']) {
      await page.locator('.leaflet-control-layers-overlays label', { hasText: overlay }).click();
      let overlayTiles = [];
      try {
        await page.waitForFunction((name) => {
          const m = window.terragrid.map;
          const all = Object.values(m.layers[name]._tiles || {});
          return all.length > 0 && all.every((t) => t.loaded);
        }, overlay, { timeout: patient(20000) });
        overlayTiles = await readTiles(overlay);
      } catch (_) {
        // reported below
      }
      const n = overlayTiles.reduce((k, t) => k + t.opaque, 0);
      check(`${overlay} overlay shows pixels`, n > 0 && overlayTiles.every((t) => new RegExp(`layer=${overlay}`).test(t.src) && /encoding=color/.test(t.src)),
        `${overlayTiles.length} tiles, ${n} opaque pixels`);
    }
    await page.waitForTimeout(300);
    await page.locator('#map-panel').screenshot({ path: path.join(args.artifacts, 'viewer_map_overlays.png') });
    for (const overlay of ['confidence', 'obstacles']) {
      await page.locator('.leaflet-control-layers-overlays label', { hasText: overlay }).click();
    }

    // --- map: the navigation overlays (occupancy, traversability) with their legend: switched on
    // in the layer control, their tiles' pixels in the colours the legend shows.
    const navLegend = await page.evaluate(() => {
      const el = document.getElementById('legend-navigation');
      const css = (sel) => getComputedStyle(el.querySelector(sel)).backgroundImage + getComputedStyle(el.querySelector(sel)).backgroundColor;
      return { text: el ? el.textContent : '', occupied: css('.occupied'), free: css('.free'), ramp: css('.traversability') };
    });
    check('the legend explains occupancy and traversability',
      /occupied/.test(navLegend.text) && /free/.test(navLegend.text) && /traversability/.test(navLegend.text) &&
        /rgb\(255, 0, 0\)/.test(navLegend.ramp) && /rgb\(0, 255, 0\)/.test(navLegend.ramp),
      JSON.stringify(navLegend));
    for (const overlay of ['occupancy', 'traversability']) {
      await page.locator('.leaflet-control-layers-overlays label', { hasText: overlay }).click();
      let colours = null;
      try {
        await page.waitForFunction((name) => {
          const all = Object.values(window.terragrid.map.layers[name]._tiles || {});
          return all.length > 0 && all.every((t) => t.loaded);
        }, overlay, { timeout: patient(30000) });
        colours = await page.evaluate((name) => {
          // Classify every opaque pixel: occupancy occupied (20,20,20) / free (255,255,255);
          // traversability on the red → yellow → green ramp (blue 0, red or green 255).
          const out = { tiles: 0, opaque: 0, occupied: 0, free: 0, ramp: 0, red: 0, green: 0, other: 0, urls: true };
          for (const { el } of window.terragrid.map.loadedTiles(name)) {
            ++out.tiles;
            out.urls = out.urls && new RegExp(`layer=${name}`).test(el.src) && /encoding=color/.test(el.src);
            const d = window.__testPixels(el).data;
            for (let p = 0; p < d.length; p += 4) {
              if (d[p + 3] === 0) continue;
              ++out.opaque;
              const [r, g, b] = [d[p], d[p + 1], d[p + 2]];
              if (name === 'occupancy') {
                if (r < 40 && g < 40 && b < 40) ++out.occupied;
                else if (r > 240 && g > 240 && b > 240) ++out.free;
                else ++out.other;
              } else if (b < 8 && (r > 247 || g > 247)) {
                ++out.ramp;
                if (r > 247 && g < 200) ++out.red;
                if (g > 247 && r < 128) ++out.green;
              } else {
                ++out.other;
              }
            }
          }
          return out;
        }, overlay);
      } catch (_) {
        // reported below
      }
      if (overlay === 'occupancy') {
        check('occupancy overlay shows occupied and free cells, nothing else',
          !!colours && colours.urls && colours.occupied > 20 && colours.free > 1000 && colours.other === 0, JSON.stringify(colours));
      } else {
        check('traversability overlay shows the red-green ramp, mostly green on the drive',
          !!colours && colours.urls && colours.ramp === colours.opaque && colours.opaque > 1000 && colours.green > colours.red && colours.red > 0,
          JSON.stringify(colours));
      }
    }
    await page.waitForTimeout(300);
    await page.locator('#map-panel').screenshot({ path: path.join(args.artifacts, 'viewer_map_navigation.png') });
    for (const overlay of ['occupancy', 'traversability']) {
      await page.locator('.leaflet-control-layers-overlays label', { hasText: overlay }).click();
    }

    // --- map: the CRS puts tile (x, y) at z where ARCHITECTURE says
    const tj = await apiJson('terrain/tiles.json');
    const geometry = await page.evaluate((cases) => cases.map(([x, y, z]) => window.terragrid.map.tileBounds(x, y, z)), [
      [0, 0, tj.maxzoom],
      [-1, 2, tj.maxzoom],
      [3, -2, tj.maxzoom - 2],
      [-5, -7, tj.minzoom],
    ]);
    const geomOk = [
      [0, 0, tj.maxzoom],
      [-1, 2, tj.maxzoom],
      [3, -2, tj.maxzoom - 2],
      [-5, -7, tj.minzoom],
    ].every(([x, y, z], k) => {
      const T = 256 * tj.metres_per_pixel * 2 ** (tj.maxzoom - z);
      const g = geometry[k];
      const near = (a, b) => Math.abs(a - b) < 1e-6 * Math.max(1, Math.abs(b));
      return near(g.west, x * T) && near(g.east, (x + 1) * T) && near(g.north, -y * T) && near(g.south, -(y + 1) * T);
    });
    check('page CRS: tile (x, y, z) covers x·T..(x+1)·T, −(y+1)·T..−y·T', geomOk, JSON.stringify(geometry[1]));

    // --- map: a click on a known pixel of a native-zoom tile gives that cell's height. Two
    // zoom levels past maxzoom a tile pixel is 4 x 4 screen pixels, so a click rounded to whole
    // screen pixels still lands in it.
    await page.evaluate((z) => window.terragrid.map.map.setZoom(z, { animate: false }), tj.maxzoom + 2);
    await page.waitForFunction((z) => {
      const t = window.terragrid.map.loadedTiles();
      return t.length > 0 && t.every((x) => x.coords.z === z);
    }, tj.maxzoom, { timeout: patient(30000) });
    await page.waitForTimeout(300);
    const target = await page.evaluate(async () => {
      // The opaque pixel nearest the map's centre, among visible loaded tiles.
      const box = document.getElementById('map').getBoundingClientRect();
      const cx = box.left + box.width / 2;
      const cy = box.top + box.height / 2;
      let best = null;
      for (const { el, coords } of window.terragrid.map.loadedTiles()) {
        const r = el.getBoundingClientRect();
        if (r.right < box.left || r.left > box.right || r.bottom < box.top || r.top > box.bottom) continue;
        const d = window.__testPixels(el, 256, 256).data;
        for (let i = 0; i < 256; i += 3) {
          for (let j = 0; j < 256; j += 3) {
            // Skip pixels whose neighbours are unknown: the click must land on this cell.
            if (d[4 * (i * 256 + j) + 3] === 0) continue;
            const px = r.left + ((j + 0.5) * r.width) / 256;
            const py = r.top + ((i + 0.5) * r.height) / 256;
            if (px < box.left + 20 || px > box.right - 20 || py < box.top + 20 || py > box.bottom - 20) continue;
            const dist = (px - cx) ** 2 + (py - cy) ** 2;
            if (!best || dist < best.dist) best = { dist, px, py, i, j, coords, src: el.src };
          }
        }
      }
      return best;
    });
    if (check('found a known pixel on screen', !!target)) {
      const { i, j, coords } = target;
      const mpp = tj.metres_per_pixel * 2 ** (tj.maxzoom - coords.z);
      const T = 256 * mpp;
      const expectX = coords.x * T + (j + 0.5) * mpp;
      const expectY = -coords.y * T - (i + 0.5) * mpp;
      // The terrarium tile of the same cell, decoded in the page.
      const tileUrl = target.src.replace('encoding=color', 'encoding=terrarium');
      const terrarium = await page.evaluate(async ({ url, i, j }) => {
        const blob = await (await fetch(url)).blob();
        const bmp = await createImageBitmap(blob, { premultiplyAlpha: 'none', colorSpaceConversion: 'none' });
        const { data, width } = window.__testPixels(bmp);
        const d = data.subarray(4 * (i * width + j), 4 * (i * width + j) + 4);
        return d[3] === 0 ? null : d[0] * 256 + d[1] + d[2] / 256 - 32768;
      }, { url: tileUrl, i, j });

      await page.mouse.click(target.px, target.py);
      await page.waitForFunction(() => / m: /.test(document.getElementById('map-readout').textContent), null, { timeout: patient(20000) });
      const readout = await page.textContent('#map-readout');
      const m = readout.match(/x (-?[\d.]+) m, y (-?[\d.]+) m: height (-?[\d.]+) m, confidence ([\d.]+)/);
      if (check('clicking the map shows a height and confidence', !!m, readout)) {
        const [cx, cy, h] = [Number(m[1]), Number(m[2]), Number(m[3])];
        clickedAt = { lat: cy, lng: cx };
        check('the click lands on the tile pixel clicked (CRS ↔ tile geometry)', Math.abs(cx - expectX) <= 0.5 * mpp + 0.01 && Math.abs(cy - expectY) <= 0.5 * mpp + 0.01,
          `clicked (${cx}, ${cy}), pixel centre (${expectX.toFixed(3)}, ${expectY.toFixed(3)})`);
        const truth = await apiJson(`terrain/height?x=${cx}&y=${cy}`);
        check('shown height matches /terrain/height', Math.abs(truth.height - h) < 0.006, `shown ${h}, server ${truth.height}`);
        check('the clicked cell\'s terrarium tile pixel has that height', terrarium !== null && Math.abs(terrarium - truth.height) < 0.01,
          `tile ${terrarium}, height route ${truth.height}`);
      }
      const outside = await page.evaluate(() => {
        const g = window.terragrid.status.grid;
        const far = g.cells * g.resolution_m * 10;
        return window.terragrid.map.showHeight({ lat: g.position[1] + far, lng: g.position[0] + far });
      });
      check('a point outside the grid says so', /outside the grid/.test(outside), outside);
      await page.evaluate(() => window.terragrid.map.map.closePopup());
    }

    // --- 3-D: voxels (the box the page asked for, around where the view looks), points,
    // terrain, drawn pixels
    const pageBox = await page.evaluate(() => window.terragrid.voxelBox);
    check('the page asks for the voxels of a box around the view', pageBox && pageBox.half >= 150, JSON.stringify(pageBox));
    const voxelsResp = await api(`octree/voxels.bin?max_voxels=250000&min=${pageBox.min.map((v) => v.toFixed(2))}&max=${pageBox.max.map((v) => v.toFixed(2))}`);
    const voxelCount = Number(voxelsResp.headers.get('X-Voxel-Count'));
    const voxelBytes = (await voxelsResp.arrayBuffer()).byteLength;
    const scanResp = await api('scans/last.bin?max_points=150000');
    const pointCount = Number(scanResp.headers.get('X-Point-Count'));
    await scanResp.arrayBuffer();
    const stats = await page.evaluate(() => ({ ...window.terragrid.scene.stats }));
    console.log(`3-D refresh (ms until built): ${JSON.stringify(await page.evaluate(() => window.terragrid.sceneTimings))}, last render ${stats.renderMs} ms`);
    check('voxels.bin answers float32x4 per voxel', voxelsResp.ok && voxelBytes === 16 * voxelCount, `${voxelCount} voxels, ${voxelBytes} bytes`);
    check('the octree has occupied voxels', voxelCount > 100, `${voxelCount}`);
    check('3-D view holds every voxel served', stats.voxels === voxelCount, `${stats.voxels} of ${voxelCount}`);
    check('3-D view holds the last scan', pointCount > 1000 && stats.points === pointCount, `${stats.points} of ${pointCount}`);
    check('last scan has ground and obstacle points', stats.pointLabels && stats.pointLabels[1] > 0 && stats.pointLabels[2] > 0, JSON.stringify(stats.pointLabels));
    check('3-D terrain surface built from the heightmap', stats.terrainTriangles > 1000, `${stats.terrainCells} cells, ${stats.terrainTriangles} triangles`);
    // The terrain surface sits where the server says the terrain is (heightmap orientation).
    const vertices = await page.evaluate(() => {
      const g = window.terragrid.scene.terrain.geometry;
      const pos = g.attributes.position.array;
      const idx = g.index.array;
      const out = [];
      for (let k = 0; k < 8; ++k) {
        const v = idx[Math.floor(((k + 0.5) * idx.length) / 8)];
        out.push([pos[3 * v], pos[3 * v + 1], pos[3 * v + 2]]);
      }
      return out;
    });
    const heights = await Promise.all(vertices.map(([x, y]) => apiJson(`terrain/height?x=${x}&y=${y}`)));
    const offTerrain = vertices.filter(([, , z], k) => !(heights[k].known !== false && Math.abs(heights[k].height - z) < 0.01));
    check('3-D terrain vertices match /terrain/height at their x, y', vertices.length === 8 && offTerrain.length === 0,
      offTerrain.length ? `${offTerrain.length} of 8 off, e.g. ${JSON.stringify(offTerrain[0])} vs ${JSON.stringify(heights[vertices.indexOf(offTerrain[0])])}` : '8 vertices');
    // The 3-D terrain is coloured like the map legend: the legend's turbo ramp (read off the
    // page's CSS gradient) over the legend's height range, or over confidence 0–1.
    const terrainColours = () => page.evaluate(() => {
      const g = window.terragrid.scene.terrain.geometry;
      const pos = g.attributes.position.array;
      const col = g.attributes.color.array;
      const idx = g.index.array;
      const stops = (getComputedStyle(document.querySelector('#legend .turbo')).backgroundImage.match(/rgb\([^)]*\)/g) || [])
        .map((c) => c.match(/\d+/g).map((v) => Number(v) / 255));
      const out = [];
      for (let k = 0; k < 6; ++k) {
        const v = idx[Math.floor(((k + 0.5) * idx.length) / 6)];
        out.push({ x: pos[3 * v], y: pos[3 * v + 1], z: pos[3 * v + 2], rgb: [col[3 * v], col[3 * v + 1], col[3 * v + 2]] });
      }
      return { out, stops, lo: Number(document.getElementById('legend-min').value), hi: Number(document.getElementById('legend-max').value),
        mode: window.terragrid.scene.stats.terrainColouring };
    });
    const turboAt = (stops, t) => {
      t = Math.min(1, Math.max(0, t)) * (stops.length - 1);
      const k = Math.min(stops.length - 2, Math.floor(t));
      const u = t - k;
      return [0, 1, 2].map((c) => stops[k][c] + (stops[k + 1][c] - stops[k][c]) * u);
    };
    const colourOff = (a, b) => Math.max(...a.map((v, c) => Math.abs(v - b[c])));
    const byHeight = await terrainColours();
    const heightOff = byHeight.out.filter((v) => colourOff(v.rgb, turboAt(byHeight.stops, (v.z - byHeight.lo) / (byHeight.hi - byHeight.lo))) > 0.02);
    check('3-D terrain coloured by height over the legend range with the legend ramp',
      byHeight.stops.length >= 5 && byHeight.hi > byHeight.lo && heightOff.length === 0,
      `${byHeight.stops.length} stops, range ${byHeight.lo}..${byHeight.hi}, ${heightOff.length} of 6 off`);
    const versionBefore = await page.evaluate(() => window.terragrid.sceneVersion);
    await page.selectOption('#terrain-colour', 'confidence');
    await page.waitForFunction((v) => window.terragrid.sceneVersion === v && window.terragrid.scene.stats.terrainColouring === 'confidence',
      versionBefore, { timeout: patient(60000) }).catch(() => {});
    const byConf = await terrainColours();
    const confs = await Promise.all(byConf.out.map((v) => apiJson(`terrain/height?x=${v.x}&y=${v.y}`)));
    const confOff = byConf.out.filter((v, k) => colourOff(v.rgb, turboAt(byConf.stops, confs[k].confidence)) > 0.03);
    check('3-D terrain coloured by confidence when chosen', byConf.mode === 'confidence' && confOff.length === 0,
      `${byConf.mode}, ${confOff.length} of 6 off`);
    await page.selectOption('#terrain-colour', 'height');
    const drawStart = Date.now();
    const drawn = await page.evaluate(() => {
      const s = window.terragrid.scene;
      const all = s.drawnFraction();
      s.setVisible('terrain', false);
      s.setVisible('points', false);
      const voxelsOnly = s.drawnFraction();
      s.setVisible('terrain', true);
      s.setVisible('points', true);
      return { all, voxelsOnly };
    });
    console.log(`two 3-D frames drawn and read back in ${Date.now() - drawStart} ms (software rasterizer: ${await page.evaluate(() => window.terragrid.scene.software)})`);
    check('3-D canvas drew the scene', drawn.all > 0.05, `${(100 * drawn.all).toFixed(1)} % of pixels`);
    check('3-D canvas drew voxels', drawn.voxelsOnly > 0.002, `${(100 * drawn.voxelsOnly).toFixed(2)} % of pixels with voxels alone`);

    // --- status numbers shown = /status
    const before = await apiJson('status');
    const polls = await page.evaluate(() => window.terragrid.polls);
    await page.waitForFunction((p) => window.terragrid.polls > p + 1, polls, { timeout: patient(10000) });
    const shown = await page.evaluate(() => Array.from(document.querySelectorAll('dd[data-key]')).map((d) => ({ key: d.dataset.key, value: JSON.parse(d.dataset.value), text: d.textContent })));
    const after = await apiJson('status');
    const get = (o, k) => k.split('.').reduce((x, p) => (x == null ? undefined : x[p]), o);
    const timeVarying = new Set(['uptime_s', 'scans_per_second']);
    const mismatched = shown.filter(({ key, value }) => !timeVarying.has(key) && JSON.stringify(value) !== JSON.stringify(get(before, key)) && JSON.stringify(value) !== JSON.stringify(get(after, key)));
    check('every status number shown matches /status', shown.length >= 20 && mismatched.length === 0,
      mismatched.length ? mismatched.map((m) => `${m.key}: shown ${JSON.stringify(m.value)}, /status ${JSON.stringify(get(after, m.key))}`).join('; ') : `${shown.length} fields`);
    const text = Object.fromEntries(shown.map((s) => [s.key, s.text]));
    check('scans processed is shown as text', text.scans_processed === String(after.scans_processed), `${text.scans_processed}`);
    check('ms per stage shown', Math.abs(Number(text['timing_ms.segmentation']) - after.timing_ms.segmentation) < 0.006, `${text['timing_ms.segmentation']} ms`);
    check('octree nodes shown', text['octree.nodes'] === String(after.octree.nodes), `${text['octree.nodes']}`);

    // --- downloads are one click: plain <a download> links that the server answers
    const links = await page.evaluate(() => Array.from(document.querySelectorAll('a[download]')).map((a) => ({ href: a.href, name: a.getAttribute('download') })));
    for (const [suffix, magic] of [['/api/v1/octree.bt', '# Octomap OcTree binary file'], ['/api/v1/octree.ot', '# Octomap OcTree file'], ['/api/v1/terrain/heightmap.png', '\x89PNG']]) {
      const link = links.find((l) => new URL(l.href).pathname === suffix);
      let ok = false;
      let detail = 'no link';
      if (link) {
        const r = await fetch(link.href);
        const head = Buffer.from(await r.arrayBuffer()).subarray(0, magic.length).toString('latin1');
        ok = r.ok && head === magic;
        detail = `${link.href.replace(base, '')} → ${r.status}, starts ${JSON.stringify(head)}`;
      }
      check(`download link ${suffix}`, ok, detail);
    }

    // Screenshots: the state a person sees after the initial scans.
    await page.evaluate(async (at) => {
      const m = window.terragrid.map;
      m.fitGrid();
      // The readout as a person left it: the height of a known cell, not the far-away probe.
      if (at) await m.showHeight(at);
      m.map.closePopup();
    }, clickedAt);
    await page.waitForFunction(() => {
      const m = window.terragrid.map;
      return Object.values(m.layers.terrain._tiles).every((t) => t.loaded);
    }, null, { timeout: patient(30000) });
    await page.waitForTimeout(300);
    await page.locator('#map-panel').screenshot({ path: path.join(args.artifacts, 'viewer_map.png') });
    await page.locator('#scene-panel').screenshot({ path: path.join(args.artifacts, 'viewer_3d.png') });
    await page.screenshot({ path: path.join(args.artifacts, 'viewer.png') });

    // --- live: a new scan shows up without reloading
    const refreshes = await page.evaluate(() => ({ tiles: window.terragrid.tileRefreshes, scene: window.terragrid.sceneRefreshes }));
    await postScan(SCAN_LIVE);
    status = await waitSettled(SCANS_BEFORE.length + 1);
    console.log(`posted scan ${SCAN_LIVE} while the page is open; server settled [${elapsed()}]`);
    const liveVersion = `${status.scans_processed}.${status.octree.scans_inserted}`;
    let live = true;
    try {
      await page.waitForFunction((v) => window.terragrid.sceneVersion === v, liveVersion, { timeout: patient(30000) });
      await page.waitForFunction((n) => document.querySelector('dd[data-key="scans_processed"]').textContent === String(n), status.scans_processed, { timeout: patient(10000) });
    } catch (_) {
      live = false;
    }
    const later = await page.evaluate(() => ({
      same: window.__sameDocument === true,
      tiles: window.terragrid.tileRefreshes,
      scene: window.terragrid.sceneRefreshes,
      vehicle: window.terragrid.scene.vehicle.position.toArray(),
      shown: document.querySelector('dd[data-key="scans_processed"]').textContent,
    }));
    console.log(`live: 3-D refresh (ms until built): ${JSON.stringify(await page.evaluate(() => window.terragrid.sceneTimings))} [${elapsed()}]`);
    check('page follows a new scan without reloading', live && later.same && later.tiles > refreshes.tiles && later.scene > refreshes.scene,
      `scans shown ${later.shown}, tile refreshes ${refreshes.tiles}→${later.tiles}, 3-D refreshes ${refreshes.scene}→${later.scene}`);
    const v = status.vehicle;
    check('3-D vehicle marker follows the vehicle', v && Math.hypot(later.vehicle[0] - v.x, later.vehicle[1] - v.y) < 0.01, `${later.vehicle.map((x) => x.toFixed(2))} vs ${v && [v.x, v.y].map((x) => x.toFixed(2))}`);
    const path_ = await apiJson('path');
    const mapPath = await page.evaluate(() => window.terragrid.map.path.getLatLngs().length);
    check('driven path drawn on the map', mapPath === path_.points.length && mapPath >= SCANS_BEFORE.length + 1, `${mapPath} of ${path_.points.length} points`);

    // --- the map follows the vehicle: pan far away, the next polls bring it back into view
    const followed = await page.evaluate(async () => {
      const m = window.terragrid.map;
      const v = m.vehicle.getLatLng();
      m.map.setView([v.lat + 2000, v.lng + 2000], m.map.getZoom(), { animate: false });
      const away = m.map.getBounds().contains(v);
      const polls = window.terragrid.polls;
      while (window.terragrid.polls < polls + 2) await new Promise((r) => setTimeout(r, 100));
      return { away, back: m.map.getBounds().pad(-0.19).contains(v) };
    });
    check('the map follows the vehicle', !followed.away && followed.back, JSON.stringify(followed));

    check('the feeding hint is gone once scans arrived', await page.evaluate(() => document.getElementById('empty-state').hidden));

    // --- two more vehicles (POST /scans?vehicle=): each its own path, marker, colour and list
    // entry, drawn where the server has them
    for (const i of [0, 1, 2]) await postScan(i, 'bravo', 25);
    for (const i of [0, 1]) await postScan(i, 'charlie', -25);
    status = await waitSettled(SCANS_BEFORE.length + 6);
    let fleetShown = null;
    try {
      await page.waitForFunction(() => {
        const d = window.terragrid.fleet.drawn();
        return d.bravo && d.bravo.pathPoints === 3 && d.bravo.marker && d.charlie &&
          d.charlie.pathPoints === 2 && d.charlie.marker && document.querySelectorAll('#vehicle-list li').length === 3;
      }, null, { timeout: patient(15000) });
    } catch (_) {
      // reported below
    }
    fleetShown = await page.evaluate(() => ({
      drawn: window.terragrid.fleet.drawn(),
      list: [...document.querySelectorAll('#vehicle-list li')].map((li) => ({
        id: li.dataset.vehicle,
        colour: getComputedStyle(li.querySelector('.swatch')).backgroundColor,
        text: li.textContent,
      })),
      defaultPath: window.terragrid.map.path.getLatLngs().length,
    }));
    const fleetStatus = await apiJson('status');
    const list = fleetShown.list;
    check('three vehicles in the list in /status order, each its own colour',
      list.length === 3 && list.map((v) => v.id).join() === fleetStatus.vehicles.map((v) => v.id).join() &&
        list[0].id === 'default' && new Set(list.map((v) => v.colour)).size === 3 &&
        /3 scans/.test(list[1].text) && /2 scans/.test(list[2].text),
      JSON.stringify(list));
    const near = (a, b) => a && b && Math.hypot(a[0] - b[0], a[1] - b[1]) < 1e-6;
    for (const [id, scans] of [['bravo', 3], ['charlie', 2]]) {
      const served = await apiJson(`path?vehicle=${id}`);
      const d = fleetShown.drawn[id];
      const v = fleetStatus.vehicles.find((x) => x.id === id);
      check(`${id}'s path drawn point for point as /path?vehicle=${id} has it`,
        d && d.pathPoints === scans && served.points.length === scans &&
          served.points.every((p, k) => near([p[0], p[1]], d.path[k])),
        JSON.stringify({ drawn: d && d.path, served: served.points }));
      check(`${id}'s marker drawn at its /status position`,
        d && d.marker && v && v.position && near(d.markerAt, [v.position.x, v.position.y]),
        JSON.stringify({ marker: d && d.markerAt, status: v && v.position }));
    }
    check('the default vehicle keeps its own path', fleetShown.defaultPath >= SCANS_BEFORE.length + 1,
      `${fleetShown.defaultPath}`);

    // --- a reset: the page shows an empty map again, not the old scan count
    const reset = await fetch(`${base}/api/v1/map/reset`, { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: '{}' });
    check('map reset answered', reset.ok, `${reset.status}`);
    await page.waitForFunction(() => !document.getElementById('empty-state').hidden, null, { timeout: patient(10000) }).catch(() => {});
    const afterReset = await page.evaluate(() => ({
      hint: !document.getElementById('empty-state').hidden,
      badge: document.getElementById('connection').textContent,
    }));
    check('after a reset the page shows an empty map', afterReset.hint && /live · 0 scans in the map/.test(afterReset.badge), JSON.stringify(afterReset));

    // --- console
    check('console has no errors', consoleErrors.length === 0, consoleErrors.slice(0, 5).join(' | '));
    await page.close();
  } finally {
    await browser.close();
  }
}

// Issue 12 item 4: the viewer shows stored obstacles where the user looks. A server with a store
// and a short keep radius: scans at the start, then the vehicle 600 m on, so the obstacles of the
// start leave the live tree for the store. The page, looking at the start ("view map centre"
// with the map there), draws them: voxels.bin of its box, drawn on the canvas. Before the store
// was read (voxels.bin of the live tree only) the view there was empty.
async function runStored(browser) {
  const stored = new Server(args.server, web, ['store.enabled=true', 'store.checkpoint_interval_s=0.5', 'octree.keep_radius_m=50', 'octree.max_range_m=40'], { echo: false });
  const storedBase = await stored.start();
  try {
    const first = [0, 1, 2];
    for (const i of first) await stored.postScan(sequence, veloPose, i);
    let s = await stored.waitSettled(first.length);
    const start = s.vehicle;
    for (const i of [3, 4]) await stored.postScan(sequence, veloPose, i, { dx: 600 });
    s = await stored.waitSettled(first.length + 2);
    // The start's regions in the store once the keeper has moved them (its checks follow the drive).
    const box = `min=${start.x - 40},${start.y - 40},-100000&max=${start.x + 40},${start.y + 40},100000`;
    let there = 0;
    for (let k = 0; k < 40 && there === 0; ++k) {
      await stored.api('map/checkpoint', { method: 'POST' });
      const r = await stored.api(`octree/voxels.bin?${box}`);
      there = Number(r.headers.get('X-Voxel-Count'));
      await r.arrayBuffer();
      if (there === 0) await new Promise((resolve) => setTimeout(resolve, 250));
    }
    const st = await stored.apiJson('status');
    check('a stored place behind the vehicle has obstacles in voxels.bin', there > 100 && st.store.regions > 0,
      `${there} voxels, ${st.store.regions} regions stored, vehicle at ${st.vehicle.x.toFixed(1)}, ${st.vehicle.y.toFixed(1)}`);
    const page = await openPage(browser, { viewport: VIEWPORT });
    const { consoleErrors } = watchPage(page, storedBase);
    await page.goto(`${storedBase}/`, { waitUntil: 'load' });
    const wanted = `${s.scans_processed}.${s.octree.scans_inserted}`;
    await page.waitForFunction((v) => window.terragrid && window.terragrid.sceneVersion === v, wanted, { timeout: patient(60000) });
    // The user takes the map to the start and asks the 3-D view to look there.
    await page.evaluate((p) => {
      const m = window.terragrid.map;
      m.follow = false;
      document.getElementById('follow-vehicle').checked = false;
      m.map.setView([p.y, p.x], m.map.getZoom(), { animate: false });
    }, start);
    await page.click('#scene-map');
    let shown = null;
    try {
      await page.waitForFunction((p) => {
        const b = window.terragrid.voxelBox;
        return b && Math.hypot(b.centre[0] - p.x, b.centre[1] - p.y) < 1 && window.terragrid.scene.stats.voxels > 0;
      }, start, { timeout: patient(30000) });
    } catch (_) {
      // reported below
    }
    // The stored terrain there too (far_terrain.js): the 3-D view's far surface around the start,
    // whose heights are the store's cells (each tile pixel is the cell under its centre).
    try {
      await page.waitForFunction((p) => {
        const b = window.terragrid.farTerrainBox;
        return b && Math.hypot(b.centre[0] - p.x, b.centre[1] - p.y) < 1 && window.terragrid.scene.stats.farTerrainCells > 0;
      }, start, { timeout: patient(30000) });
    } catch (_) {
      // reported below
    }
    const far = await page.evaluate((p) => {
      const s = window.terragrid.scene;
      const hm = s.farTerrainData;
      const samples = [];
      if (hm) {
        for (let i = 0; i < hm.height && samples.length < 8; i += 7) {
          for (let j = 0; j < hm.width && samples.length < 8; j += 7) {
            const [x, y] = hm.centre(i, j);
            const h = hm.heights[i * hm.width + j];
            if (Number.isFinite(h) && Math.hypot(x - p.x, y - p.y) < 50) samples.push({ x, y, h });
          }
        }
      }
      return { cells: s.stats.farTerrainCells, triangles: s.stats.farTerrainTriangles, zoom: s.stats.farTerrainZoom, samples };
    }, start);
    let equal = 0;
    const unequal = [];
    for (const q of far.samples) {
      const h = await stored.apiJson(`terrain/height?x=${q.x.toFixed(3)}&y=${q.y.toFixed(3)}`);
      if (h.source === 'store' && Math.abs(h.height - q.h) <= 0.01) ++equal;
      else unequal.push(`${q.x.toFixed(1)},${q.y.toFixed(1)}: ${q.h.toFixed(3)} drawn, ${JSON.stringify(h)}`);
    }
    check('the 3-D view draws the stored terrain of the place left behind', far.cells > 100 && far.triangles > 100 && far.samples.length >= 4 && equal === far.samples.length,
      `${far.cells} cells, ${far.triangles} triangles at z${far.zoom}; ${equal} of ${far.samples.length} samples equal to /terrain/height (store) ${unequal.slice(0, 3).join(' | ')}`);
    shown = await page.evaluate(() => {
      const t = window.terragrid;
      const s = t.scene;
      s.setVisible('terrain', false);
      s.setVisible('points', false);
      return { box: t.voxelBox, voxels: s.stats.voxels, drawn: s.drawnFraction() };
    });
    const served = shown.box
      ? await stored.api(`octree/voxels.bin?max_voxels=250000&min=${shown.box.min.map((v) => v.toFixed(2))}&max=${shown.box.max.map((v) => v.toFixed(2))}`)
      : null;
    const servedCount = served ? Number(served.headers.get('X-Voxel-Count')) : -1;
    if (served) await served.arrayBuffer();
    check('the 3-D view looking at the stored place holds its voxels', shown.voxels > 100 && shown.voxels === servedCount,
      `${shown.voxels} shown, ${servedCount} served for ${JSON.stringify(shown.box)}`);
    check('the 3-D canvas draws the stored voxels', shown.drawn > 0.002, `${(100 * shown.drawn).toFixed(2)} % of pixels with voxels alone`);
    await page.locator('#scene-panel').screenshot({ path: path.join(args.artifacts, 'viewer_3d_stored.png') });
    check('console has no errors (stored map)', consoleErrors.length === 0, consoleErrors.slice(0, 5).join(' | '));
    await page.close();
  } finally {
    stored.stop();
  }
}

try {
  await run();
  const browser = await launchBrowser(chromium);
  try {
    await runStored(browser);
  } finally {
    await browser.close();
  }
} catch (err) {
  check('test ran to the end', false, describeError(err));
} finally {
  if (!args['keep-server']) server.stop();
}
console.log(`artefacts: ${path.resolve(args.artifacts)}/viewer_map.png, viewer_3d.png`);
finish();
