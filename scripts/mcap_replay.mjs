#!/usr/bin/env node
// Streams the LiDAR scans of a ROS 2 .mcap (rosbag2, CDR) into a running terragrid-server: the
// clouds of a sensor_msgs/msg/PointCloud2 topic, each with its pose from TF (/tf and /tf_static,
// a chain of frames from --map-frame to the cloud's frame) or a nav_msgs/msg/Odometry topic.
//
//   node scripts/mcap_replay.mjs --url URL --bag FILE [--cloud-topic T]
//        (--tf [--map-frame F] | --odom-topic T) [--frames LIST] [--rate R]
//        [--labels-out DIR] [--json] [--token T]
//
// The flags, the progress line and the exit codes are those of scripts/bag_replay.py and
// kitti_replay.py: 0 done; 1 a broken file, a bad argument or an error answer from the server;
// 2 the server cannot be reached (and, as with Python's argparse, a malformed command line);
// 130 interrupted. Point fields, NaN points and pose lookup as bag_replay.py (see there); the
// pose arithmetic is the same IEEE operations in the same order, so both clients send the same
// bits for the same bag contents. Chunks compressed with zstd, lz4 or bz2 are read
// (@mcap/support). Needs `npm ci` in scripts/ (scripts/setup.sh does it).
import fs from "node:fs";
import http from "node:http";
import https from "node:https";
import path from "node:path";

import { McapIndexedReader, McapStreamReader } from "@mcap/core";

import {
  ODOMETRY,
  POINT_CLOUD2,
  TF_MESSAGE,
  decodeOdometry,
  decodePointCloud2,
  decodeTfMessage,
} from "./ros2_messages.mjs";

const PROG = "mcap_replay";
const MAX_BUSY_TRIES = 10;

class ReplayError extends Error {
  constructor(message, code = 1) {
    super(message);
    this.code = code;
  }
}

// ---- frame lists ("0-2", "9-3,2-0", "5,7,9"), as kitti_replay.parse_frame_list ---------------

export function parseFrameList(text) {
  const frames = [];
  for (const item of text.split(",")) {
    if (item === "") throw new Error(`empty item in scan list '${text}'`);
    const parts = item.split("-");
    if (parts.length > 2) throw new Error(`bad scan number in '${item}'`);
    const numbers = parts.map((p) => {
      if (!/^[0-9]{1,9}$/.test(p)) throw new Error(`bad scan number in '${item}'`);
      return Number(p);
    });
    if (numbers.length === 1) {
      frames.push(numbers[0]);
    } else {
      const [first, last] = numbers;
      const step = first <= last ? 1 : -1;
      for (let k = first; k !== last + step; k += step) frames.push(k);
    }
  }
  return frames;
}

// ---- PointCloud2 → raw xyzi (float32 little-endian) ---------------------------------------------

const FIELD_SIZE = { 1: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4, 7: 4, 8: 8 };

function fieldReader(view, datatype, little) {
  switch (datatype) {
    case 1: return (o) => view.getInt8(o);
    case 2: return (o) => view.getUint8(o);
    case 3: return (o) => view.getInt16(o, little);
    case 4: return (o) => view.getUint16(o, little);
    case 5: return (o) => view.getInt32(o, little);
    case 6: return (o) => view.getUint32(o, little);
    case 7: return (o) => view.getFloat32(o, little);
    case 8: return (o) => view.getFloat64(o, little);
    default: return null;
  }
}

