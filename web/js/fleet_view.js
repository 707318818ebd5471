// Every vehicle on the map (GET /status → vehicles): its driven path (GET /path?vehicle=ID) and
// its position in a colour of its own, and the list of vehicles (id, scans, last seen, lag).
// The default vehicle keeps the map's own path and marker (yellow); the named ones get the
// palette below, in /status order, so a vehicle keeps its colour while it stays on the server.

const DEFAULT_COLOUR = '#ffd23f'; // the map's own path colour (map_view.js)
const PALETTE = ['#ff5fa2', '#36d6e7', '#9dff5c', '#ff8c42', '#b28dff', '#ffffff', '#4fa3ff', '#e63946'];

export function vehicleColour(index) {
  return index === 0 ? DEFAULT_COLOUR : PALETTE[(index - 1) % PALETTE.length];
}

export class FleetView {
  // `map`: the MapView (Leaflet map in map.map); `list`: the element of the vehicle list.
  constructor(map, list) {
    this.mapView = map;
    this.list = list;
    this.vehicles = []; // from the last status
    this.layers = new Map(); // id → { path, marker, colour }
  }

  // A new status: the list, and a marker per named vehicle.
  update(status) {
    const vehicles = Array.isArray(status.vehicles) ? status.vehicles : [];
    this.vehicles = vehicles;
    const seen = new Set();
    vehicles.forEach((v, i) => {
      seen.add(v.id);
      if (i === 0) return; // the default vehicle: the map's own marker and path
      const colour = vehicleColour(i);
      let layer = this.layers.get(v.id);
      if (!layer) {
        layer = {
          colour,
          path: L.polyline([], { color: colour, weight: 2, opacity: 0.9, interactive: false }),
          marker: L.circleMarker([0, 0], { radius: 6, color: '#000', weight: 1, fillColor: colour, fillOpacity: 1 }),
        };
        layer.marker.bindTooltip(v.id, { permanent: false });
        layer.path.addTo(this.mapView.map);
        this.layers.set(v.id, layer);
      }
      layer.colour = colour;
      layer.path.setStyle({ color: colour });
      layer.marker.setStyle({ fillColor: colour });
      const p = v.position;
      if (p && Number.isFinite(p.x) && Number.isFinite(p.y)) {
        layer.marker.setLatLng([p.y, p.x]);
        if (!this.mapView.map.hasLayer(layer.marker)) layer.marker.addTo(this.mapView.map);
      }
    });
    // Vehicles freed by the server leave the map.
    for (const [id, layer] of this.layers) {
      if (seen.has(id)) continue;
      layer.path.remove();
      layer.marker.remove();
      this.layers.delete(id);
    }
    this.renderList();
  }

  // The named vehicles' paths (the default one's is fetched with the 3-D data).
  async refreshPaths(getPath) {
    const jobs = this.vehicles.slice(1).map((v) =>
      getPath(v.id).then((p) => {
        const layer = this.layers.get(v.id);
        if (layer && Array.isArray(p.points)) layer.path.setLatLngs(p.points.map((q) => [q[1], q[0]]));
      }),
    );
    await Promise.allSettled(jobs);
  }

  renderList() {
    const rows = this.vehicles.map((v, i) => {
      const li = document.createElement('li');
      li.dataset.vehicle = v.id;
      const swatch = document.createElement('span');
      swatch.className = 'swatch';
      swatch.style.background = vehicleColour(i);
      const name = document.createElement('span');
      name.className = 'vehicle-id';
      name.textContent = v.id;
      const info = document.createElement('span');
      info.className = 'vehicle-info';
      const seen = Number.isFinite(v.last_seen_s) ? `${v.last_seen_s.toFixed(1)} s ago` : '–';
      info.textContent = `${v.scans} scans · ${seen} · ${v.queued_scans} queued`;
      li.append(swatch, name, info);
      li.addEventListener('click', () => {
        const p = v.position;
        if (p && Number.isFinite(p.x)) this.mapView.map.panTo([p.y, p.x], { animate: false });
      });
      return li;
    });
    this.list.replaceChildren(...rows);
  }

  // For the browser test: what the map draws per vehicle.
  drawn() {
    const out = {};
    for (const [id, layer] of this.layers) {
      const at = layer.marker.getLatLng();
      out[id] = {
        colour: layer.colour,
        pathPoints: layer.path.getLatLngs().length,
        path: layer.path.getLatLngs().map((q) => [q.lng, q.lat]),
        marker: this.mapView.map.hasLayer(layer.marker),
        markerAt: [at.lng, at.lat],
      };
    }
    return out;
  }
}
