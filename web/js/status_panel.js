// The status panel: every <dd data-key="a.b"> shows that field of GET /status. The raw value
// stays in data-value (what the browser test compares); the text is for people.

function lookup(object, key) {
  return key.split('.').reduce((o, k) => (o === null || o === undefined ? undefined : o[k]), object);
}

// Never "-0.00": a value that rounds to zero shows as zero.
const fixed = (digits) => (v) => (Number.isFinite(v) ? (Math.abs(v) < 0.5 * 10 ** -digits ? 0 : v).toFixed(digits) : '–');
const integer = (v) => (Number.isFinite(v) ? String(Math.round(v)) : '–');

function mebibytes(v) {
  return Number.isFinite(v) ? `${(v / 1048576).toFixed(2)} MiB` : '–';
}

function duration(v) {
  if (!Number.isFinite(v)) return '–';
  const s = Math.floor(v);
  const h = Math.floor(s / 3600);
  const m = Math.floor((s % 3600) / 60);
  return h > 0 ? `${h} h ${m} min` : m > 0 ? `${m} min ${s % 60} s` : `${s} s`;
}

const FORMATS = {
  scans_per_second: fixed(2),
  uptime_s: duration,
  'octree.memory_bytes': mebibytes,
  'octree.resolution_m': (v) => (Number.isFinite(v) ? `${Number(v.toPrecision(6))} m` : '–'),
  vehicle: (v) => (v ? `${fixed(2)(v.x)}, ${fixed(2)(v.y)}, ${fixed(2)(v.z)}` : 'no scan yet'),
  'grid.position': (v) => (Array.isArray(v) ? `${fixed(2)(v[0])}, ${fixed(2)(v[1])}` : '–'),
  grid: (v) => (v ? `${v.cells}² × ${Number(Number(v.resolution_m).toPrecision(6))} m` : '–'),
};

function format(key, value) {
  if (FORMATS[key]) return FORMATS[key](value);
  if (key.startsWith('timing_ms.') || key === 'octree.insert_ms_last') return fixed(2)(value);
  return integer(value);
}

export class StatusPanel {
  constructor(root) {
    this.cells = Array.from(root.querySelectorAll('dd[data-key]'));
  }

  update(status) {
    for (const dd of this.cells) {
      const key = dd.dataset.key;
      const value = lookup(status, key);
      dd.dataset.value = JSON.stringify(value === undefined ? null : value);
      dd.textContent = value === undefined ? '–' : format(key, value);
    }
  }
}
