// Writes a small ROS 2 .mcap (CDR, ros2msg schemas) for tests/e2e/test_mcap_replay.py with
// @mcap/core's writer: node tests/e2e/write_mcap.mjs SPEC.json. SPEC: {"out": file, "chunked":
// bool, "compression": "zstd" or absent, "messages": [...]} with messages in log order, each {"topic", "kind": "cloud" | "odom" |
// "tf" | "tf_static", "log_ns", ...}:
//   cloud: stamp_ns, frame_id, points (a file of float32 x y z intensity), layout ("padded":
//          FLOAT32 x y z at 0 4 8, intensity at 16, a uint16 ring at 20, point_step 32, one row;
//          "rows": FLOAT64 x y z, FLOAT32 intensity first, two rows with row padding),
//          big_endian, nan_points (NaN points appended)
//   odom:  stamp_ns, frame_id, child_frame_id, position [3], orientation [x y z w]
//   tf, tf_static: transforms [{stamp_ns, frame_id, child_frame_id, translation, rotation}]
import fs from "node:fs";

import {
  ODOMETRY,
  POINT_CLOUD2,
  SCHEMAS,
  TF_MESSAGE,
  encodeOdometry,
  encodePointCloud2,
  encodeTfMessage,
} from "../../scripts/ros2_messages.mjs";

const { McapWriter } = await import(
  new URL("../../scripts/node_modules/@mcap/core/dist/esm/index.js", import.meta.url));

const spec = JSON.parse(fs.readFileSync(process.argv[2], "utf8"));

const stamp = (ns) => ({ sec: Math.floor(ns / 1e9), nanosec: ns % 1e9 });
const vec = ([x, y, z]) => ({ x, y, z });
const quat = ([x, y, z, w]) => ({ x, y, z, w });

function cloudData(m) {
  const raw = fs.readFileSync(m.points);
  const src = new Float32Array(raw.buffer, raw.byteOffset, raw.byteLength / 4);
  const n = src.length / 4 + (m.nan_points || 0);
  const at = (i, c) => (i < src.length / 4 ? src[4 * i + c] : NaN);
  const little = !m.big_endian;
  if (m.layout === "padded") {
    const data = new Uint8Array(32 * n);
    const view = new DataView(data.buffer);
    for (let i = 0; i < n; ++i) {
      for (let c = 0; c < 3; ++c) view.setFloat32(32 * i + 4 * c, at(i, c), little);
      view.setFloat32(32 * i + 16, at(i, 3), little);
      view.setUint16(32 * i + 20, i % 64, little);
    }
    return {
      height: 1, width: n, point_step: 32, row_step: 32 * n, data,
      fields: [
        { name: "x", offset: 0, datatype: 7, count: 1 }, { name: "y", offset: 4, datatype: 7, count: 1 },
        { name: "z", offset: 8, datatype: 7, count: 1 }, { name: "intensity", offset: 16, datatype: 7, count: 1 },
        { name: "ring", offset: 20, datatype: 4, count: 1 },
      ],
    };
  }
  if (n % 2 !== 0) throw new Error("the two-row layout needs an even point count");
  const width = n / 2;
  const rowStep = 32 * width + 8;
  const data = new Uint8Array(rowStep * 2);
  const view = new DataView(data.buffer);
  for (let i = 0; i < n; ++i) {
    const base = Math.floor(i / width) * rowStep + 32 * (i % width);
    view.setFloat32(base, at(i, 3), little);
    for (let c = 0; c < 3; ++c) view.setFloat64(base + 8 + 8 * c, at(i, c), little);
  }
  return {
    height: 2, width, point_step: 32, row_step: rowStep, data,
    fields: [
      { name: "intensity", offset: 0, datatype: 7, count: 1 }, { name: "x", offset: 8, datatype: 8, count: 1 },
      { name: "y", offset: 16, datatype: 8, count: 1 }, { name: "z", offset: 24, datatype: 8, count: 1 },
    ],
  };
}

const out = fs.openSync(spec.out, "w");
let position = 0n;
const writable = {
  position: () => position,
  write: async (buffer) => {
    fs.writeSync(out, buffer);
    position += BigInt(buffer.byteLength);
  },
};
// "compression": "zstd" compresses every chunk (rosbag2's mcap storage can), with the zstd
// build @mcap/support brings along.
let compressChunk;
if (spec.compression === "zstd") {
  const zstd = (await import(
    new URL("../../scripts/node_modules/@foxglove/wasm-zstd/dist/index.js", import.meta.url))).default;
  await zstd.isLoaded;
  compressChunk = (data) => ({ compression: "zstd", compressedData: zstd.compress(data, 3) });
}
const writer = new McapWriter({
  writable, useChunks: spec.chunked !== false, chunkSize: 256 * 1024, compressChunk });
await writer.start({ profile: "ros2", library: "terragrid tests" });
const schemaIds = {};
for (const name of [POINT_CLOUD2, ODOMETRY, TF_MESSAGE]) {
  schemaIds[name] = await writer.registerSchema({
    name, encoding: "ros2msg", data: new TextEncoder().encode(SCHEMAS[name]) });
}
const typeOf = { cloud: POINT_CLOUD2, odom: ODOMETRY, tf: TF_MESSAGE, tf_static: TF_MESSAGE };
const channels = {};
let sequence = 0;
for (const m of spec.messages) {
  const type = typeOf[m.kind];
  if (!(m.topic in channels)) {
    channels[m.topic] = await writer.registerChannel({
      topic: m.topic, schemaId: schemaIds[type], messageEncoding: "cdr", metadata: new Map() });
  }
  let data;
  if (m.kind === "cloud") {
    data = encodePointCloud2({
      header: { stamp: stamp(m.stamp_ns), frame_id: m.frame_id }, is_bigendian: !!m.big_endian,
      is_dense: false, ...cloudData(m) });
  } else if (m.kind === "odom") {
    data = encodeOdometry({
      header: { stamp: stamp(m.stamp_ns), frame_id: m.frame_id }, child_frame_id: m.child_frame_id,
      pose: { position: vec(m.position), orientation: quat(m.orientation) } });
  } else {
    data = encodeTfMessage({
      transforms: m.transforms.map((t) => ({
        header: { stamp: stamp(t.stamp_ns), frame_id: t.frame_id }, child_frame_id: t.child_frame_id,
        translation: vec(t.translation), rotation: quat(t.rotation) })) });
  }
  await writer.addMessage({
    channelId: channels[m.topic], sequence: sequence++, logTime: BigInt(m.log_ns),
    publishTime: BigInt(m.log_ns), data });
}
await writer.end();
fs.closeSync(out);
