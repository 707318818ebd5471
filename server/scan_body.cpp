#include "scan_body.hpp"

#include <algorithm>
#include <cstring>

namespace terragrid::server {
namespace {

constexpr std::size_t kKeepBytes = 16u << 20;  // larger buffers are freed at the next begin()
constexpr std::size_t kPoint = sizeof(LidarPoint);
static_assert(kPoint == 16, "a raw xyzi record is one LidarPoint");

std::size_t pointsFor(std::size_t bytes) { return (bytes + kPoint - 1) / kPoint; }

}  // namespace

ScanBody& ScanBody::local() {
  thread_local ScanBody body;
  return body;
}

void ScanBody::begin(std::size_t declared) {
  if (raw_.points.capacity() * kPoint > kKeepBytes) PointCloud().points.swap(raw_.points);
  if (decoded_.points.capacity() * kPoint > kKeepBytes) decoded_ = PointCloud();
  size_ = 0;
  // Grows only by what the last body of this thread lacked (resize writes the new points).
  if (declared > raw_.points.size() * kPoint) raw_.points.resize(pointsFor(declared));
}

void ScanBody::append(const char* data, std::size_t n) {
  if (n == 0) return;
  std::memcpy(room(n), data, n);
  size_ += n;
}

char* ScanBody::room(std::size_t n) {
  if (size_ + n > raw_.points.size() * kPoint)
    raw_.points.resize(std::max(pointsFor(size_ + n), 2 * raw_.points.size()));
  return reinterpret_cast<char*>(raw_.points.data()) + size_;
}

std::span<const std::uint8_t> ScanBody::bytes() const {
  return {reinterpret_cast<const std::uint8_t*>(raw_.points.data()), size_};
}

PointCloud& ScanBody::asXyzi() {
  raw_.points.resize(size_ / kPoint);  // shrinks: the storage and its bytes stay
  raw_.rings.clear();
  raw_.frame = PointFrame::kSensor;
  return raw_;
}

PointCloud& ScanBody::decoded() {
  decoded_.frame = PointFrame::kSensor;
  return decoded_;
}

}  // namespace terragrid::server
