#pragma once
// The HTTP API v1 route table (ARCHITECTURE "HTTP API v1"), all in routes.cpp.
#include <string>
#include <vector>

#include "map_service.hpp"

namespace httplib {
class Server;
}

namespace terragrid::server {

struct RouteOptions {
  std::string api_token;  // required as "Authorization: Bearer <token>" on POSTs when not empty
  std::string web_dir;    // viewer files served at / (empty or missing: none); ViewerFiles
  // RequestPolicy (request_policy.hpp): CORS origins, Host allowlist (empty: automatic).
  std::vector<std::string> cors_allowed_origins;
  std::vector<std::string> allowed_hosts;
  bool loopback_bind = true;
};

void registerRoutes(httplib::Server& server, MapService& service, const RouteOptions& options);

}  // namespace terragrid::server
