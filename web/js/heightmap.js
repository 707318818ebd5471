// The terrain heightmap (GET /terrain/heightmap.png?encoding=terrarium): one pixel per grid cell
// over the whole sliding window.
//
// Orientation (server/tile_renderer): image row 0 is the window's +y (north) edge and column 0
// its −x (west) edge, as in a map tile; so pixel (row i, column j) has its centre at
//   x = X − L/2 + (j + ½)·s,  y = Y + L/2 − (i + ½)·s,
// with (X, Y) the grid position (the corner between the centre cells), L its side and s = L / width.

// Terrarium (ARCHITECTURE, Tiles): h = R·256 + G + B/256 − 32768; alpha 0 is an unknown cell.
export function decodeTerrarium({ width, height, pixels }) {
  const heights = new Float32Array(width * height);
  let known = 0;
  for (let i = 0, p = 0; i < heights.length; ++i, p += 4) {
    if (pixels[p + 3] === 0) {
      heights[i] = NaN;
    } else {
      heights[i] = pixels[p] * 256 + pixels[p + 1] + pixels[p + 2] / 256 - 32768;
      ++known;
    }
  }
  return { width, height, heights, known };
}

// Adds the map geometry to a decoded heightmap, from the status' grid {position, cells, resolution_m}.
export function placeHeightmap(decoded, grid) {
  const side = grid.cells * grid.resolution_m;
  const [gx, gy] = grid.position;
  const cellX = side / decoded.width;
  const cellY = side / decoded.height;
  return {
    ...decoded,
    west: gx - side / 2,
    north: gy + side / 2,
    cellX,
    cellY,
    // Centre of pixel (i, j) in map metres.
    centre(i, j) {
      return [gx - side / 2 + (j + 0.5) * cellX, gy + side / 2 - (i + 0.5) * cellY];
    },
  };
}
