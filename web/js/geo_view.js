// The geo view: the terrain of a geo-anchored map (map.geo) in MapLibre GL, the way a GIS user
// puts terragrid's map on theirs. The Web-Mercator TileJSON (/api/v1/terrain/mercator/tiles.json,
// docs/api.md) feeds a raster-dem source drawn as a hillshade, and the colour-encoded tiles a
// raster layer under it. No base map: everything comes from this server. The page reloads the
// sources every few seconds so that new scans show up.
/* global maplibregl */
const DEM_TILEJSON = 'api/v1/terrain/mercator/tiles.json?encoding=terrarium&min_confidence=0.1';
const COLOUR_TILEJSON = 'api/v1/terrain/mercator/tiles.json?encoding=color&min_confidence=0.1';
const REFRESH_MS = 5000;
const BACKGROUND = '#8c8c8c'; // mid grey: hillshade shadows are darker, highlights lighter

const status = document.getElementById('geo-status');
function say(text, state = 'ok') {
  status.textContent = text;
  status.dataset.state = state;
}

async function tileJson(url) {
  const r = await fetch(url, { cache: 'no-store' });
  if (r.status === 404) throw new Error('this map has no geodetic anchor: set map.geo in the configuration (docs/configuration.md)');
  if (!r.ok) throw new Error(`${url}: HTTP ${r.status}`);
  return r.json();
}

function style(dem, colour) {
  const absolute = (u) => new URL(u, window.location.href).href;
  return {
    version: 8,
    sources: {
      terrain: { type: 'raster-dem', url: absolute(DEM_TILEJSON), encoding: 'terrarium', tileSize: 256 },
      colour: { type: 'raster', url: absolute(COLOUR_TILEJSON), tileSize: 256 },
    },
    layers: [
      { id: 'background', type: 'background', paint: { 'background-color': BACKGROUND } },
      { id: 'colour', type: 'raster', source: 'colour', paint: { 'raster-opacity': 0.75, 'raster-resampling': 'nearest' } },
      { id: 'hillshade', type: 'hillshade', source: 'terrain', paint: { 'hillshade-exaggeration': 0.8 } },
    ],
  };
}

async function start() {
  let dem;
  try {
    dem = await tileJson(DEM_TILEJSON);
  } catch (err) {
    say(err.message, 'error');
    return;
  }
  const [w, s, e, n] = dem.bounds;
  const map = new maplibregl.Map({
    container: 'geo-map',
    style: style(dem),
    bounds: [[w, s], [e, n]],
    fitBoundsOptions: { padding: 30 },
    maxZoom: dem.maxzoom + 3,
    attributionControl: false,
  });
  map.addControl(new maplibregl.NavigationControl(), 'top-right');
  map.addControl(new maplibregl.ScaleControl({ unit: 'metric' }), 'bottom-left');
  window.terragridGeo = { map, tileJson: dem, background: BACKGROUND, refreshes: 0 };
  const toggle = (id, layer) => document.getElementById(id).addEventListener('change', (ev) => {
    map.setLayoutProperty(layer, 'visibility', ev.target.checked ? 'visible' : 'none');
  });
  toggle('show-colour', 'colour');
  toggle('show-hillshade', 'hillshade');
  map.on('load', () => say(`${dem.scans} scans · ${dem.map_crs.name} · zoom ${dem.minzoom}–${dem.maxzoom}`));
  map.on('error', (ev) => say(`map: ${ev.error && ev.error.message}`, 'error'));
  // New scans: reload the tiles (TileJSON and tiles are no-cache; tiles carry ETags).
  let scans = dem.scans;
  setInterval(async () => {
    try {
      const now = await tileJson(DEM_TILEJSON);
      if (now.scans === scans) return;
      scans = now.scans;
      for (const id of ['terrain', 'colour']) map.getSource(id).setUrl(new URL(id === 'terrain' ? DEM_TILEJSON : COLOUR_TILEJSON, window.location.href).href);
      window.terragridGeo.refreshes += 1;
      say(`${now.scans} scans · ${now.map_crs.name} · zoom ${now.minzoom}–${now.maxzoom}`);
    } catch (err) {
      say(err.message, 'error');
    }
  }, REFRESH_MS);
}

start();
