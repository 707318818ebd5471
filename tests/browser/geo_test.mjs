#!/usr/bin/env node
// Browser test of the geo view: MapLibre GL (npm maplibre-gl, served from web/node_modules) in
// Debian's headless Chromium (WebGL on SwiftShader, no GPU) draws a hillshade from a raster-dem
// source on a real terragrid-server's geo-anchored Web-Mercator TileJSON, fed the KITTI scans or,
// without them, the simulated test drive.
//
//   node geo_test.mjs --server BIN --web DIR --shared DIR --artifacts DIR [--fallback-sequence DIR]
//
// Checks: the page loads the TileJSON and MapLibre asks for Web-Mercator z/x/y tiles within its
// bounds, answered 200 (or 404 off the map); a screenshot (PNG decoded by Chromium) of the
// hillshade alone has terrain pixels (differing from the background) inside the map's projected
// bounds and next to none outside; the shades vary; and they follow the terrain's slopes: lit
// from the opposite side, the pixels that were lighter than the background turn darker (strong
// negative correlation), which a fixed or blank image cannot do. Screenshots go to the artefacts
// folder (geo_view.png: what a person sees, hillshade over the coloured heights). Prints "N passed, N failed" last; "skipped: ..." and exit 0 without Chromium,
// playwright-core, maplibre-gl or any scans.
import path from 'node:path';
import { addPixelReader, check, describeError, elapsed, finish, kittiPoses, launchBrowser, openPage, parseArgs, patient, prepare, Server, watchPage } from './harness.mjs';

const SCANS = [0, 1, 2, 3, 4, 5];
const VIEWPORT = { width: 640, height: 520 }; // SwiftShader draws every pixel on the CPU
const ANCHOR = { lat: 48.137, lon: 11.575, alt: 520, heading: 60 };

const args = parseArgs(process.argv.slice(2));
const { sequence, web, chromium } = prepare('geo_test.mjs', args, ['node_modules/maplibre-gl/dist/maplibre-gl.js']);
const veloPose = kittiPoses(sequence);
const server = new Server(args.server, web, ['map.geo.mode=origin', `map.geo.origin.lat_deg=${ANCHOR.lat}`,
  `map.geo.origin.lon_deg=${ANCHOR.lon}`, `map.geo.origin.alt_m=${ANCHOR.alt}`, `map.geo.origin.heading_deg=${ANCHOR.heading}`]);
let base = null;

// ------------------------------------------------------------------------ screenshot analysis
// The screenshot's PNG decoded by Chromium itself (an <img> drawn into a 2-D canvas): per pixel
// the grey level's difference from the background, and whether it lies inside the map's
// bounds as MapLibre projects them.
async function analyse(page, png) {
  return page.evaluate(async ({ b64, pad }) => {
    const { map, tileJson, background } = window.terragridGeo;
    const img = new Image();
    img.src = `data:image/png;base64,${b64}`;
    await img.decode();
    const { data: d, width, height } = window.__testPixels(img);
    const bg = parseInt(background.slice(1, 3), 16);
    // The screenshot is of the map element: its pixels are the canvas's CSS pixels.
    const [w, s, e, n] = tileJson.bounds;
    const corners = [[w, s], [w, n], [e, s], [e, n]].map((p) => map.project(p));
    const x0 = Math.min(...corners.map((p) => p.x)) - pad, x1 = Math.max(...corners.map((p) => p.x)) + pad;
    const y0 = Math.min(...corners.map((p) => p.y)) - pad, y1 = Math.max(...corners.map((p) => p.y)) + pad;
    const delta = new Int16Array(width * height);
    let inside = 0, outside = 0, levels = new Set(), sum = 0, sum2 = 0;
    for (let y = 0; y < height; ++y)
      for (let x = 0; x < width; ++x) {
        const k = y * width + x;
        const grey = (d[4 * k] + d[4 * k + 1] + d[4 * k + 2]) / 3;
        delta[k] = Math.round(grey - bg);
        if (Math.abs(delta[k]) <= 6) continue; // background (and antialiasing noise)
        const inBounds = x >= x0 && x <= x1 && y >= y0 && y <= y1;
        if (inBounds) ++inside;
        else ++outside;
        levels.add(Math.round(grey));
        sum += grey;
        sum2 += grey * grey;
      }
    const count = inside + outside;
    const std = count ? Math.sqrt(sum2 / count - (sum / count) ** 2) : 0;
    const area = Math.max(0, Math.min(x1, width) - Math.max(x0, 0)) * Math.max(0, Math.min(y1, height) - Math.max(y0, 0));
    return { width: width, height: height, inside, outside, levels: levels.size, std, area, delta: Array.from(delta) };
  }, { b64: png.toString('base64'), pad: 3 });
}

