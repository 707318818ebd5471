#pragma once
// The HTTP API v1 route table (ARCHITECTURE "HTTP API v1"), all in routes.cpp.
#include <memory>
#include <string>
#include <vector>

#include "map_service.hpp"

namespace httplib {
class Server;
}

namespace terragrid {
class GeoAnchor;
}

namespace terragrid::server {

struct RouteOptions {
  std::string api_token;  // required as "Authorization: Bearer <token>" on POSTs when not empty
  std::string web_dir;    // viewer files served at / (empty or missing: none); ViewerFiles
  // RequestPolicy (request_policy.hpp): CORS origins, Host allowlist (empty: automatic).
  std::vector<std::string> cors_allowed_origins;
  std::vector<std::string> allowed_hosts;
  bool loopback_bind = true;
  // map.geo (geo_anchor.hpp): null for a local map frame; built in main() so that a CRS PROJ
  // cannot use stops the start.
  std::shared_ptr<const GeoAnchor> geo_anchor;
};

void registerRoutes(httplib::Server& server, MapService& service, const RouteOptions& options);

}  // namespace terragrid::server
