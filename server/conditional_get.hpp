#pragma once
// Conditional GETs for the downloads that clients poll (tiles, the heightmap, the octree): a
// strong ETag computed from the bytes, and 304 Not Modified when If-None-Match names it, so a
// client that keeps its copy fetches only what changed.
#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>

// httplib after Eigen (its <resolv.h> defines `_res`).
#include <httplib.h>

namespace terragrid::server {

// The strong entity tag of `body`: a quoted 64-bit hash of the bytes and their length.
std::string entityTag(const std::string& body);

// Whether an If-None-Match header value names `etag` (a comma list, "*", weak tags compare
// by their opaque part as RFC 9110 13.1.2 asks for GET).
bool ifNoneMatchMatches(const std::string& header, const std::string& etag);

// Sets the ETag `etag` and `Cache-Control: no-cache` on `res`; when the request's If-None-Match
// names the tag, also 304 Not Modified, and true: nothing more to send.
bool notModified(const httplib::Request& req, httplib::Response& res, const std::string& etag);

// Answers `body` with its ETag and `Cache-Control: no-cache` (keep it, but ask again before
// using it): 200 with the body, or 304 without one when the request's If-None-Match matches.
void sendWithEntityTag(const httplib::Request& req, httplib::Response& res, std::string body,
                       const char* content_type);

// A download written as it is made into an unlinked temporary file in $TMPDIR or /tmp
// (openTemporaryFile: the page cache holds it, not the process), its ETag hashed on the way: the
// whole-map .ot of the 21 km drive is ~180 MB, which a string held whole (and httplib then copied).
class SpooledBody {
 public:
  SpooledBody();  // std::runtime_error (naming the folder) when no temporary file can be made
  ~SpooledBody();
  SpooledBody(const SpooledBody&) = delete;
  SpooledBody& operator=(const SpooledBody&) = delete;
  void append(const char* data, std::size_t n);  // std::runtime_error when the disk is full
  std::uint64_t size() const { return size_; }
  // A strong tag of the bytes written: a quoted 64-bit hash (FNV-1a over 8-byte words, then the
  // last bytes) and the length.
  std::string entityTag() const;
  // As sendWithEntityTag: 200 with the bytes read back from the file in pieces as the client
  // takes them (a known Content-Length), or 304. The file goes with the last reference.
  static void send(const std::shared_ptr<SpooledBody>& body, const httplib::Request& req,
                   httplib::Response& res, const char* content_type);

 private:
  std::FILE* file_ = nullptr;
  std::uint64_t size_ = 0;
  std::uint64_t hash_ = 0xcbf29ce484222325ull;
  unsigned char tail_[8] = {};
  std::size_t tail_n_ = 0;
};

}  // namespace terragrid::server
