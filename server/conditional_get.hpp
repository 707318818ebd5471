#pragma once
// Conditional GETs for the downloads that clients poll (tiles, the heightmap, the octree): a
// strong ETag computed from the bytes, and 304 Not Modified when If-None-Match names it, so a
// client that keeps its copy fetches only what changed.
#include <string>

// httplib after Eigen (its <resolv.h> defines `_res`).
#include <httplib.h>

namespace terragrid::server {

// The strong entity tag of `body`: a quoted 64-bit hash of the bytes and their length.
std::string entityTag(const std::string& body);

// Whether an If-None-Match header value names `etag` (a comma list, "*", weak tags compare
// by their opaque part as RFC 9110 13.1.2 asks for GET).
bool ifNoneMatchMatches(const std::string& header, const std::string& etag);

// Answers `body` with its ETag and `Cache-Control: no-cache` (keep it, but ask again before
// using it): 200 with the body, or 304 without one when the request's If-None-Match matches.
void sendWithEntityTag(const httplib::Request& req, httplib::Response& res, std::string body,
                       const char* content_type);

}  // namespace terragrid::server
