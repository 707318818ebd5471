// GCC 12 warns that std::regex's std::function "may be used uninitialized" when this file is
// built with -O2 and the sanitizers (a known false positive inside libstdc++'s <regex>).
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#include "request_policy.hpp"

#include <arpa/inet.h>

#include <algorithm>
#include <cctype>

#include "buffered_http_server.hpp"
#include "http_util.hpp"

namespace terragrid::server {
namespace {

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::string trim(const std::string& s) {
  const auto a = s.find_first_not_of(" \t");
  if (a == std::string::npos) return "";
  const auto b = s.find_last_not_of(" \t");
  return s.substr(a, b - a + 1);
}

// "example.com:8080" → "example.com", "[::1]:8080" → "::1" (lower case).
std::string hostName(const std::string& host) {
  if (!host.empty() && host[0] == '[') {
    const auto close = host.find(']');
    return lower(host.substr(1, close == std::string::npos ? std::string::npos : close - 1));
  }
  const auto colon = host.find(':');
  if (colon != std::string::npos && host.find(':', colon + 1) == std::string::npos)
    return lower(host.substr(0, colon));
  return lower(host);
}

bool loopbackName(const std::string& name) {
  if (name == "localhost" || name == "::1") return true;
  if (name.size() > 10 && name.compare(name.size() - 10, 10, ".localhost") == 0) return true;
  in_addr a{};
  return ::inet_pton(AF_INET, name.c_str(), &a) == 1 && (ntohl(a.s_addr) >> 24) == 127;
}

std::string joinMethods(const std::vector<std::string>& methods) {
  std::string out;
  for (const std::string& m : methods) out += (out.empty() ? "" : ", ") + m;
  return out;
}

// An answer given before the body was read. A body with a Content-Length is read and dropped
// by the connection layer; a chunked one closes the connection.
void answered(const httplib::Request& req, httplib::Response& res) {
  if (req.has_header("Transfer-Encoding")) {
    res.set_header("Connection", "close");
    closeConnectionAfterResponse();
  }
}

// Client text quoted in an error message: printable ASCII only (the JSON error must stay valid
// UTF-8 whatever was sent), at most 200 bytes.
std::string quoted(const std::string& text) {
  std::string out;
  for (const char c : text.substr(0, 200)) out += (c >= 0x20 && c < 0x7f) ? c : '?';
  return out;
}

constexpr const char* kExposedHeaders =
    "X-Scan, X-Segmentation-Ms, X-Total-Ms, X-Terrain-Scans, X-Height-Scale, X-Height-Offset, "
    "X-Map-West, X-Map-North, X-Metres-Per-Pixel, X-Point-Count, X-Voxel-Count, Retry-After, "
    "WWW-Authenticate, Content-Disposition";

}  // namespace

RequestPolicy::RequestPolicy(PolicyOptions options, const std::vector<RouteMethod>& routes)
    : options_(std::move(options)), files_(options_.web_dir) {
  for (std::string& h : options_.allowed_hosts) h = h == "*" ? h : hostName(h);
  for (const RouteMethod& r : routes) {
    auto it = std::find_if(paths_.begin(), paths_.end(),
                           [&](const Path& p) { return p.text == r.pattern; });
    if (it == paths_.end()) {
      // Most patterns are plain paths: compared as strings (std::regex costs microseconds).
      const bool literal = r.pattern.find_first_of("\\()[]{}*+?^$|") == std::string::npos;
      paths_.push_back({r.pattern, literal, std::regex(r.pattern), {}});
      it = paths_.end() - 1;
    }
    it->methods.push_back(r.method);
    if (r.method == "GET") it->methods.push_back("HEAD");
  }
  for (Path& p : paths_) p.methods.push_back("OPTIONS");
}

std::vector<std::string> RequestPolicy::splitList(const std::string& text) {
  std::vector<std::string> out;
  std::size_t start = 0;
  while (start <= text.size()) {
    const std::size_t end = std::min(text.find(',', start), text.size());
    const std::string item = trim(text.substr(start, end - start));
    if (!item.empty()) out.push_back(item);
    start = end + 1;
  }
  return out;
}

bool RequestPolicy::bearerMatches(const std::string& header, const std::string& token) {
  // "Bearer" in any case (RFC 7235 §2.1), one or more spaces, the token.
  const std::size_t space = header.find(' ');
  const bool scheme = space != std::string::npos && lower(header.substr(0, space)) == "bearer";
  std::string given = scheme ? header.substr(header.find_first_not_of(' ', space)) : "";
  if (given.find_first_not_of(' ') == std::string::npos) given.clear();
  // As many steps as the token has bytes, whatever the header's length.
  unsigned char diff = given.size() == token.size() ? 0 : 1;
  for (std::size_t i = 0; i < token.size(); ++i) {
    const char g = given.empty() ? '\0' : given[i % given.size()];
    diff |= static_cast<unsigned char>(g ^ token[i]);
  }
  return scheme && !token.empty() && diff == 0;
}

bool RequestPolicy::isLoopback(const std::string& bind) {
  return bind.empty() || loopbackName(hostName(bind)) || bind == "::1";
}

const RequestPolicy::Path* RequestPolicy::findPath(const std::string& path) const {
  for (const Path& p : paths_)
    if (p.literal ? path == p.text : std::regex_match(path, p.pattern)) return &p;
  return nullptr;
}

bool RequestPolicy::hostAllowed(const httplib::Request& req) const {
  if (!req.has_header("Host")) return true;  // HTTP/1.0 without Host: no browser sends that
  const std::string name = hostName(req.get_header_value("Host"));
  // Automatic: bound to loopback, only names an attacker cannot point at us (DNS rebinding
  // needs a domain of theirs): loopback names and IPs, and single-label names (hosts file).
  if (options_.allowed_hosts.empty())
    return !options_.loopback_bind || loopbackName(name) || name.find('.') == std::string::npos;
  for (const std::string& h : options_.allowed_hosts)
    if (h == "*" || h == name) return true;
  return false;
}

bool RequestPolicy::originListed(const std::string& origin) const {
  for (const std::string& o : options_.cors_allowed_origins)
    if (o == "*" || lower(o) == lower(origin)) return true;
  return false;
}

bool RequestPolicy::sameOrigin(const httplib::Request& req, const std::string& origin) const {
  const std::string host = lower(req.get_header_value("Host"));
  if (host.empty()) return false;
  const std::string o = lower(origin);
  return o == "http://" + host || o == "https://" + host;
}

bool RequestPolicy::screen(const httplib::Request& req, httplib::Response& res) const {
  if (!hostAllowed(req)) {
    sendError(res, 403, "host_not_allowed",
              "Host '" + quoted(hostName(req.get_header_value("Host"))) +
                  "' is not served here (server.allowed_hosts)");
    answered(req, res);
    return true;
  }
  const Path* path = findPath(req.path);
  const bool api = path != nullptr;
  const std::string origin = req.get_header_value("Origin");
  const bool has_origin = req.has_header("Origin");
  const bool origin_ok = !has_origin || sameOrigin(req, origin) || originListed(origin);

  if (!api) {  // static viewer files
    if (req.method == "GET" || req.method == "HEAD") {
      if (files_.serve(req, res)) return true;
      sendError(res, 404, "not_found", "no route or file " + req.method + " " + quoted(req.path));
      answered(req, res);
      return true;
    }
    const bool file = !files_.allowedPath(req.path).empty();
    if (file && req.method != "OPTIONS") {
      res.set_header("Allow", "GET, HEAD, OPTIONS");
      sendError(
          res, 405, "method_not_allowed",
          req.method + " is not allowed on " + quoted(req.path) + " (allowed: GET, HEAD, OPTIONS)");
    } else if (file) {
      res.status = 204;
      res.set_header("Allow", "GET, HEAD, OPTIONS");
    } else {
      sendError(res, 404, "not_found", "no route " + req.method + " " + quoted(req.path));
    }
    answered(req, res);
    return true;
  }

  const std::string allow = joinMethods(path->methods);
  if (req.method == "OPTIONS") {
    if (has_origin && !origin_ok) {
      sendError(res, 403, "origin_not_allowed",
                "origin '" + quoted(origin) + "' is not in server.cors_allowed_origins");
    } else {
      res.status = 204;
      res.set_header("Allow", allow);
      if (has_origin) {
        res.set_header("Access-Control-Allow-Origin", origin);
        res.set_header("Vary", "Origin");
        res.set_header("Access-Control-Allow-Methods", allow);
        const std::string headers = req.get_header_value("Access-Control-Request-Headers");
        res.set_header("Access-Control-Allow-Headers",
                       headers.empty() ? "Authorization, Content-Type" : headers);
        res.set_header("Access-Control-Max-Age", "600");
      }
    }
    answered(req, res);
    return true;
  }
  if (std::find(path->methods.begin(), path->methods.end(), req.method) == path->methods.end()) {
    res.set_header("Allow", allow);
    sendError(res, 405, "method_not_allowed",
              req.method + " is not allowed on " + quoted(req.path) + " (allowed: " + allow + ")");
    answered(req, res);
    return true;
  }
  const bool changes_state = req.method != "GET" && req.method != "HEAD";
  if (changes_state && !origin_ok) {
    sendError(res, 403, "origin_not_allowed",
              "a " + req.method + " from origin '" + quoted(origin) +
                  "' is refused: it is not in server.cors_allowed_origins");
    answered(req, res);
    return true;
  }
  if (changes_state && !options_.api_token.empty() &&
      !bearerMatches(req.get_header_value("Authorization"), options_.api_token)) {
    res.set_header("WWW-Authenticate", "Bearer");
    sendError(res, 401, "unauthorized", "a valid 'Authorization: Bearer <token>' is required");
    answered(req, res);
    return true;
  }
  return false;
}

void RequestPolicy::decorate(const httplib::Request& req, httplib::Response& res) const {
  if (!req.has_header("Origin")) return;
  const std::string origin = req.get_header_value("Origin");
  if (!originListed(origin) || res.has_header("Access-Control-Allow-Origin")) return;
  res.set_header("Access-Control-Allow-Origin", origin);
  res.set_header("Vary", "Origin");
  res.set_header("Access-Control-Expose-Headers", kExposedHeaders);
}

}  // namespace terragrid::server
