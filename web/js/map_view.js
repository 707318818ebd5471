// The map: the server's terrain tiles in Leaflet, in the map frame's metres.
//
// Tile geometry (ARCHITECTURE, Tiles): at zoom z a tile pixel is resolution · 2^(maxzoom − z)
// metres; tile (x, y) covers map x ∈ [x·T, (x+1)·T] and map y ∈ [−(y+1)·T, −y·T] with
// T = 256 · pixel size. Leaflet's latlng is (lat, lng) = (map y, map x).
/* global L */
import { getHeight, ApiError } from './api.js';

// A CRS in which a LatLng is a map position in metres and, at zoom `maxzoom`, one screen pixel
// is `mpp` metres. Leaflet computes pixel = scale(z) · transformation(x, y): the transformation
// turns metres into maxzoom pixels (y flipped, so north is up and the tile row grows south), and
// the scale is 2^(z − maxzoom).
export function terragridCrs(mpp, maxzoom) {
  return L.extend({}, L.CRS.Simple, {
    transformation: new L.Transformation(1 / mpp, 0, -1 / mpp, 0),
    scale: (zoom) => Math.pow(2, zoom - maxzoom),
    zoom: (scale) => Math.log(scale) / Math.LN2 + maxzoom,
    infinite: true,
  });
}

// Tiles of one layer/encoding, with a `refresh(version)` that swaps each shown tile for the
// new one only once the new image has loaded, so the map never flashes empty while it follows
// the server.
const TerrainTileLayer = L.TileLayer.extend({
  options: { layer: 'height', encoding: 'color', version: 0 },

  getTileUrl(coords) {
    const z = this._getZoomForUrl();
    const path = this._url.replace('{z}', z).replace('{x}', coords.x).replace('{y}', coords.y);
    const [base, query] = path.split('?');
    const params = new URLSearchParams(query || '');
    params.set('layer', this.options.layer);
    params.set('encoding', this.options.encoding);
    // Cells below this confidence are left transparent (0.1: the terrain evaluation's threshold).
    if (this.options.minConfidence !== undefined) params.set('min_confidence', String(this.options.minConfidence));
    // A fixed height range (the legend's): a colour then means the same height everywhere.
    if (this.options.range) {
      params.set('min', String(this.options.range[0]));
      params.set('max', String(this.options.range[1]));
    }
    // The viewer's own cache key: a tile changes with every scan, its URL must too.
    params.set('v', String(this.options.version));
    return `${base}?${params}`;
  },

  refresh(version) {
    if (version === this.options.version) return;
    this.options.version = version;
    for (const key of Object.keys(this._tiles || {})) {
      const tile = this._tiles[key];
      const url = this.getTileUrl(tile.coords);
      const next = new Image();
      next.onload = () => {
        if (this._tiles[key] === tile) tile.el.src = url;
      };
      next.src = url;
    }
  },
});

function formatMetres(v) {
  return v.toFixed(2);
}

