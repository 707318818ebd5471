#include "conditional_get.hpp"

#include <cstdio>
#include <functional>
#include <string_view>

namespace terragrid::server {
namespace {

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t')) s.remove_suffix(1);
  return s;
}

std::string_view opaque(std::string_view tag) {
  if (tag.size() >= 2 && tag[0] == 'W' && tag[1] == '/') tag.remove_prefix(2);
  return tag;
}

}  // namespace

std::string entityTag(const std::string& body) {
  char buf[48];
  std::snprintf(buf, sizeof(buf), "\"%016zx-%zx\"", std::hash<std::string_view>{}(body),
                body.size());
  return buf;
}

bool ifNoneMatchMatches(const std::string& header, const std::string& etag) {
  std::string_view rest(header);
  while (!rest.empty()) {
    const std::size_t comma = rest.find(',');
    const std::string_view item = trim(rest.substr(0, comma));
    if (item == "*" || (!item.empty() && opaque(item) == etag)) return true;
    if (comma == std::string_view::npos) break;
    rest.remove_prefix(comma + 1);
  }
  return false;
}

void sendWithEntityTag(const httplib::Request& req, httplib::Response& res, std::string body,
                       const char* content_type) {
  const std::string etag = entityTag(body);
  res.set_header("ETag", etag);
  res.set_header("Cache-Control", "no-cache");
  if (req.has_header("If-None-Match") &&
      ifNoneMatchMatches(req.get_header_value("If-None-Match"), etag)) {
    res.status = 304;
    return;
  }
  res.set_content(std::move(body), content_type);
}

}  // namespace terragrid::server
