#include "conditional_get.hpp"

#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <functional>
#include <stdexcept>
#include <string_view>

#include "terragrid/temporary_file.hpp"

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

bool notModified(const httplib::Request& req, httplib::Response& res, const std::string& etag) {
  res.set_header("ETag", etag);
  res.set_header("Cache-Control", "no-cache");
  if (!req.has_header("If-None-Match") ||
      !ifNoneMatchMatches(req.get_header_value("If-None-Match"), etag))
    return false;
  res.status = 304;
  return true;
}

void sendWithEntityTag(const httplib::Request& req, httplib::Response& res, std::string body,
                       const char* content_type) {
  if (notModified(req, res, entityTag(body))) return;
  res.set_content(std::move(body), content_type);
}

namespace {
constexpr std::uint64_t kFnvPrime = 0x100000001b3ull;
}  // namespace

SpooledBody::SpooledBody() : file_(openTemporaryFile("the answer")) {}

SpooledBody::~SpooledBody() { std::fclose(file_); }

void SpooledBody::append(const char* data, std::size_t n) {
  if (n == 0) return;
  if (std::fwrite(data, 1, n, file_) != n)
    throw std::runtime_error("cannot write the answer's temporary file");
  size_ += n;
  const auto* p = reinterpret_cast<const unsigned char*>(data);
  while (n > 0 && tail_n_ > 0 && tail_n_ < 8) {
    tail_[tail_n_++] = *p++;
    --n;
  }
  auto word = [&](const unsigned char* w) {
    std::uint64_t v;
    std::memcpy(&v, w, sizeof(v));
    hash_ = (hash_ ^ v) * kFnvPrime;
    hash_ ^= hash_ >> 29;
  };
  if (tail_n_ == 8) {
    word(tail_);
    tail_n_ = 0;
  }
  for (; n >= 8; n -= 8, p += 8) word(p);
  while (n > 0) {
    tail_[tail_n_++] = *p++;
    --n;
  }
}

std::string SpooledBody::entityTag() const {
  std::uint64_t h = hash_;
  for (std::size_t i = 0; i < tail_n_; ++i) h = (h ^ tail_[i]) * kFnvPrime;
  char buf[48];
  std::snprintf(buf, sizeof(buf), "\"%016llx-%llx\"", static_cast<unsigned long long>(h),
                static_cast<unsigned long long>(size_));
  return buf;
}

void SpooledBody::send(const std::shared_ptr<SpooledBody>& body, const httplib::Request& req,
                       httplib::Response& res, const char* content_type) {
  if (std::fflush(body->file_) != 0)
    throw std::runtime_error("cannot write the answer's temporary file");
  if (notModified(req, res, body->entityTag())) return;
  const int fd = fileno(body->file_);
  res.set_content_provider(
      static_cast<std::size_t>(body->size()), content_type,
      [body, fd](std::size_t offset, std::size_t length, httplib::DataSink& sink) {
        char piece[1 << 16];
        const std::size_t want = std::min(length, sizeof(piece));
        const ssize_t got = ::pread(fd, piece, want, static_cast<off_t>(offset));
        if (got <= 0) return false;
        return sink.write(piece, static_cast<std::size_t>(got));
      },
      [body](bool) {});
}

std::optional<RememberedTags::Tag> RememberedTags::find(const std::string& key,
                                                        const Version& version) const {
  std::lock_guard lock(mutex_);
  for (const Entry& e : entries_)
    if (e.key == key) return e.version == version ? std::optional<Tag>(e.tag) : std::nullopt;
  return std::nullopt;
}

void RememberedTags::remember(const std::string& key, const Version& version, Tag tag) {
  std::lock_guard lock(mutex_);
  for (auto it = entries_.begin(); it != entries_.end(); ++it)
    if (it->key == key) {
      entries_.erase(it);
      break;
    }
  entries_.push_front({key, version, std::move(tag)});
  while (entries_.size() > capacity_) entries_.pop_back();
}

}  // namespace terragrid::server