export class MapView {
  constructor(element, tileJson, readout) {
    this.tileJson = tileJson;
    this.readout = readout;
    const mpp = Number(tileJson.metres_per_pixel);
    const maxzoom = Number(tileJson.maxzoom);
    const minzoom = Number(tileJson.minzoom);
    if (!(mpp > 0) || !Number.isFinite(maxzoom) || !Number.isFinite(minzoom)) {
      throw new Error(`tiles.json lacks metres_per_pixel/minzoom/maxzoom: ${JSON.stringify(tileJson)}`);
    }
    this.crs = terragridCrs(mpp, maxzoom);
    this.map = L.map(element, {
      crs: this.crs,
      minZoom: minzoom,
      maxZoom: maxzoom + 3,
      zoomSnap: 1,
      attributionControl: true,
      // Refreshed tiles swap in place; a fade would make them blink.
      fadeAnimation: false,
    });
    this.map.attributionControl.setPrefix(false);
    this.map.attributionControl.addAttribution(`terragrid · frame “${tileJson.frame || 'map'}” · ${mpp} m/px at z${maxzoom}`);

    const template = (tileJson.tiles && tileJson.tiles[0]) || 'api/v1/terrain/tiles/{z}/{x}/{y}.png';
    const common = {
      tileSize: 256,
      minZoom: minzoom,
      maxZoom: maxzoom + 3,
      maxNativeZoom: maxzoom,
      minNativeZoom: minzoom,
      noWrap: true,
      keepBuffer: 2,
      updateWhenZooming: false,
    };
    this.layers = {
      terrain: new TerrainTileLayer(template, { ...common, layer: 'height', encoding: 'color', minConfidence: 0.1 }),
      confidence: new TerrainTileLayer(template, { ...common, layer: 'confidence', encoding: 'color', opacity: 0.75 }),
      obstacles: new TerrainTileLayer(template, { ...common, layer: 'obstacles', encoding: 'color' }),
      // Navigation layers, computed by the server per tile over the whole map: the 2-D occupancy
      // grid (from the accumulated octree) and the traversability 0-1 (slope, step, roughness).
      occupancy: new TerrainTileLayer(template, { ...common, layer: 'occupancy', encoding: 'color', minConfidence: 0.1 }),
      traversability: new TerrainTileLayer(template, { ...common, layer: 'traversability', encoding: 'color', minConfidence: 0.1, opacity: 0.85 }),
    };
    this.layers.terrain.addTo(this.map);

    this.gridOutline = L.rectangle([[0, 0], [0, 0]], { color: '#4fa3ff', weight: 1, fill: false, dashArray: '4 4', interactive: false });
    this.path = L.polyline([], { color: '#ffd23f', weight: 2, opacity: 0.9, interactive: false });
    this.vehicle = L.marker([0, 0], {
      icon: L.divIcon({ className: 'vehicle-marker', iconSize: [14, 14] }),
      interactive: false,
      keyboard: false,
    });
    this.gridOutline.addTo(this.map);
    this.path.addTo(this.map);

    L.control
      .layers(
        { 'terrain height (color)': this.layers.terrain },
        {
          confidence: this.layers.confidence,
          obstacles: this.layers.obstacles,
          occupancy: this.layers.occupancy,
          traversability: this.layers.traversability,
          'driven path': this.path,
          'grid window': this.gridOutline,
        },
        { collapsed: false },
      )
      .addTo(this.map);
    L.control.scale({ metric: true, imperial: false, maxWidth: 160 }).addTo(this.map);
    const FitControl = L.Control.extend({
      onAdd: () => {
        const bar = L.DomUtil.create('div', 'leaflet-bar');
        const a = L.DomUtil.create('a', 'fit-grid', bar);
        a.href = '#';
        a.title = 'show the whole grid window';
        a.setAttribute('role', 'button');
        // Four corners of a frame (no icon font needed).
        a.innerHTML =
          '<svg width="14" height="14" viewBox="0 0 14 14" fill="none" stroke="currentColor" stroke-width="1.6">' +
          '<path d="M1 5V1h4M9 1h4v4M13 9v4H9M5 13H1V9"/></svg>';
        L.DomEvent.on(a, 'click', (e) => {
          L.DomEvent.stop(e);
          this.fitGrid();
        });
        return bar;
      },
    });
    new FitControl({ position: 'topleft' }).addTo(this.map);

    this.map.setView(this.initialCentre(), Math.max(minzoom, maxzoom - 2));
    this.centred = false;
    this.follow = true;
    this.map.on('click', (e) => this.showHeight(e.latlng));
    this.clickMarker = null;
  }

  fitGrid() {
    if (this.hasGrid) this.map.fitBounds(this.gridOutline.getBounds(), { animate: false });
  }

  initialCentre() {
    // The window in map metres (west, south, east, north); TileJSON's `bounds` would be WGS84.
    const b = this.tileJson.extent_m;
    if (Array.isArray(b) && b.length === 4 && b.every(Number.isFinite) && b[2] > b[0] && b[3] > b[1]) {
      return [(b[1] + b[3]) / 2, (b[0] + b[2]) / 2];
    }
    return [0, 0];
  }