export function cloudToXyzi(msg, where) {
  const byName = new Map();
  for (const f of msg.fields) if (!byName.has(f.name)) byName.set(f.name, f);
  for (const axis of ["x", "y", "z"]) {
    if (!byName.has(axis)) {
      const names = msg.fields.map((f) => f.name).join(", ") || "none";
      throw new ReplayError(`${where}: the cloud has no '${axis}' field (fields: ${names})`);
    }
  }
  const { width, height, point_step: step, row_step: rowStep, data } = msg;
  if (step <= 0) throw new ReplayError(`${where}: bad point_step ${step}`);
  if (width * step > rowStep)
    throw new ReplayError(`${where}: row_step ${rowStep} is less than width ${width} x point_step ${step}`);
  if (data.length < rowStep * height)
    throw new ReplayError(`${where}: ${data.length} data bytes, but height ${height} x row_step ${rowStep} needs ${rowStep * height}`);
  const view = new DataView(data.buffer, data.byteOffset, data.byteLength);
  const little = !msg.is_bigendian;
  const readers = [];
  for (const name of ["x", "y", "z", "intensity"]) {
    const f = byName.get(name);
    if (!f) {
      readers.push(null);
      continue;
    }
    const read = fieldReader(view, f.datatype, little);
    if (!read || (name !== "intensity" && f.datatype !== 7 && f.datatype !== 8))
      throw new ReplayError(`${where}: field '${name}' has datatype ${f.datatype} (x, y, z must be FLOAT32 or FLOAT64)`);
    if (f.count < 1 || f.offset + FIELD_SIZE[f.datatype] > step)
      throw new ReplayError(`${where}: field '${name}' (offset ${f.offset}, count ${f.count}) does not fit point_step ${step}`);
    readers.push({ read, offset: f.offset });
  }
  const out = new Float32Array(width * height * 4);
  // Little-endian FLOAT32 on 4-byte strides (the usual cloud): read through a Float32Array of
  // the data (copied once to an aligned buffer when the message's bytes are not aligned).
  const hostLittle = new Uint8Array(new Uint16Array([1]).buffer)[0] === 1;
  let words = null;
  if (little === hostLittle && step % 4 === 0 && rowStep % 4 === 0) {
    const aligned = data.byteOffset % 4 === 0 ? data : data.slice();
    words = new Float32Array(aligned.buffer, aligned.byteOffset, Math.floor(aligned.byteLength / 4));
  }
  // Field by field, a tight loop each (FLOAT32 and FLOAT64 without a call per value).
  for (let c = 0; c < 4; ++c) {
    const r = readers[c];
    if (!r) continue;  // no intensity: 0
    const { offset } = r;
    const datatype = byName.get(["x", "y", "z", "intensity"][c]).datatype;
    let k = c;
    for (let row = 0; row < height; ++row) {
      let o = row * rowStep + offset;
      if (datatype === 7 && words !== null && offset % 4 === 0) {
        const stride = step / 4;
        let w = o / 4;
        for (let col = 0; col < width; ++col, w += stride, k += 4) out[k] = words[w];
      } else if (datatype === 7) {
        for (let col = 0; col < width; ++col, o += step, k += 4) out[k] = view.getFloat32(o, little);
      } else if (datatype === 8) {
        // Float32Array rounds a FLOAT64 once, to nearest, as numpy's astype.
        for (let col = 0; col < width; ++col, o += step, k += 4) out[k] = view.getFloat64(o, little);
      } else {
        for (let col = 0; col < width; ++col, o += step, k += 4) out[k] = r.read(o);
      }
    }
  }
  return out;
}

// ---- rigid transforms (3×4 rows), the arithmetic of bag_replay.py --------------------------------

export function quaternionMatrix(position, quaternion) {
  let [x, y, z, w] = quaternion.map(Number);
  const n = Math.sqrt(x * x + y * y + z * z + w * w);
  if (!Number.isFinite(n) || n < 1e-9) throw new Error("the orientation quaternion is zero or not finite");
  x = x / n; y = y / n; z = z / n; w = w / n;
  const [px, py, pz] = position.map(Number);
  if (![px, py, pz].every(Number.isFinite)) throw new Error("the position is not finite");
  return [
    [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w), px],
    [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w), py],
    [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y), pz],
  ];
}

export function compose(a, b) {
  const out = [];
  for (let i = 0; i < 3; ++i) {
    const row = [];
    for (let j = 0; j < 3; ++j) row.push(a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j]);
    row.push(a[i][0] * b[0][3] + a[i][1] * b[1][3] + a[i][2] * b[2][3] + a[i][3]);
    out.push(row);
  }
  return out;
}

function slerp(q0, q1, t) {
  let dot = q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3];
  if (dot < 0.0) {
    q1 = q1.map((v) => -v);
    dot = -dot;
  }
  let q;
  if (dot > 0.9995) {
    q = [0, 1, 2, 3].map((k) => q0[k] + t * (q1[k] - q0[k]));
  } else {
    const theta = Math.acos(dot);
    const s0 = Math.sin((1.0 - t) * theta) / Math.sin(theta);
    const s1 = Math.sin(t * theta) / Math.sin(theta);
    q = [0, 1, 2, 3].map((k) => s0 * q0[k] + s1 * q1[k]);
  }
  const n = Math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  return q.map((v) => v / n);
}

class PoseTrack {
  constructor() {
    this.items = [];  // [ns (bigint), position, quaternion]
  }

  add(ns, position, quaternion) {
    this.items.push([ns, position, quaternion]);
  }

  finish() {
    this.items.sort((a, b) => (a[0] < b[0] ? -1 : a[0] > b[0] ? 1 : 0));
  }

