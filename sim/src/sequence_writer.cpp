#include "terragrid/sim/sequence_writer.hpp"

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <stdexcept>

namespace terragrid::sim {

namespace {

std::string numbered(int i, const char* ext) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%06d.%s", i, ext);
  return buf;
}

void writeRow(std::ofstream& out, const Eigen::Matrix4d& m) {
  char buf[64];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) {
      std::snprintf(buf, sizeof buf, "%.12e", m(r, c));
      out << buf << ((r == 2 && c == 3) ? '\n' : ' ');
    }
}

}  // namespace

Pose kittiSeq00Tr() {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m << 4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02,  //
      -7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02,   //
      9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01,    //
      0, 0, 0, 1;
  Pose p;
  p.matrix() = m;
  return p;
}

SequenceWriter::SequenceWriter(const std::string& directory, const Pose& tr)
    : directory_(directory), tr_(tr) {
  namespace fs = std::filesystem;
  std::error_code ec;
  fs::create_directories(fs::path(directory) / "velodyne", ec);
  if (!ec) fs::create_directories(fs::path(directory) / "labels", ec);
  if (ec)
    throw std::runtime_error(directory + ": cannot create the sequence folder: " + ec.message());
}

SequenceWriter::~SequenceWriter() {
  try {
    finish();
  } catch (...) {
  }
}

void SequenceWriter::writeScan(const SimulatedScan& scan, const Pose& sensor_pose, double time) {
  const int i = scansWritten();
  const std::string bin = directory_ + "/velodyne/" + numbered(i, "bin");
  {
    std::ofstream out(bin, std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(scan.cloud.points.data()),
              static_cast<std::streamsize>(scan.cloud.points.size() * sizeof(LidarPoint)));
    if (!out) throw std::runtime_error(bin + ": write failed");
  }
  const std::string lab = directory_ + "/labels/" + numbered(i, "label");
  {
    std::vector<std::uint32_t> ids(scan.labels.begin(), scan.labels.end());
    std::ofstream out(lab, std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(ids.data()),
              static_cast<std::streamsize>(ids.size() * 4));
    if (!out) throw std::runtime_error(lab + ": write failed");
  }
  poses_.push_back(sensor_pose);
  times_.push_back(time);
  finished_ = false;
}

void SequenceWriter::finish() {
  if (finished_) return;
  finished_ = true;
  static_assert(sizeof(LidarPoint) == 16, "KITTI .bin points are 4 float32");
  {
    std::ofstream out(directory_ + "/poses.txt", std::ios::trunc);
    const Eigen::Matrix4d tr = tr_.matrix(), tr_inv = tr_.matrix().inverse();
    for (const Pose& p : poses_) writeRow(out, tr * p.matrix() * tr_inv);
    if (!out) throw std::runtime_error(directory_ + "/poses.txt: write failed");
  }
  {
    std::ofstream out(directory_ + "/times.txt", std::ios::trunc);
    char buf[32];
    for (double t : times_) {
      std::snprintf(buf, sizeof buf, "%.6e\n", t);
      out << buf;
    }
  }
  {
    std::ofstream out(directory_ + "/calib.txt", std::ios::trunc);
    // KITTI sequence 00's projection matrices (unused by terragrid, present for other readers).
    out << "P0: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 0.000000000000e+00 "
           "0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 "
           "0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00\n";
    out << "P1: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 -3.861448000000e+02 "
           "0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 0.000000000000e+00 "
           "0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00\n";
    out << "P2: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 4.538225000000e+01 "
           "0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 -1.130887000000e-01 "
           "0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 3.779761000000e-03\n";
    out << "P3: 7.188560000000e+02 0.000000000000e+00 6.071928000000e+02 -3.372877000000e+02 "
           "0.000000000000e+00 7.188560000000e+02 1.852157000000e+02 2.369057000000e+00 "
           "0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 4.915215000000e-03\n";
    out << "Tr: ";
    writeRow(out, tr_.matrix());
  }
}

TerrainRaster rasterizeTerrain(const Scene& scene, const Eigen::Vector2d& min,
                               const Eigen::Vector2d& max, double resolution) {
  if (!(resolution > 0.0)) throw std::invalid_argument("rasterizeTerrain: resolution must be > 0");
  TerrainRaster r;
  r.origin_x = min.x();
  r.origin_y = min.y();
  r.resolution = resolution;
  r.cols = static_cast<int>(std::ceil((max.x() - min.x()) / resolution)) + 1;
  r.rows = static_cast<int>(std::ceil((max.y() - min.y()) / resolution)) + 1;
  r.height.resize(static_cast<std::size_t>(r.cols) * r.rows);
  for (int j = 0; j < r.rows; ++j)
    for (int i = 0; i < r.cols; ++i)
      r.at(j, i) = static_cast<float>(
          scene.terrain.height(min.x() + i * resolution, min.y() + j * resolution));
  return r;
}

}  // namespace terragrid::sim
