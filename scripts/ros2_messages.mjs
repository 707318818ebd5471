// The three ROS 2 messages the .mcap replay reads, in CDR (the ros2msg encoding of rosbag2's
// MCAP files): sensor_msgs/msg/PointCloud2, nav_msgs/msg/Odometry and tf2_msgs/msg/TFMessage.
// Decoded by their fixed layouts with @foxglove/cdr's reader (which keeps CDR's alignment and
// byte order); encoded the same way for the tests, which write small bags themselves.
import cdr from "@foxglove/cdr";

const { CdrReader, CdrWriter } = cdr;

export const POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2";
export const ODOMETRY = "nav_msgs/msg/Odometry";
export const TF_MESSAGE = "tf2_msgs/msg/TFMessage";

// ---- decoding ---------------------------------------------------------------------------------

function header(r) {
  const sec = r.int32();
  const nanosec = r.uint32();
  return { stamp: { sec, nanosec }, frame_id: r.string() };
}

function vector3(r) {
  return { x: r.float64(), y: r.float64(), z: r.float64() };
}

function quaternion(r) {
  return { x: r.float64(), y: r.float64(), z: r.float64(), w: r.float64() };
}

export function decodePointCloud2(data) {
  const r = new CdrReader(data);
  const msg = { header: header(r), height: r.uint32(), width: r.uint32(), fields: [] };
  const count = r.sequenceLength();
  if (count > 4096) throw new Error(`PointCloud2 with ${count} fields`);
  for (let i = 0; i < count; ++i) {
    const name = r.string();
    const offset = r.uint32();
    const datatype = r.uint8();
    msg.fields.push({ name, offset, datatype, count: r.uint32() });
  }
  msg.is_bigendian = r.uint8() !== 0;
  msg.point_step = r.uint32();
  msg.row_step = r.uint32();
  const bytes = r.sequenceLength();
  if (bytes > r.byteLength - r.offset) throw new Error("PointCloud2 data runs past the message");
  msg.data = r.uint8Array(bytes);
  msg.is_dense = r.uint8() !== 0;
  return msg;
}

export function decodeOdometry(data) {
  const r = new CdrReader(data);
  const h = header(r);
  const child_frame_id = r.string();
  const position = vector3(r);
  const orientation = quaternion(r);
  return { header: h, child_frame_id, pose: { position, orientation } };  // covariance, twist unread
}

export function decodeTfMessage(data) {
  const r = new CdrReader(data);
  const count = r.sequenceLength();
  if (count > 1 << 20) throw new Error(`TFMessage with ${count} transforms`);
  const transforms = [];
  for (let i = 0; i < count; ++i) {
    const h = header(r);
    const child_frame_id = r.string();
    transforms.push({ header: h, child_frame_id, translation: vector3(r), rotation: quaternion(r) });
  }
  return { transforms };
}

// ---- encoding (tests) ---------------------------------------------------------------------------

function writeHeader(w, h) {
  w.int32(h.stamp.sec);
  w.uint32(h.stamp.nanosec);
  w.string(h.frame_id);
}

function writeVector3(w, v) {
  w.float64(v.x);
  w.float64(v.y);
  w.float64(v.z);
}

function writeQuaternion(w, q) {
  w.float64(q.x);
  w.float64(q.y);
  w.float64(q.z);
  w.float64(q.w);
}

export function encodePointCloud2(msg) {
  const w = new CdrWriter({ size: msg.data.length + 1024 });
  writeHeader(w, msg.header);
  w.uint32(msg.height);
  w.uint32(msg.width);
  w.sequenceLength(msg.fields.length);
  for (const f of msg.fields) {
    w.string(f.name);
    w.uint32(f.offset);
    w.uint8(f.datatype);
    w.uint32(f.count);
  }
  w.uint8(msg.is_bigendian ? 1 : 0);
  w.uint32(msg.point_step);
  w.uint32(msg.row_step);
  w.uint8Array(msg.data, true);
  w.uint8(msg.is_dense ? 1 : 0);
  return w.data;
}

export function encodeOdometry(msg) {
  const w = new CdrWriter();
  writeHeader(w, msg.header);
  w.string(msg.child_frame_id);
  writeVector3(w, msg.pose.position);
  writeQuaternion(w, msg.pose.orientation);
  for (let i = 0; i < 36; ++i) w.float64(0);  // pose covariance
  for (let i = 0; i < 6 + 36; ++i) w.float64(0);  // twist (linear, angular) and its covariance
  return w.data;
}

export function encodeTfMessage(msg) {
  const w = new CdrWriter();
  w.sequenceLength(msg.transforms.length);
  for (const t of msg.transforms) {
    writeHeader(w, t.header);
    w.string(t.child_frame_id);
    writeVector3(w, t.translation);
    writeQuaternion(w, t.rotation);
  }
  return w.data;
}

// The ros2msg schema texts rosbag2 stores (the message and its dependencies, "=" separated).
const HEADER_DEF = "builtin_interfaces/Time stamp\nstring frame_id";
const TIME_DEF = "int32 sec\nuint32 nanosec";
const sep = (name) => `\n${"=".repeat(80)}\nMSG: ${name}\n`;
export const SCHEMAS = {
  [POINT_CLOUD2]:
    "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool is_bigendian\n" +
    "uint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense" +
    sep("std_msgs/Header") + HEADER_DEF + sep("builtin_interfaces/Time") + TIME_DEF +
    sep("sensor_msgs/PointField") +
    "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\nuint8 UINT32=6\n" +
    "uint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 datatype\nuint32 count",
  [ODOMETRY]:
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n" +
    "geometry_msgs/TwistWithCovariance twist" +
    sep("std_msgs/Header") + HEADER_DEF + sep("builtin_interfaces/Time") + TIME_DEF +
    sep("geometry_msgs/PoseWithCovariance") + "Pose pose\nfloat64[36] covariance" +
    sep("geometry_msgs/Pose") + "Point position\nQuaternion orientation" +
    sep("geometry_msgs/Point") + "float64 x\nfloat64 y\nfloat64 z" +
    sep("geometry_msgs/Quaternion") + "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1" +
    sep("geometry_msgs/TwistWithCovariance") + "Twist twist\nfloat64[36] covariance" +
    sep("geometry_msgs/Twist") + "Vector3 linear\nVector3 angular" +
    sep("geometry_msgs/Vector3") + "float64 x\nfloat64 y\nfloat64 z",
  [TF_MESSAGE]:
    "geometry_msgs/TransformStamped[] transforms" +
    sep("geometry_msgs/TransformStamped") + "std_msgs/Header header\nstring child_frame_id\n" +
    "Transform transform" + sep("std_msgs/Header") + HEADER_DEF +
    sep("builtin_interfaces/Time") + TIME_DEF +
    sep("geometry_msgs/Transform") + "Vector3 translation\nQuaternion rotation" +
    sep("geometry_msgs/Vector3") + "float64 x\nfloat64 y\nfloat64 z" +
    sep("geometry_msgs/Quaternion") + "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
};