  // Tile (x, y) at zoom z ↔ map metres, from the CRS (used by the browser test too).
  tileBounds(x, y, z) {
    const size = 256;
    const nw = this.crs.pointToLatLng(L.point(x * size, y * size), z);
    const se = this.crs.pointToLatLng(L.point((x + 1) * size, (y + 1) * size), z);
    return { west: nw.lng, east: se.lng, north: nw.lat, south: se.lat };
  }

  async showHeight(latlng) {
    const x = latlng.lng;
    const y = latlng.lat;
    const where = `x ${formatMetres(x)} m, y ${formatMetres(y)} m`;
    let text;
    try {
      const h = await getHeight(x, y);
      if (h.known === false || h.height === null || h.height === undefined || !Number.isFinite(Number(h.height))) {
        text = `${where}: no height measured yet`;
      } else {
        text = `${where}: height ${Number(h.height).toFixed(2)} m, confidence ${Number(h.confidence).toFixed(3)}`;
        // The navigation layers of the cell, where the server knows them.
        if (Number.isFinite(h.slope_deg)) {
          text += `, slope ${h.slope_deg.toFixed(1)}°, step ${h.step_m.toFixed(2)} m, traversability ${h.traversability.toFixed(2)}`;
        }
        if (h.occupancy) text += `, ${h.occupancy}`;
      }
    } catch (err) {
      text = err instanceof ApiError && err.status === 404 ? `${where}: outside the grid` : `${where}: ${err.message}`;
    }
    this.readout.textContent = text;
    if (!this.clickMarker) {
      this.clickMarker = L.popup({ autoPan: false, closeButton: true });
    }
    this.clickMarker.setLatLng(latlng).setContent(text.replace(': ', '<br>')).openOn(this.map);
    return text;
  }

  // Follows the server: the grid window and the vehicle from a new status.
  updateGeometry(status) {
    const g = status.grid;
    if (g && Array.isArray(g.position) && g.cells > 0 && g.resolution_m > 0) {
      const half = (g.cells * g.resolution_m) / 2;
      const [gx, gy] = g.position;
      this.gridOutline.setBounds([[gy - half, gx - half], [gy + half, gx + half]]);
      this.hasGrid = true;
      if (!this.centred && g.initialized !== false) {
        // First placed window: show all of it, then leave the view to the user.
        this.fitGrid();
        this.centred = true;
      }
    }
    const v = status.vehicle;
    if (v && Number.isFinite(v.x) && Number.isFinite(v.y)) {
      this.vehicle.setLatLng([v.y, v.x]);
      if (!this.map.hasLayer(this.vehicle)) this.vehicle.addTo(this.map);
      // Keep the vehicle in the middle 60 % of the view while following.
      if (this.follow && this.centred && !this.map.getBounds().pad(-0.2).contains(this.vehicle.getLatLng())) {
        this.map.panTo(this.vehicle.getLatLng(), { animate: false });
      }
    }
  }

  // A new data version: every tile shown is fetched again and swapped in when it has loaded.
  // The height legend's range (metres): the terrain tiles are drawn over it from now on.
  setHeightRange(lo, hi) {
    if (!(Number.isFinite(lo) && Number.isFinite(hi) && hi > lo)) return false;
    this.layers.terrain.options.range = [lo, hi];
    this.layers.terrain.options.version = null;
    return true;
  }

  refreshTiles(version) {
    for (const layer of Object.values(this.layers)) {
      if (this.map.hasLayer(layer)) layer.refresh(version);
      else layer.options.version = version;
    }
  }

  setPath(points) {
    this.path.setLatLngs(points.map((p) => [p[1], p[0]]));
  }

  // Loaded tile images of a layer (terrain, confidence, obstacles, occupancy, traversability),
  // for the browser test.
  loadedTiles(name = 'terrain') {
    return Object.values(this.layers[name]._tiles || {})
      .filter((t) => t.loaded && t.el.complete && t.el.naturalWidth > 0)
      .map((t) => ({ el: t.el, coords: { x: t.coords.x, y: t.coords.y, z: t.coords.z } }));
  }
}
