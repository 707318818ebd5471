#include "vehicle.hpp"
// httplib after Eigen.
#include "vehicle_query.hpp"

namespace terragrid::server {

std::string vehicleIdProblem(const std::string& id) {
  if (id.empty()) return "the vehicle ID is empty";
  if (id.size() > kMaxVehicleIdLength)
    return "the vehicle ID has " + std::to_string(id.size()) + " characters, more than " +
           std::to_string(kMaxVehicleIdLength);
  const char first = id.front();
  if (!((first >= 'a' && first <= 'z') || (first >= 'A' && first <= 'Z') ||
        (first >= '0' && first <= '9')))
    return "the vehicle ID must begin with a letter or a digit (not '.', '_' or '-': no '..', "
           "no option-like or hidden names)";
  for (const char c : id) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
                    c == '.' || c == '_' || c == '-';
    if (!ok) return "the vehicle ID may hold only A-Z, a-z, 0-9, '.', '_' and '-'";
  }
  return {};
}

std::optional<std::string> vehicleQuery(const Query& q) {
  const auto id = q.text("vehicle");
  if (!id) return std::nullopt;
  // Two IDs: whose scan it is would be a guess.
  if (q.count("vehicle") > 1)
    throw HttpError(400, "bad_vehicle", "vehicle is given more than once");
  if (const std::string problem = vehicleIdProblem(*id); !problem.empty())
    throw HttpError(400, "bad_vehicle", problem + " (got '" + validUtf8(id->substr(0, 80)) + "')");
  if (*id == kDefaultVehicleId) return std::nullopt;
  return id;
}

}  // namespace terragrid::server