  at(ns, toleranceNs) {
    const s = this.items;
    let lo = 0, hi = s.length;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (s[mid][0] < ns) lo = mid + 1;
      else hi = mid;
    }
    if (lo < s.length && s[lo][0] === ns) return quaternionMatrix(s[lo][1], s[lo][2]);
    const before = lo > 0 ? lo - 1 : null;
    const after = lo < s.length ? lo : null;
    const dist = (k) => (s[k][0] > ns ? s[k][0] - ns : ns - s[k][0]);
    if (before === null || after === null) {
      const end = after === null ? before : after;
      if (end === null || dist(end) > toleranceNs) return null;
      return quaternionMatrix(s[end][1], s[end][2]);
    }
    if ((dist(before) < dist(after) ? dist(before) : dist(after)) > toleranceNs) return null;
    const t = Number(ns - s[before][0]) / Number(s[after][0] - s[before][0]);
    const [p0, q0] = [s[before][1], s[before][2]];
    const [p1, q1] = [s[after][1], s[after][2]];
    const position = [0, 1, 2].map((i) => p0[i] + t * (p1[i] - p0[i]));
    return quaternionMatrix(position, slerp(q0, q1, t));
  }
}

const stripSlash = (f) => f.replace(/^\/+/, "");
const stampNs = (stamp) => BigInt(stamp.sec) * 1000000000n + BigInt(stamp.nanosec);

class TfTree {
  constructor() {
    this.parent = new Map();
    this.dynamic = new Map();
    this.static = new Map();
  }

  add(t, isStatic) {
    const parent = stripSlash(t.header.frame_id);
    const child = stripSlash(t.child_frame_id);
    if (this.parent.has(child) && this.parent.get(child) !== parent)
      throw new ReplayError(`TF: frame '${child}' has two parents ('${this.parent.get(child)}' and '${parent}')`);
    this.parent.set(child, parent);
    const p = [t.translation.x, t.translation.y, t.translation.z];
    const q = [t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w];
    if (isStatic) {
      this.static.set(child, quaternionMatrix(p, q));
    } else {
      if (!this.dynamic.has(child)) this.dynamic.set(child, new PoseTrack());
      this.dynamic.get(child).add(stampNs(t.header.stamp), p, q);
    }
  }

  finish() {
    for (const track of this.dynamic.values()) track.finish();
  }

  lookup(root, frame, ns, toleranceNs) {
    const chain = [];
    let f = frame;
    while (f !== root) {
      if (!this.parent.has(f)) throw new ReplayError(`TF: no chain from '${root}' to '${frame}' (stops at '${f}')`);
      if (chain.length > 64) throw new ReplayError(`TF: a loop above '${frame}'`);
      if (this.static.has(f)) {
        chain.push(this.static.get(f));
      } else {
        const m = this.dynamic.get(f).at(ns, toleranceNs);
        if (m === null)
          throw new ReplayError(`TF: no transform '${this.parent.get(f)}' -> '${f}' within the tolerance of stamp ${(Number(ns) * 1e-9).toFixed(9)}`);
        chain.push(m);
      }
      f = this.parent.get(f);
    }
    let pose = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]];
    for (const m of chain.reverse()) pose = compose(pose, m);
    return pose;
  }
}

// ---- the .mcap ----------------------------------------------------------------------------------

async function decompressHandlers() {
  const { loadDecompressHandlers } = await import("@mcap/support");
  return loadDecompressHandlers();
}

class FileReadable {
  constructor(fd, size) {
    this.fd = fd;
    this.bytes = size;
  }

  async size() {
    return BigInt(this.bytes);
  }

  async read(offset, size) {
    const n = Number(size);
    const buf = Buffer.alloc(n);
    const { bytesRead } = await this.fd.read(buf, 0, n, Number(offset));
    if (bytesRead !== n) throw new Error(`short read at ${offset}`);
    return new Uint8Array(buf.buffer, buf.byteOffset, n);
  }
}

