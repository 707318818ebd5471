// The server's HTTP API v1 as the viewer uses it (ARCHITECTURE, HTTP API v1). Every URL is
// relative to the page, so the viewer works wherever the server mounts web/.

export const API = 'api/v1';

export class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

async function check(response) {
  if (response.ok) return response;
  let code = `http_${response.status}`;
  let message = `${response.status} ${response.statusText}`;
  try {
    const body = await response.json();
    if (body && body.error) {
      code = body.error.code || code;
      message = body.error.message || message;
    }
  } catch (_) {
    // not JSON: keep the status line
  }
  throw new ApiError(response.status, code, message);
}

export async function getJson(path, params) {
  const url = params ? `${API}/${path}?${new URLSearchParams(params)}` : `${API}/${path}`;
  const response = await check(await fetch(url, { cache: 'no-store' }));
  return response.json();
}

// A float32 little-endian binary route: 4 floats per record. `countHeader` names the header
// that carries the record count; the body length must agree with it.
export async function getFloat4(path, countHeader, params) {
  const url = params ? `${API}/${path}?${new URLSearchParams(params)}` : `${API}/${path}`;
  const response = await check(await fetch(url, { cache: 'no-store' }));
  const buffer = await response.arrayBuffer();
  if (buffer.byteLength % 16 !== 0) {
    throw new ApiError(response.status, 'bad_length', `${path}: ${buffer.byteLength} bytes is not a multiple of 16`);
  }
  const count = buffer.byteLength / 16;
  const declared = response.headers.get(countHeader);
  if (declared !== null && Number(declared) !== count) {
    throw new ApiError(response.status, 'bad_count', `${path}: ${countHeader} ${declared} but ${count} records`);
  }
  // DataView keeps this correct on big-endian machines too.
  const view = new DataView(buffer);
  const data = new Float32Array(count * 4);
  for (let i = 0; i < data.length; ++i) data[i] = view.getFloat32(i * 4, true);
  return { count, data };
}

export const getStatus = () => getJson('status');
export const getTileJson = (params) => getJson('terrain/tiles.json', params);
export const getPath = (vehicle) => getJson('path', vehicle ? { vehicle } : undefined);
export const getHeight = (x, y) => getJson('terrain/height', { x: x.toFixed(3), y: y.toFixed(3) });
export const getLastScan = (maxPoints) => getFloat4('scans/last.bin', 'X-Point-Count', { max_points: maxPoints });
// The occupied voxels of the whole obstacle map (live tree and store) in `box` ({min: [x, y, z],
// max: [x, y, z]}, map metres; without one the whole map).
export const getVoxels = (maxVoxels, box) => getFloat4('octree/voxels.bin', 'X-Voxel-Count', {
  max_voxels: maxVoxels,
  ...(box ? { min: box.min.map((v) => v.toFixed(2)).join(','), max: box.max.map((v) => v.toFixed(2)).join(',') } : {}),
});

// Loads an image through fetch (no cache) and decodes it to RGBA pixels on a canvas.
export async function getImagePixels(path, params) {
  const url = params ? `${API}/${path}?${new URLSearchParams(params)}` : `${API}/${path}`;
  const response = await check(await fetch(url, { cache: 'no-store' }));
  const blob = await response.blob();
  // premultiplyAlpha 'none' and no colour conversion: the channels are numbers, not colours.
  const bitmap = await createImageBitmap(blob, { premultiplyAlpha: 'none', colorSpaceConversion: 'none' });
  const canvas = document.createElement('canvas');
  canvas.width = bitmap.width;
  canvas.height = bitmap.height;
  const ctx = canvas.getContext('2d', { willReadFrequently: true });
  ctx.drawImage(bitmap, 0, 0);
  bitmap.close();
  const pixels = ctx.getImageData(0, 0, canvas.width, canvas.height).data;
  return { width: canvas.width, height: canvas.height, pixels, headers: response.headers };
}
