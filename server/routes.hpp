#pragma once
// The HTTP API v1 route table (ARCHITECTURE "HTTP API v1"), all in routes.cpp.
#include <string>

#include "map_service.hpp"

namespace httplib {
class Server;
}

namespace terragrid::server {

struct RouteOptions {
  std::string api_token;  // required as "Authorization: Bearer <token>" on POSTs when not empty
  std::string web_dir;    // served at / (empty or missing: no static files)
};

void registerRoutes(httplib::Server& server, MapService& service, const RouteOptions& options);

}  // namespace terragrid::server