class McapBag {
  static async open(file, args) {
    const bag = new McapBag();
    if (!fs.existsSync(file) || !fs.statSync(file).isFile()) throw new ReplayError(`${file}: no such file`);
    bag.path = file;
    bag.fd = await fs.promises.open(file, "r");
    const size = (await bag.fd.stat()).size;
    try {
      const readable = new FileReadable(bag.fd, size);
      bag.reader = await McapIndexedReader.Initialize({ readable });
      // The decompressors (wasm builds, ~1 s of CPU to load) only for a file that needs them.
      if (bag.reader.chunkIndexes.some((c) => c.compression !== "")) {
        bag.decompressHandlers = await decompressHandlers();
        bag.reader = await McapIndexedReader.Initialize({ readable, decompressHandlers: bag.decompressHandlers });
      }
    } catch (e) {
      await bag.fd.close();
      throw new ReplayError(`${file}: not a readable indexed MCAP file (${e.message})`);
    }
    if (bag.reader.chunkIndexes.length === 0) {
      // An unchunked file has no message index: its messages are read once, in file order.
      bag.unchunked = [];
      const stream = new McapStreamReader();  // no chunks: nothing to decompress
      stream.append(new Uint8Array(fs.readFileSync(file)));
      const channelTopic = new Map();
      for (let rec; (rec = stream.nextRecord()) !== undefined;) {
        if (rec.type === "Channel") channelTopic.set(rec.id, rec.topic);
        if (rec.type === "Message") bag.unchunked.push({ topic: channelTopic.get(rec.channelId), logTime: rec.logTime, data: rec.data });
      }
    }
    const topics = new Map();  // topic → schema name
    for (const ch of bag.reader.channelsById.values()) {
      const schema = bag.reader.schemasById.get(ch.schemaId);
      if (ch.messageEncoding !== "cdr") continue;
      topics.set(ch.topic, schema ? schema.name : "");
    }
    const clouds = [...topics].filter(([, s]) => s === POINT_CLOUD2).map(([t]) => t).sort();
    if (args.cloudTopic === undefined) {
      if (clouds.length !== 1)
        throw new ReplayError(`${file}: ${clouds.length === 0 ? "no sensor_msgs/msg/PointCloud2 topic (CDR)" : `several PointCloud2 topics (${clouds.join(", ")})`}; name one with --cloud-topic`);
      args.cloudTopic = clouds[0];
    } else if (!clouds.includes(args.cloudTopic)) {
      throw new ReplayError(`${file}: no PointCloud2 topic '${args.cloudTopic}' (there are: ${clouds.join(", ") || "none"})`);
    }
    bag.topic = args.cloudTopic;
    bag.toleranceNs = BigInt(Math.round(args.poseTolerance * 1e9));
    // The cloud count from the summary's statistics; without them, from the clouds' log times.
    const stats = bag.unchunked ? undefined : bag.reader.statistics;
    if (stats) {
      bag.total = 0;
      for (const [id, n] of stats.channelMessageCounts)
        if (bag.reader.channelsById.get(id)?.topic === bag.topic) bag.total += Number(n);
    } else {
      await bag.readTimes();
      bag.total = bag.times.length;
    }
    bag.mapFrame = args.mapFrame;
    bag.poseFrame = args.poseFrame;
    try {
      if (args.odomTopic !== undefined) {
        if (topics.get(args.odomTopic) !== ODOMETRY)
          throw new ReplayError(`${file}: no nav_msgs/msg/Odometry topic '${args.odomTopic}'`);
        bag.odom = new PoseTrack();
        bag.odomFrames = new Set();
        for await (const m of bag.messages({ topics: [args.odomTopic] })) {
          const o = decodeOdometry(m.data);
          const { position: p, orientation: q } = o.pose;
          bag.odom.add(stampNs(o.header.stamp), [p.x, p.y, p.z], [q.x, q.y, q.z, q.w]);
          bag.odomFrames.add(stripSlash(o.child_frame_id));
        }
        bag.odom.finish();
      } else {
        bag.tf = new TfTree();
        for (const [topic, isStatic] of [["/tf", false], ["/tf_static", true]]) {
          if (topics.get(topic) !== TF_MESSAGE) continue;
          for await (const m of bag.messages({ topics: [topic] }))
            for (const t of decodeTfMessage(m.data).transforms) bag.tf.add(t, isStatic);
        }
        bag.tf.finish();
      }
    } catch (e) {
      if (e instanceof ReplayError) throw e;
      throw new ReplayError(`${file}: a pose message does not decode (${e.message})`);
    }
    return bag;
  }

  count() {
    return this.total;
  }

  // The clouds' log times (for reading a cloud by its index), in one pass over them.
  async readTimes() {
    if (this.times) return;
    this.times = [];
    for await (const m of this.messages({ topics: [this.topic] })) this.times.push(m.logTime);
    // Clouds sharing a log time are told apart by their rank among those.
    const seen = new Map();
    this.ranks = this.times.map((t) => {
      const r = seen.get(t) ?? 0;
      seen.set(t, r + 1);
      return r;
    });
  }

