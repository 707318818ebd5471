#include "pcd_input.hpp"

#include <pcl/PCLPointCloud2.h>
#include <pcl/io/pcd_io.h>

#include <cmath>
#include <cstring>
#include <sstream>

namespace terragrid::server {
namespace {

const pcl::PCLPointField* findField(const pcl::PCLPointCloud2& cloud, const char* name) {
  for (const auto& f : cloud.fields)
    if (f.name == name && f.count >= 1) return &f;
  return nullptr;
}

double readValue(const std::uint8_t* p, std::uint8_t datatype) {
  auto get = [p](auto v) {
    std::memcpy(&v, p, sizeof(v));
    return static_cast<double>(v);
  };
  switch (datatype) {
    case pcl::PCLPointField::INT8:
      return get(std::int8_t{});
    case pcl::PCLPointField::UINT8:
      return get(std::uint8_t{});
    case pcl::PCLPointField::INT16:
      return get(std::int16_t{});
    case pcl::PCLPointField::UINT16:
      return get(std::uint16_t{});
    case pcl::PCLPointField::INT32:
      return get(std::int32_t{});
    case pcl::PCLPointField::UINT32:
      return get(std::uint32_t{});
    case pcl::PCLPointField::FLOAT32:
      return get(float{});
    case pcl::PCLPointField::FLOAT64:
      return get(double{});
    default:
      return std::nan("");
  }
}

std::size_t typeSize(std::uint8_t datatype) {
  switch (datatype) {
    case pcl::PCLPointField::INT8:
    case pcl::PCLPointField::UINT8:
      return 1;
    case pcl::PCLPointField::INT16:
    case pcl::PCLPointField::UINT16:
      return 2;
    case pcl::PCLPointField::INT32:
    case pcl::PCLPointField::UINT32:
    case pcl::PCLPointField::FLOAT32:
      return 4;
    case pcl::PCLPointField::FLOAT64:
      return 8;
    default:
      return 0;
  }
}

}  // namespace

std::optional<std::string> decodePcd(std::span<const std::uint8_t> body, PointCloud& out) {
  out.points.clear();
  out.rings.clear();
  const std::string text(reinterpret_cast<const char*>(body.data()), body.size());
  std::istringstream stream(text);
  pcl::PCDReader reader;
  pcl::PCLPointCloud2 cloud;
  Eigen::Vector4f origin;
  Eigen::Quaternionf orientation;
  int version = 0, data_type = 0;
  unsigned int data_idx = 0;
  if (reader.readHeader(stream, cloud, origin, orientation, version, data_type, data_idx) != 0)
    return std::string("not a valid PCD header");
  if (data_idx > body.size()) return std::string("PCD header runs past the body");
  int rc = 0;
  if (data_type == 0) {
    stream.clear();
    stream.seekg(data_idx);
    rc = reader.readBodyASCII(stream, cloud, version);
  } else {
    // readBodyBinary trusts its input: check the sizes first.
    if (data_type == 1 && body.size() - data_idx < cloud.data.size())
      return std::string("PCD binary body shorter than the header says");
    if (data_type == 2) {
      if (body.size() - data_idx < 8) return std::string("PCD compressed body truncated");
      std::uint32_t compressed = 0;
      std::memcpy(&compressed, body.data() + data_idx, 4);
      if (body.size() - data_idx - 8 < compressed)
        return std::string("PCD compressed body shorter than its header says");
    }
    rc = reader.readBodyBinary(body.data(), cloud, version, data_type == 2, data_idx);
  }
  if (rc != 0) return std::string("PCD body could not be read");
  const pcl::PCLPointField* fx = findField(cloud, "x");
  const pcl::PCLPointField* fy = findField(cloud, "y");
  const pcl::PCLPointField* fz = findField(cloud, "z");
  if (!fx || !fy || !fz) return std::string("PCD needs fields x, y and z");
  const pcl::PCLPointField* fi = findField(cloud, "intensity");
  const pcl::PCLPointField* fr = findField(cloud, "ring");
  const std::size_t n = static_cast<std::size_t>(cloud.width) * cloud.height;
  for (const pcl::PCLPointField* f : {fx, fy, fz, fi, fr}) {
    if (f && (typeSize(f->datatype) == 0 || f->offset + typeSize(f->datatype) > cloud.point_step))
      return "PCD field '" + f->name + "' has an unusable type or offset";
  }
  if (cloud.data.size() < n * cloud.point_step) return std::string("PCD data is truncated");
  out.points.resize(n);
  if (fr) out.rings.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    const std::uint8_t* p = cloud.data.data() + i * cloud.point_step;
    LidarPoint& q = out.points[i];
    q.x = static_cast<float>(readValue(p + fx->offset, fx->datatype));
    q.y = static_cast<float>(readValue(p + fy->offset, fy->datatype));
    q.z = static_cast<float>(readValue(p + fz->offset, fz->datatype));
    if (fi) q.intensity = static_cast<float>(readValue(p + fi->offset, fi->datatype));
    if (fr) {
      const double ring = readValue(p + fr->offset, fr->datatype);
      if (!(ring >= 0.0 && ring <= 65535.0)) {
        out.points.clear();
        out.rings.clear();
        return "PCD point " + std::to_string(i) + " has ring out of 0..65535";
      }
      out.rings[i] = static_cast<std::uint16_t>(ring);
    }
  }
  return std::nullopt;
}

}  // namespace terragrid::server
