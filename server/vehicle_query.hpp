#pragma once
// The `vehicle` query parameter (POST /scans, POST /poses, and the per-vehicle reads): which
// vehicle a request is about. Its own helper so that other query parameters of the same routes
// (origin=, pose=) stay apart from it.
#include <optional>
#include <string>

#include "http_util.hpp"

namespace terragrid::server {

// 1 to kMaxVehicleIdLength characters of A–Z a–z 0–9 . _ -, the first a letter or digit (safe in
// a URL, a file name — never "." or "..", never an option — a Prometheus label and JSON without
// escaping).
constexpr std::size_t kMaxVehicleIdLength = 64;

// Why `id` is not a vehicle ID (empty when it is one).
std::string vehicleIdProblem(const std::string& id);

// The request's vehicle: nullopt without `vehicle=` (or with vehicle=default, kDefaultVehicleId):
// the default one.
// A bad ID is HttpError 400 "bad_vehicle".
std::optional<std::string> vehicleQuery(const Query& q);

}  // namespace terragrid::server