  // The messages of `topics` in log-time order (indexed files), or file order (unchunked).
  async *messages({ topics, startTime, endTime }) {
    if (!this.unchunked) {
      yield* this.reader.readMessages({ topics, startTime, endTime });
      return;
    }
    for (const m of this.unchunked) {
      if (!topics.includes(m.topic)) continue;
      if (startTime !== undefined && (m.logTime < startTime || m.logTime > endTime)) continue;
      yield m;
    }
  }

  decodeCloud(m, index) {
    const where = `${this.path}: ${this.topic} message ${index}`;
    let msg;
    try {
      msg = decodePointCloud2(m.data);
    } catch (e) {
      throw new ReplayError(`${where}: does not decode as PointCloud2 (${e.message})`);
    }
    const ns = stampNs(msg.header.stamp);
    return { points: cloudToXyzi(msg, where), stamp: Number(ns) * 1e-9, ns, frame: stripSlash(msg.header.frame_id) };
  }

  // Cloud `index`, read by its log time (any order of --frames).
  async cloud(index) {
    await this.readTimes();
    const t = this.times[index];
    const rank = this.ranks[index];
    let seen = 0;
    for await (const m of this.messages({ topics: [this.topic], startTime: t, endTime: t })) {
      if (seen++ === rank) return this.decodeCloud(m, index);
    }
    throw new ReplayError(`${this.path}: ${this.topic} message ${index} vanished while replaying`);
  }

  // Every cloud from the first, in one pass (each chunk read and decompressed once).
  async *inOrder() {
    let index = 0;
    for await (const m of this.messages({ topics: [this.topic] })) yield this.decodeCloud(m, index++);
    throw new ReplayError(`${this.path}: ${this.topic} has ${index} clouds, fewer than its statistics say`);
  }

  pose(index, ns, frame) {
    if (this.odom) {
      const m = this.odom.at(ns, this.toleranceNs);
      if (m === null)
        throw new ReplayError(`scan ${index}: no odometry within the tolerance of stamp ${(Number(ns) * 1e-9).toFixed(9)}`);
      return m;
    }
    try {
      return this.tf.lookup(this.mapFrame, this.poseFrame || frame, ns, this.toleranceNs);
    } catch (e) {
      throw new ReplayError(`scan ${index}: ${e.message}`);
    }
  }

  async close() {
    await this.fd.close();
  }
}

// ---- HTTP (kitti_replay.ServerClient's behaviour) ----------------------------------------------

// Shortest round-trip text of a double, as Python's repr (keeps -0.0).
const num = (v) => (Object.is(v, -0) ? "-0.0" : String(v));

function poseQuery(m) {
  return [...m.flat(), 0.0, 0.0, 0.0, 1.0].map(num).join(",");
}

class ServerClient {
  constructor(url, token, timeoutS) {
    let u;
    try {
      u = new URL(url);
    } catch {
      throw new ReplayError(`--url ${url}: expected http://HOST:PORT`);
    }
    if ((u.protocol !== "http:" && u.protocol !== "https:") || !u.hostname)
      throw new ReplayError(`--url ${url}: expected http://HOST:PORT`);
    this.url = url.replace(/\/+$/, "");
    this.u = u;
    this.prefix = u.pathname.replace(/\/+$/, "");
    this.token = token;
    this.timeoutMs = timeoutS * 1000;
    this.lib = u.protocol === "https:" ? https : http;
    this.agent = new this.lib.Agent({ keepAlive: true, maxSockets: 1 });
  }

  close() {
    this.agent.destroy();
  }

  request(method, p, body, headers) {
    const h = { ...headers };
    if (this.token) h.Authorization = `Bearer ${this.token}`;
    if (body) h["Content-Length"] = body.length;
    const attempt = (retry) =>
      new Promise((resolve, reject) => {
        const req = this.lib.request(
          { hostname: this.u.hostname.replace(/^\[|\]$/g, ""), port: this.u.port || (this.lib === https ? 443 : 80),
            path: this.prefix + p, method, headers: h, agent: this.agent, timeout: this.timeoutMs },
          (res) => {
            const parts = [];
            res.on("data", (c) => parts.push(c));
            res.on("end", () => resolve({ status: res.statusCode, headers: res.headers, reason: res.statusMessage, data: Buffer.concat(parts) }));
            res.on("error", reject);
          });
        req.on("timeout", () => req.destroy(Object.assign(new Error("timeout"), { code: "TIMEOUT" })));
        req.on("error", (e) => {
          if (e.code === "ECONNREFUSED")
            reject(new ReplayError(`cannot connect to ${this.url}: connection refused (is terragrid-server running?)`, 2));
          else if (e.code === "TIMEOUT")
            reject(new ReplayError(`${this.url}: no answer within ${Math.round(this.timeoutMs / 1000)} s`, 2));
          else if ((e.code === "ECONNRESET" || e.code === "EPIPE") && retry)
            resolve(attempt(false));
          else if (e.code === "ECONNRESET" || e.code === "EPIPE")
            reject(new ReplayError(`${this.url}: the server closed the connection (${e.code})`, 2));
          else reject(new ReplayError(`cannot connect to ${this.url}: ${e.message}`, 2));
        });
        if (body) req.write(body);
        req.end();
      });
    return attempt(true);
  }
}