const waitIdle = (page) => page.evaluate(() => new Promise((resolve) => {
  const { map } = window.terragridGeo;
  if (map.loaded() && map.areTilesLoaded()) resolve();
  map.once('idle', resolve);
}));

// --------------------------------------------------------------------------------------- run
async function run() {
  base = await server.start();
  for (const i of SCANS) await server.postScan(sequence, veloPose, i);
  const status = await server.waitSettled(SCANS.length, { octree: false, timeoutMs: patient(60000) });
  console.log(`server at ${base}, ${status.scans_processed} scans [${elapsed()}]`);
  const tj = await (await fetch(`${base}/api/v1/terrain/mercator/tiles.json?encoding=terrarium&min_confidence=0.1`)).json();

  // SwiftShader: WebGL in software, no GPU needed (MapLibre needs WebGL 2).
  const browser = await launchBrowser(chromium, ['--use-angle=swiftshader', '--enable-unsafe-swiftshader']);
  try {
    const page = await openPage(browser, { viewport: VIEWPORT });
    await addPixelReader(page);
    // MapLibre asks for tiles next to the map that have no terrain: 404 is the documented answer.
    const { consoleErrors, offline } = watchPage(page, base, (text, where) => /status of 404/.test(text) && /\/terrain\/mercator\/\d+\/\d+\/\d+\.png/.test(where));
    const tiles = [];
    page.on('response', (r) => {
      const m = r.url().match(/\/api\/v1\/terrain\/mercator\/(\d+)\/(\d+)\/(\d+)\.png\?(.*)$/);
      if (m) tiles.push({ z: +m[1], x: +m[2], y: +m[3], status: r.status(), query: m[4] });
    });

    await page.goto(`${base}/geo.html`, { waitUntil: 'load' });
    await page.waitForFunction(() => window.terragridGeo && window.terragridGeo.map, null, { timeout: patient(20000) });
    await waitIdle(page);
    const webgl = await page.evaluate(() => {
      const gl = window.terragridGeo.map.painter && window.terragridGeo.map.painter.context.gl;
      return gl ? `${gl.getParameter(gl.VERSION)}` : 'none';
    });
    check('MapLibre has a WebGL context (SwiftShader)', /WebGL/.test(webgl), webgl);
    const status = await page.locator('#geo-status').textContent();
    check('the status line names the scans and the CRS', /6 scans/.test(status) && /transverse Mercator/.test(status), status);
    await page.screenshot({ path: path.join(args.artifacts, 'geo_view.png') });
    // The hillshade alone (the coloured raster and the controls off), lit from MapLibre's
    // default north-west.
    await page.addStyleTag({ content: '.maplibregl-control-container { display: none; }' });
    await page.evaluate(() => window.terragridGeo.map.setLayoutProperty('colour', 'visibility', 'none'));
    await waitIdle(page);
    await page.waitForTimeout(300);

    const dem = tiles.filter((t) => /encoding=terrarium/.test(t.query));
    const n = (z) => 2 ** z;
    const lonOf = (x, z) => (x / n(z)) * 360 - 180;
    const latOf = (y, z) => (Math.atan(Math.sinh(Math.PI * (1 - (2 * y) / n(z)))) * 180) / Math.PI;
    const ok200 = dem.filter((t) => t.status === 200);
    check('MapLibre asked for Web-Mercator tiles and got terrain', ok200.length > 0,
      `${dem.length} DEM tiles, ${ok200.length} with 200: ${ok200.slice(0, 3).map((t) => `${t.z}/${t.x}/${t.y}`).join(' ')}`);
    const [w, s, e, nn] = tj.bounds;
    const touches = (t) => lonOf(t.x, t.z) <= e && lonOf(t.x + 1, t.z) >= w && latOf(t.y + 1, t.z) <= nn && latOf(t.y, t.z) >= s;
    check('every 200 tile touches the TileJSON bounds, at a zoom in [minzoom, maxzoom]',
      ok200.every((t) => touches(t) && t.z >= tj.minzoom && t.z <= tj.maxzoom),
      `zooms ${[...new Set(ok200.map((t) => t.z))].join(',')}`);
    check('tiles answered 200 or 404 only', dem.every((t) => t.status === 200 || t.status === 404),
      dem.filter((t) => t.status !== 200 && t.status !== 404).map((t) => `${t.z}/${t.x}/${t.y}: ${t.status}`).join(' '));

    const mapBox = await page.locator('#geo-map').boundingBox();
    const shotA = await page.screenshot({ clip: mapBox, path: path.join(args.artifacts, 'geo_hillshade.png') });
    const a = await analyse(page, shotA);
    const share = a.inside / Math.max(1, a.area);
    // Only confident cells are terrain in a DEM tile. The terragrid mode gives no confidence to a
    // far cell without points of its own, so 6 KITTI scans shade about 5 % of the bounds
    // (5.6 % before that rule): the floor asks for terrain, not for a coverage figure.
    check('the hillshade has terrain pixels inside the map bounds', a.inside > 2000 && share > 0.03,
      `${a.inside} of ${Math.round(a.area)} px in bounds (${(100 * share).toFixed(1)} %)`);
    check('next to none outside the bounds', a.outside <= 0.01 * (a.inside + a.outside), `${a.outside} outside`);
    check('the shades vary with the terrain', a.levels >= 20 && a.std > 8, `${a.levels} grey levels, std ${a.std.toFixed(1)}`);

    // Lit from the opposite side: a slope facing the light turns away from it.
    await page.evaluate(() => {
      const { map } = window.terragridGeo;
      map.setPaintProperty('hillshade', 'hillshade-illumination-direction', 155);
    });
    await waitIdle(page);
    await page.waitForTimeout(300);
    const shotB = await page.screenshot({ clip: mapBox, path: path.join(args.artifacts, 'geo_hillshade_relit.png') });
    const b = await analyse(page, shotB);
    let sab = 0, saa = 0, sbb = 0, shaded = 0;
    for (let k = 0; k < a.delta.length; ++k) {
      if (Math.abs(a.delta[k]) <= 6 && Math.abs(b.delta[k]) <= 6) continue;
      sab += a.delta[k] * b.delta[k];
      saa += a.delta[k] ** 2;
      sbb += b.delta[k] ** 2;
      ++shaded;
    }
    const r = sab / Math.sqrt(Math.max(1e-9, saa * sbb));
    check('relit from the other side the shading inverts (it follows the slopes)', shaded > 2000 && r < -0.5,
      `correlation ${r.toFixed(2)} over ${shaded} px`);

    check('every request goes to the server itself', offline.length === 0, offline.slice(0, 3).join(', '));
    check('no console errors', consoleErrors.length === 0, consoleErrors.slice(0, 3).join(' | '));
  } finally {
    await browser.close();
  }
}

const watchdog = setTimeout(() => {
  console.log('FAIL the test did not finish in 280 s');
  server.stop();
  process.exit(1);
}, 280000);
run()
  .catch((err) => check('test ran', false, describeError(err)))
  .finally(() => {
    clearTimeout(watchdog);
    server.stop();
    finish();
  });
