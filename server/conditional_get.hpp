#pragma once
// Conditional GETs for the downloads that clients poll (tiles, the heightmap, the octree): a
// strong ETag computed from the bytes, and 304 Not Modified when If-None-Match names it, so a
// client that keeps its copy fetches only what changed.
#include <array>
#include <atomic>
#include <cstdint>
#include <cstdio>
#include <deque>
#include <memory>
#include <mutex>
#include <optional>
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

// The ETags of the downloads last written (a few keys, the oldest forgotten), each with the
// version of the map it was written from: a conditional GET whose If-None-Match names the tag of
// its key while the map's version is still that one is answered 304 without writing the download
// again (the version must change with everything the bytes depend on: MapService::
// obstacleMapVersion). Thread-safe.
class RememberedTags {
 public:
  using Version = std::array<std::uint64_t, 2>;
  struct Tag {
    std::string etag;
    std::string origin;  // the X-Map-Origin the download was written with
  };
  explicit RememberedTags(std::size_t capacity) : capacity_(capacity) {}
  // The tag written for `key` at `version`; nothing when none was or the version differs.
  std::optional<Tag> find(const std::string& key, const Version& version) const;
  // The tag of a download of `key` written from the map at `version` (read before the writing).
  void remember(const std::string& key, const Version& version, Tag tag);
  // Downloads written (200, or a 304 found after the writing) and 304s answered from a tag
  // remembered, without writing.
  void countWritten() { written_.fetch_add(1, std::memory_order_relaxed); }
  void countRemembered() { remembered_.fetch_add(1, std::memory_order_relaxed); }
  std::uint64_t written() const { return written_.load(std::memory_order_relaxed); }
  std::uint64_t remembered() const { return remembered_.load(std::memory_order_relaxed); }

 private:
  struct Entry {
    std::string key;
    Version version{};
    Tag tag;
  };
  std::size_t capacity_;
  mutable std::mutex mutex_;
  std::deque<Entry> entries_;  // the newest first
  std::atomic<std::uint64_t> written_{0}, remembered_{0};
};

}  // namespace terragrid::server