function errorMessage(r) {
  try {
    const err = JSON.parse(r.data.toString("utf8")).error;
    if (err && typeof err === "object") return `${r.status} ${err.code ?? ""}: ${err.message ?? ""}`;
  } catch {}
  const text = r.data.subarray(0, 200).toString("utf8").trim();
  return `${r.status} ${r.reason}${text ? ": " + text : ""}`;
}

function headerFloat(r, name) {
  const v = r.headers[name.toLowerCase()];
  if (v === undefined) return null;
  const x = Number(v);
  return Number.isFinite(x) ? x : null;
}

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

async function postScan(client, scan, points, stamp, pose, wantLabels) {
  const query = `fields=xyzi&stamp=${num(stamp)}&pose=${poseQuery(pose)}`;
  const body = Buffer.from(points.buffer, points.byteOffset, points.byteLength);
  const headers = { "Content-Type": "application/octet-stream", Accept: wantLabels ? "application/octet-stream" : "application/json" };
  for (let attempt = 1; attempt <= MAX_BUSY_TRIES; ++attempt) {
    const r = await client.request("POST", `/api/v1/scans?${query}`, body, headers);
    if (r.status === 503) {
      if (attempt === MAX_BUSY_TRIES)
        throw new ReplayError(`scan ${scan}: server still busy after ${MAX_BUSY_TRIES} tries (${errorMessage(r)})`);
      const wait = headerFloat(r, "Retry-After");
      await sleep(1000 * Math.min(Math.max(wait ?? 1.0, 0.05), 30.0));
      continue;
    }
    if (r.status >= 400) throw new ReplayError(`scan ${scan}: ${errorMessage(r)}`);
    if (r.status !== 200) throw new ReplayError(`scan ${scan}: unexpected answer ${r.status} ${r.reason}`);
    return { labels: wantLabels ? r.data : null, segMs: headerFloat(r, "X-Segmentation-Ms"), totalMs: headerFloat(r, "X-Total-Ms") };
  }
  throw new Error("unreachable");
}

// ---- progress (kitti_replay.Progress) ------------------------------------------------------------

function duration(seconds) {
  seconds = Math.round(seconds);
  const pad = (n) => String(n).padStart(2, "0");
  if (seconds < 60) return `${seconds}s`;
  if (seconds < 3600) return `${Math.floor(seconds / 60)}m${pad(seconds % 60)}s`;
  return `${Math.floor(seconds / 3600)}h${pad(Math.floor((seconds % 3600) / 60))}m`;
}

class Progress {
  constructor(total, enabled) {
    this.total = total;
    this.enabled = enabled;
    this.tty = enabled && process.stderr.isTTY;
    this.start = performance.now() / 1000;
    this.lastPrint = 0;
    this.done = 0;
    this.segMs = [];
    this.totalMs = [];
    this.shown = false;
  }

  update(scan, segMs, totalMs) {
    this.done += 1;
    if (segMs !== null) this.segMs.push(segMs);
    if (totalMs !== null) this.totalMs.push(totalMs);
    if (!this.enabled) return;
    const now = performance.now() / 1000;
    const final = this.done === this.total;
    if (!final && now - this.lastPrint < (this.tty ? 0.1 : 1.0)) return;
    this.lastPrint = now;
    const rate = this.done / Math.max(now - this.start, 1e-9);
    const eta = rate > 0 ? (this.total - this.done) / rate : 0;
    const mean = (v) => (v.length ? (v.reduce((a, b) => a + b, 0) / v.length).toFixed(1) : "?");
    const line = `${this.done}/${this.total} scans (last ${String(scan).padStart(6, "0")})  ${rate.toFixed(1)} scans/s  server ms/scan: segmentation ${mean(this.segMs)}, total ${mean(this.totalMs)}  ETA ${duration(eta)}`;
    if (this.tty) process.stderr.write("\r\x1b[K" + line + (final ? "\n" : ""));
    else process.stderr.write(line + "\n");
    this.shown = true;
  }

