#include "pose_json.hpp"

#include <cmath>
#include <string>
#include <vector>

namespace terragrid::server {
namespace {

using nlohmann::json;

std::vector<double> numbers(const json& j, const char* key) {
  const json& v = j.at(key);
  if (!v.is_array())
    throw std::invalid_argument(std::string("'") + key + "' must be an array of numbers");
  std::vector<double> out;
  for (const json& x : v) {
    if (!x.is_number())
      throw std::invalid_argument(std::string("'") + key + "' must hold numbers only");
    out.push_back(x.get<double>());
  }
  return out;
}

}  // namespace

PostedPose parsePoseJson(const json& j, double max_translation_m) {
  if (!j.is_object()) throw std::invalid_argument("the body must be a JSON object");
  for (const auto& item : j.items()) {
    const std::string& k = item.key();
    if (k != "stamp" && k != "matrix" && k != "position" && k != "orientation")
      throw std::invalid_argument(
          "unknown key '" + k + "' (a pose is stamp + matrix, or stamp + position + orientation)");
  }
  PostedPose out;
  if (!j.contains("stamp") || !j["stamp"].is_number() || !std::isfinite(j["stamp"].get<double>()))
    throw std::invalid_argument("'stamp' (seconds) must be a finite number");
  out.stamp = j["stamp"].get<double>();
  const bool matrix = j.contains("matrix");
  const bool pq = j.contains("position") || j.contains("orientation");
  if (matrix && pq)
    throw std::invalid_argument("give either 'matrix' or 'position' + 'orientation', not both");
  if (matrix) {
    out.pose = poseFromRowMajor(numbers(j, "matrix"));
  } else if (j.contains("position") && j.contains("orientation")) {
    const auto p = numbers(j, "position");
    const auto o = numbers(j, "orientation");
    if (p.size() != 3 || o.size() != 4)
      throw std::invalid_argument("position needs 3 numbers and orientation 4 (x,y,z,w)");
    out.pose = poseFromPositionQuaternion({p[0], p[1], p[2]}, {o[0], o[1], o[2], o[3]});
  } else {
    throw std::invalid_argument("give 'matrix' (16 numbers) or 'position' + 'orientation'");
  }
  checkPoseTranslation(out.pose, max_translation_m);
  return out;
}

}  // namespace terragrid::server
