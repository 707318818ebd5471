// The 3-D view's terrain beyond the live window (issue 12: the viewer shows the whole map, not
// only the window). The height tiles of the box the view looks at — the server answers them from
// the live window first, then from the store — at the finest zoom that covers the box in at most
// MAX_SIDE pixels a side, stitched and cropped into one heightmap placed like heightmap.js's.
// Pixels whose centre lies inside the live window are left unknown: the window's own surface,
// one vertex per cell, is drawn there.
//
// Tile geometry (ARCHITECTURE, Tiles; map_view.js): at zoom z a pixel is
// metres_per_pixel · 2^(maxzoom − z) metres, tile (x, y) covers map x ∈ [x·T, (x+1)·T] and
// y ∈ [−(y+1)·T, −y·T], T = 256 pixels; pixel (row i, column j) of it has its centre at
// x = x·T + (j + ½)·p, y = −y·T − (i + ½)·p.
import { getImagePixels } from './api.js';
import { decodeTerrarium } from './heightmap.js';

const TILE = 256;
export const MAX_SIDE = 320; // pixels a side of the stitched heightmap (≤ 2 × 2 tiles … 3 × 3)

// The zoom and pixel size for a box of side `side` metres.
export function farZoom(tileJson, side) {
  const mpp = Number(tileJson.metres_per_pixel);
  const maxzoom = Number(tileJson.maxzoom);
  const minzoom = Number(tileJson.minzoom);
  const steps = Math.max(0, Math.ceil(Math.log2(side / (MAX_SIDE * mpp))));
  const z = Math.max(minzoom, maxzoom - steps);
  return { z, pixel: mpp * Math.pow(2, maxzoom - z) };
}

// `box`: {centre: [x, y], half} (map metres); `window`: the live heightmap's placement
// ({west, north, cellX, width, height}) or null; `layer`: 'height' or 'confidence'. Returns a
// heightmap ({width, height, heights, known, west, north, cellX, cellY, centre(i, j), zoom}) whose
// `heights` hold the layer's values (NaN: unknown or inside the window).
export async function fetchFarTerrain(tileJson, box, window, layer = 'height') {
  const { z, pixel } = farZoom(tileJson, 2 * box.half);
  const T = TILE * pixel;
  const [cx, cy] = box.centre;
  // The crop in pixels of the zoom's global pixel grid (column u: x ∈ [u·p, (u+1)·p]; row v:
  // y ∈ [−(v+1)·p, −v·p]).
  const u0 = Math.floor((cx - box.half) / pixel);
  const u1 = Math.ceil((cx + box.half) / pixel);
  const v0 = Math.floor(-(cy + box.half) / pixel);
  const v1 = Math.ceil(-(cy - box.half) / pixel);
  const width = u1 - u0;
  const height = v1 - v0;
  const heights = new Float32Array(width * height).fill(NaN);
  const tx0 = Math.floor(u0 / TILE);
  const tx1 = Math.floor((u1 - 1) / TILE);
  const ty0 = Math.floor(v0 / TILE);
  const ty1 = Math.floor((v1 - 1) / TILE);
  const asks = [];
  for (let ty = ty0; ty <= ty1; ++ty) {
    for (let tx = tx0; tx <= tx1; ++tx) {
      asks.push(getImagePixels(`terrain/tiles/${z}/${tx}/${ty}.png`, { layer, encoding: 'terrarium' }).then((img) => ({ tx, ty, img })));
    }
  }
  const inWindow = (x, y) => window && x > window.west && x < window.west + window.cellX * window.width &&
    y < window.north && y > window.north - window.cellX * window.height;
  let known = 0;
  for (const { tx, ty, img } of await Promise.all(asks)) {
    const tile = decodeTerrarium(img);
    for (let i = 0; i < tile.height; ++i) {
      const v = ty * TILE + i;
      if (v < v0 || v >= v1) continue;
      for (let j = 0; j < tile.width; ++j) {
        const u = tx * TILE + j;
        if (u < u0 || u >= u1) continue;
        const h = tile.heights[i * tile.width + j];
        if (!Number.isFinite(h) || inWindow((u + 0.5) * pixel, -(v + 0.5) * pixel)) continue;
        heights[(v - v0) * width + (u - u0)] = h;
        ++known;
      }
    }
  }
  const west = u0 * pixel;
  const north = -v0 * pixel;
  return {
    width,
    height,
    heights,
    known,
    west,
    north,
    cellX: pixel,
    cellY: pixel,
    zoom: z,
    tileSide: T,
    centre(i, j) {
      return [west + (j + 0.5) * pixel, north - (i + 0.5) * pixel];
    },
  };
}