  finish() {
    if (this.tty && this.shown && this.done !== this.total) process.stderr.write("\n");
  }
}

function percentile(values, q) {
  if (!values.length) return 0.0;
  const v = [...values].sort((a, b) => a - b);
  const pos = q * (v.length - 1.0);
  const lo = Math.floor(pos);
  const hi = Math.min(lo + 1, v.length - 1);
  return v[lo] + (pos - lo) * (v[hi] - v[lo]);
}

// ---- command line ------------------------------------------------------------------------------

const USAGE = `usage: mcap_replay.mjs --url URL --bag FILE [--cloud-topic T] (--tf | --odom-topic T)
                       [--map-frame F] [--pose-frame F] [--pose-tolerance S] [--frames LIST]
                       [--rate R] [--labels-out DIR] [--json] [--token T] [--timeout S] [--quiet]
Replay the PointCloud2 scans of a ROS 2 .mcap into terragrid-server.
  --url URL            server, e.g. http://127.0.0.1:8080
  --bag FILE           the ROS 2 .mcap (CDR messages)
  --cloud-topic T      sensor_msgs/msg/PointCloud2 topic (default: the file's only one)
  --tf                 poses from /tf and /tf_static: --map-frame to the cloud's frame
  --odom-topic T       poses from this nav_msgs/msg/Odometry topic
  --map-frame F        TF root frame (default map)
  --pose-frame F       TF frame whose pose is sent (default: the cloud's frame_id)
  --pose-tolerance S   a pose message must lie this close (s) to a cloud's stamp (default 0.1)
  --frames LIST        clouds to replay by index (0-based), e.g. 0-2 or 9-3,2-0 (default: all)
  --rate R             playback speed as a multiple of the header stamps (0: as fast as the
                       server answers; default 1)
  --labels-out DIR     write the server's labels, DIR/NNNNNN.label, one byte per point
  --json               print one JSON object on stdout
  --token T            bearer token (default: $TERRAGRID_TOKEN)
  --timeout S          seconds to wait for an answer (default 60)
  --quiet              no progress on stderr
`;

function usageError(message) {
  process.stderr.write(USAGE.split("\n").slice(0, 3).join("\n") + `\nmcap_replay.mjs: error: ${message}\n`);
  process.exit(2);
}

function parseArgs(argv) {
  const args = { mapFrame: "map", poseTolerance: 0.1, rate: 1.0, timeout: 60.0, tf: false, json: false, quiet: false,
                 token: process.env.TERRAGRID_TOKEN || undefined };
  const valued = { "--url": "url", "--bag": "bag", "--cloud-topic": "cloudTopic", "--odom-topic": "odomTopic",
                   "--map-frame": "mapFrame", "--pose-frame": "poseFrame", "--pose-tolerance": "poseTolerance",
                   "--frames": "frames", "--rate": "rate", "--labels-out": "labelsOut", "--token": "token",
                   "--timeout": "timeout" };
  const flags = { "--tf": "tf", "--json": "json", "--quiet": "quiet" };
  for (let i = 0; i < argv.length; ++i) {
    let a = argv[i];
    let value;
    const eq = a.indexOf("=");
    if (a.startsWith("--") && eq > 0) {
      value = a.slice(eq + 1);
      a = a.slice(0, eq);
    }
    if (a === "--help" || a === "-h") {
      process.stdout.write(USAGE);
      process.exit(0);
    } else if (valued[a]) {
      if (value === undefined) {
        if (i + 1 >= argv.length) usageError(`argument ${a}: expected one argument`);
        value = argv[++i];
      }
      args[valued[a]] = value;
    } else if (flags[a] && value === undefined) {
      args[flags[a]] = true;
    } else {
      usageError(`unrecognized arguments: ${argv[i]}`);
    }
  }
  if (!args.url || !args.bag) usageError(`the following arguments are required: ${[!args.url && "--url", !args.bag && "--bag"].filter(Boolean).join(", ")}`);
  if (args.tf === (args.odomTopic !== undefined)) usageError("one of the arguments --tf --odom-topic is required (and only one)");
  for (const [k, flag, min, open] of [["rate", "--rate", 0, false], ["timeout", "--timeout", 0, true], ["poseTolerance", "--pose-tolerance", 0, false]]) {
    const v = Number(args[k]);
    if (!Number.isFinite(v) || v < min || (open && v <= min)) usageError(`${flag} must be a finite number ${open ? ">" : ">="} ${min}`);
    args[k] = v;
  }
  return args;
}

