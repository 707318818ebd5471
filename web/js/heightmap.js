// The terrain heightmap (GET /terrain/heightmap.png?encoding=terrarium): one pixel per grid cell
// over the whole sliding window.
//
// Orientation (core TileRenderer::renderHeightmap): image row 0 is the window's +y (north) edge and column 0
// its −x (west) edge, as in a map tile; so pixel (row i, column j) has its centre at
//   x = X − L/2 + (j + ½)·s,  y = Y + L/2 − (i + ½)·s,
// with (X, Y) the grid position (the corner between the centre cells), L its side and s = L / width
// (the server sends west = X − L/2, north = Y + L/2 and s as response headers).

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

// Adds the map geometry to a decoded heightmap: from the image's own X-Map-West, X-Map-North
// and X-Metres-Per-Pixel headers (the window it was rendered from), else from the status' grid
// {position, cells, resolution_m} (which may be a scan older or newer than the image).
export function placeHeightmap(decoded, headers, grid) {
  let west = Number(headers && headers.get('X-Map-West'));
  let north = Number(headers && headers.get('X-Map-North'));
  let cell = Number(headers && headers.get('X-Metres-Per-Pixel'));
  const fromHeaders = headers && headers.get('X-Map-West') !== null && Number.isFinite(west) && Number.isFinite(north) && cell > 0;
  if (!fromHeaders) {
    const side = grid.cells * grid.resolution_m;
    west = grid.position[0] - side / 2;
    north = grid.position[1] + side / 2;
    cell = side / decoded.width;
  }
  return {
    ...decoded,
    west,
    north,
    cellX: cell,
    cellY: cell,
    fromHeaders,
    // Centre of pixel (row i, column j) in map metres.
    centre(i, j) {
      return [west + (j + 0.5) * cell, north - (i + 0.5) * cell];
    },
  };
}
