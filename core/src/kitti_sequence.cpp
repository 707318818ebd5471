#include "terragrid/kitti_sequence.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

namespace terragrid {

namespace fs = std::filesystem;

namespace {

std::string scanName(int scan) {
  char name[16];
  std::snprintf(name, sizeof name, "%06d", scan);
  return name;
}

std::vector<char> readWhole(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw KittiError(path + ": cannot open");
  in.seekg(0, std::ios::end);
  const auto size = static_cast<std::size_t>(in.tellg());
  in.seekg(0);
  std::vector<char> bytes(size);
  if (size && !in.read(bytes.data(), static_cast<std::streamsize>(size))) {
    throw KittiError(path + ": read failed");
  }
  return bytes;
}

// Parses exactly `count` finite numbers from `text`; false otherwise.
bool parseNumbers(const std::string& text, std::size_t count, std::vector<double>& out) {
  out.clear();
  std::istringstream in(text);
  std::string token;
  while (in >> token) {
    char* end = nullptr;
    const double v = std::strtod(token.c_str(), &end);
    if (end == token.c_str() || *end != '\0' || !std::isfinite(v)) return false;
    out.push_back(v);
  }
  return out.size() == count;
}

// The lines of a text file, each of `count` finite numbers (blank lines skipped); a malformed
// line is a KittiError naming the file and the line.
std::vector<std::vector<double>> readNumberLines(const std::string& path, std::size_t count,
                                                 const char* what) {
  std::ifstream in(path);
  if (!in) throw KittiError(path + ": cannot open");
  std::vector<std::vector<double>> rows;
  std::string line;
  std::vector<double> v;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    if (!parseNumbers(line, count, v)) {
      throw KittiError(path + ": line " + std::to_string(number) + " is not " + what);
    }
    rows.push_back(v);
  }
  return rows;
}

Pose fromRows34(const std::vector<double>& v) {
  Pose p = Pose::Identity();
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 4; ++c) p.matrix()(r, c) = v[static_cast<std::size_t>(r * 4 + c)];
  }
  return p;
}

}  // namespace

Pose readKittiCalibration(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw KittiError(path + ": cannot open");
  std::string line;
  std::vector<double> v;
  while (std::getline(in, line)) {
    if (line.rfind("Tr:", 0) == 0) {
      if (!parseNumbers(line.substr(3), 12, v)) {
        throw KittiError(path + ": the Tr: line must hold 12 finite numbers");
      }
      return fromRows34(v);
    }
  }
  throw KittiError(path + ": no Tr: line (velodyne to camera-0 calibration)");
}

std::vector<Pose> readKittiPoses(const std::string& path) {
  std::vector<Pose> poses;
  for (const auto& v : readNumberLines(path, 12, "a pose of 12 finite numbers")) {
    poses.push_back(fromRows34(v));
  }
  return poses;
}

KittiSequence::KittiSequence(const std::string& directory) : directory_(directory) {
  const fs::path dir(directory);
  if (!fs::is_directory(dir / "velodyne")) {
    throw KittiError(directory + ": not a SemanticKITTI sequence (no velodyne/ folder)");
  }
  for (const auto& entry : fs::directory_iterator(dir / "velodyne")) {
    const auto name = entry.path().filename().string();
    if (entry.path().extension() != ".bin" || name.size() != 10) continue;
    const std::string stem = name.substr(0, 6);
    if (!std::all_of(stem.begin(), stem.end(), ::isdigit)) continue;
    scans_.push_back(std::stoi(stem));
  }
  std::sort(scans_.begin(), scans_.end());
  const int last = scans_.empty() ? -1 : scans_.back();
  has_labels_.assign(static_cast<std::size_t>(last + 1), false);
  for (int s : scans_) has_labels_[static_cast<std::size_t>(s)] = fs::exists(labelPath(s));

  const fs::path poses = dir / "poses.txt";
  if (fs::exists(poses)) {
    const fs::path calib = dir / "calib.txt";
    if (!fs::exists(calib)) {
      throw KittiError(calib.string() + ": missing (poses.txt needs the sequence's own Tr)");
    }
    const Pose tr = readKittiCalibration(calib.string());
    const Pose tr_inv = tr.inverse();
    for (const Pose& cam : readKittiPoses(poses.string())) {
      poses_.push_back(tr_inv * cam * tr);  // T_world_velo = inv(Tr) · P · Tr
    }
    if (last >= 0 && poses_.size() < static_cast<std::size_t>(last + 1)) {
      throw KittiError(poses.string() + ": " + std::to_string(poses_.size()) +
                       " poses, but scans go up to " + std::to_string(last));
    }
  }
  const fs::path times = dir / "times.txt";
  if (fs::exists(times)) {
    for (const auto& v : readNumberLines(times.string(), 1, "one finite number")) {
      times_.push_back(v[0]);
    }
  }
}

bool KittiSequence::hasScan(int scan) const {
  return std::binary_search(scans_.begin(), scans_.end(), scan);
}

bool KittiSequence::hasLabels(int scan) const {
  return scan >= 0 && static_cast<std::size_t>(scan) < has_labels_.size() &&
         has_labels_[static_cast<std::size_t>(scan)];
}

std::string KittiSequence::scanPath(int scan) const {
  return (fs::path(directory_) / "velodyne" / (scanName(scan) + ".bin")).string();
}

std::string KittiSequence::labelPath(int scan) const {
  return (fs::path(directory_) / "labels" / (scanName(scan) + ".label")).string();
}

PointCloud KittiSequence::readScan(int scan) const {
  if (!hasScan(scan)) throw KittiError(scanPath(scan) + ": no such scan in the sequence");
  const std::string path = scanPath(scan);
  const auto bytes = readWhole(path);
  if (bytes.size() % 16 != 0) {
    throw KittiError(path + ": size " + std::to_string(bytes.size()) +
                     " bytes is not a multiple of 16 (float32 x, y, z, remission per point)");
  }
  PointCloud cloud;
  cloud.points.resize(bytes.size() / 16);
  if (!bytes.empty()) std::memcpy(cloud.points.data(), bytes.data(), bytes.size());
  return cloud;
}

std::vector<std::uint16_t> KittiSequence::readLabels(int scan, std::size_t expected_points) const {
  const std::string path = labelPath(scan);
  const auto bytes = readWhole(path);
  if (bytes.size() % 4 != 0 || bytes.size() / 4 != expected_points) {
    throw KittiError(path + ": " + std::to_string(bytes.size()) + " bytes hold " +
                     std::to_string(bytes.size() / 4) + " labels, but the scan has " +
                     std::to_string(expected_points) + " points");
  }
  std::vector<std::uint16_t> classes(expected_points);
  for (std::size_t i = 0; i < expected_points; ++i) {
    std::uint32_t v;
    std::memcpy(&v, bytes.data() + 4 * i, 4);
    classes[i] = static_cast<std::uint16_t>(v & 0xFFFFu);
  }
  return classes;
}

Pose KittiSequence::pose(int scan) const {
  if (poses_.empty()) return Pose::Identity();
  if (scan < 0 || static_cast<std::size_t>(scan) >= poses_.size()) {
    throw KittiError(directory_ + "/poses.txt: no pose for scan " + std::to_string(scan));
  }
  return poses_[static_cast<std::size_t>(scan)];
}

double KittiSequence::time(int scan) const {
  if (scan >= 0 && static_cast<std::size_t>(scan) < times_.size()) {
    return times_[static_cast<std::size_t>(scan)];
  }
  return 0.1 * scan;
}

}  // namespace terragrid