async function replay(args) {
  if (args.labelsOut !== undefined && !(fs.existsSync(args.labelsOut) && fs.statSync(args.labelsOut).isDirectory()))
    throw new ReplayError(`--labels-out ${args.labelsOut}: not a folder`);
  const bag = await McapBag.open(args.bag, args);
  let frames, processed = [], segMs = [], interrupted = false;
  try {
    try {
      frames = args.frames !== undefined ? parseFrameList(args.frames) : [...Array(bag.count()).keys()];
    } catch (e) {
      throw new ReplayError(`--frames: ${e.message}`);
    }
    if (!frames.length) throw new ReplayError(`${args.bag}: no clouds on ${bag.topic}`);
    for (const f of frames)
      if (f >= bag.count()) throw new ReplayError(`--frames: cloud ${f}, but ${bag.topic} has ${bag.count()} clouds`);
    // --frames 0, 1, 2, … (the default): one pass over the clouds; any other order: by time.
    const sequential = frames.every((f, k) => f === k) ? bag.inOrder() : null;
    const client = new ServerClient(args.url, args.token, args.timeout);
    const progress = new Progress(frames.length, !args.quiet);
    const onInterrupt = () => { interrupted = true; };
    process.on("SIGINT", onInterrupt);
    let lastSend = 0, lastStamp = 0;
    try {
      for (let k = 0; k < frames.length && !interrupted; ++k) {
        const scan = frames[k];
        const c = sequential ? (await sequential.next()).value : await bag.cloud(scan);
        if (k === 0 && bag.odom && bag.odomFrames.size && !bag.odomFrames.has(c.frame) && !args.quiet)
          process.stderr.write(`${PROG}: note: the odometry is of '${[...bag.odomFrames].sort().join("', '")}', the clouds of '${c.frame}': the server needs pose.frame=base and the sensor->base extrinsic\n`);
        const pose = bag.pose(scan, c.ns, c.frame);
        if (args.rate > 0 && k > 0) {
          const gap = Math.abs(c.stamp - lastStamp) / args.rate;
          const delay = lastSend + gap - performance.now() / 1000;
          if (delay > 0) await sleep(delay * 1000);
        }
        lastSend = performance.now() / 1000;
        lastStamp = c.stamp;
        const r = await postScan(client, scan, c.points, c.stamp, pose, args.labelsOut !== undefined);
        if (r.labels !== null) {
          if (r.labels.length * 4 !== c.points.length)
            throw new ReplayError(`scan ${scan}: the server sent ${r.labels.length} labels for ${c.points.length / 4} points`);
          try {
            fs.writeFileSync(path.join(args.labelsOut, `${String(scan).padStart(6, "0")}.label`), r.labels);
          } catch (e) {
            throw new ReplayError(`--labels-out ${args.labelsOut}: cannot write (${e.message})`);
          }
        }
        processed.push(scan);
        if (r.segMs !== null) segMs.push(r.segMs);
        progress.update(scan, r.segMs, r.totalMs);
      }
    } finally {
      process.off("SIGINT", onInterrupt);
      progress.finish();
      client.close();
    }
  } finally {
    await bag.close();
  }
  if (interrupted) process.stderr.write(`${PROG}: interrupted after ${processed.length} of ${frames.length} scans\n`);
  const t = { median: percentile(segMs, 0.5), p90: percentile(segMs, 0.9), max: segMs.length ? Math.max(...segMs) : 0.0 };
  if (args.json) {
    process.stdout.write(JSON.stringify({ bag: args.bag, topic: bag.topic, frames: processed, timing_ms: t }) + "\n");
  } else {
    process.stdout.write(`replayed ${processed.length} scans; segmentation per scan (server) median ${t.median.toFixed(2)} ms, p90 ${t.p90.toFixed(2)} ms, max ${t.max.toFixed(2)} ms\n`);
  }
  return interrupted ? 130 : 0;
}

async function main() {
  const args = parseArgs(process.argv.slice(2));
  try {
    return await replay(args);
  } catch (e) {
    if (e instanceof ReplayError) {
      process.stderr.write(`${PROG}: ${e.message}\n`);
      return e.code;
    }
    throw e;
  }
}

if (import.meta.url === `file://${process.argv[1]}` || process.argv[1]?.endsWith("mcap_replay.mjs")) {
  main().then((code) => process.exit(code), (e) => {
    process.stderr.write(`${PROG}: ${e.stack || e}\n`);
    process.exit(1);
  });
}
