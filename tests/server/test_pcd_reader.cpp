// The PCD reader (core/src/mapping/pcd_reader.cpp): files PCL itself writes read back the same
// (ASCII, binary, binary_compressed; padding fields; organized clouds with NaN), and every
// malformed header or body is an error with nothing allocated for it and no point made up.
#include <gtest/gtest.h>
#include <pcl/PCLPointCloud2.h>
#include <pcl/conversions.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "terragrid/lzf.hpp"
#include "terragrid/pcd_reader.hpp"

namespace terragrid {
namespace {

namespace fs = std::filesystem;
constexpr std::size_t kLimit = 64u << 20;

std::vector<std::uint8_t> bytes(const std::string& s) { return {s.begin(), s.end()}; }

std::vector<std::uint8_t> readBytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

std::optional<PcdError> decode(const std::string& s, PointCloud& c) {
  return decodePcd(bytes(s), c, kLimit);
}

class PclFiles : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("terragrid_pcd_" + std::to_string(::getpid()));
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path dir_;
};

pcl::PointCloud<pcl::PointXYZI> randomCloud(std::size_t n) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(-80.f, 80.f);
  pcl::PointCloud<pcl::PointXYZI> cloud;
  for (std::size_t i = 0; i < n; ++i) {
    pcl::PointXYZI p;
    p.x = u(rng), p.y = u(rng), p.z = u(rng) / 20.f, p.intensity = std::abs(u(rng)) / 80.f;
    cloud.push_back(p);
  }
  return cloud;
}

TEST_F(PclFiles, PointXyziInEveryDataKindReadsBackTheSame) {
  const auto cloud = randomCloud(5000);
  for (const char* kind : {"ascii", "binary", "binary_compressed"}) {
    const fs::path file = dir_ / (std::string(kind) + ".pcd");
    const std::string k = kind;
    const int rc = k == "ascii"    ? pcl::io::savePCDFileASCII(file.string(), cloud)
                   : k == "binary" ? pcl::io::savePCDFileBinary(file.string(), cloud)
                                   : pcl::io::savePCDFileBinaryCompressed(file.string(), cloud);
    ASSERT_EQ(rc, 0);
    PointCloud out;
    const auto e = decodePcd(readBytes(file), out, kLimit);
    ASSERT_FALSE(e) << kind << ": " << e->message;
    ASSERT_EQ(out.size(), cloud.size()) << kind;
    EXPECT_FALSE(out.hasRings());
    // ASCII: PCL prints 8 significant digits; binary kinds are bit-exact.
    const float tol = k == "ascii" ? 1e-5f : 0.f;
    for (std::size_t i = 0; i < cloud.size(); ++i) {
      ASSERT_NEAR(out.points[i].x, cloud[i].x, tol * 80) << kind << " point " << i;
      ASSERT_NEAR(out.points[i].y, cloud[i].y, tol * 80) << kind << " point " << i;
      ASSERT_NEAR(out.points[i].z, cloud[i].z, tol * 80) << kind << " point " << i;
      ASSERT_NEAR(out.points[i].intensity, cloud[i].intensity, tol) << kind << " point " << i;
    }
  }
}

TEST_F(PclFiles, OrganizedCloudKeepsWidthTimesHeightPointsAndItsNaNs) {
  pcl::PointCloud<pcl::PointXYZ> cloud(7, 3);
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const float v = static_cast<float>(i);
    cloud[i] = pcl::PointXYZ(v, -v, 0.5f * v);
  }
  cloud[4].x = cloud[4].y = cloud[4].z = std::numeric_limits<float>::quiet_NaN();
  cloud.is_dense = false;
  for (bool compressed : {false, true}) {
    const fs::path file = dir_ / (compressed ? "org_c.pcd" : "org.pcd");
    ASSERT_EQ(compressed ? pcl::io::savePCDFileBinaryCompressed(file.string(), cloud)
                         : pcl::io::savePCDFileBinary(file.string(), cloud),
              0);
    PointCloud out;
    const auto e = decodePcd(readBytes(file), out, kLimit);
    ASSERT_FALSE(e) << e->message;
    ASSERT_EQ(out.size(), 21u);
    EXPECT_TRUE(std::isnan(out.points[4].x));
    EXPECT_EQ(out.points[20].y, -20.f);
    EXPECT_EQ(out.points[20].z, 10.f);
  }
}

// A PCLPointCloud2 with a 16-bit unsigned ring and a double field, written by PCL's untyped
// writer in all three kinds.
TEST_F(PclFiles, RingAndMixedTypesFromTheUntypedWriter) {
  pcl::PCLPointCloud2 c;
  auto field = [&](const char* name, std::uint32_t offset, std::uint8_t type) {
    pcl::PCLPointField f;
    f.name = name, f.offset = offset, f.datatype = type, f.count = 1;
    c.fields.push_back(f);
  };
  field("x", 0, pcl::PCLPointField::FLOAT32);
  field("y", 4, pcl::PCLPointField::FLOAT32);
  field("z", 8, pcl::PCLPointField::FLOAT32);
  field("intensity", 12, pcl::PCLPointField::FLOAT32);
  field("ring", 16, pcl::PCLPointField::UINT16);
  field("time", 18, pcl::PCLPointField::FLOAT64);
  c.point_step = 26;
  c.width = 300, c.height = 1, c.is_dense = true;
  c.row_step = c.point_step * c.width;
  c.data.resize(c.row_step);
  for (std::uint32_t i = 0; i < c.width; ++i) {
    std::uint8_t* p = c.data.data() + i * c.point_step;
    const float xyzi[4] = {float(i), 2.f * float(i), -1.f, 0.25f};
    const std::uint16_t ring = static_cast<std::uint16_t>(i % 64);
    const double t = 0.001 * i;
    std::memcpy(p, xyzi, 16);
    std::memcpy(p + 16, &ring, 2);
    std::memcpy(p + 18, &t, 8);
  }
  pcl::PCDWriter w;
  for (int kind = 0; kind < 3; ++kind) {
    const fs::path file = dir_ / ("ring" + std::to_string(kind) + ".pcd");
    const int rc = kind == 0   ? w.writeASCII(file.string(), c)
                   : kind == 1 ? w.writeBinary(file.string(), c)
                               : w.writeBinaryCompressed(file.string(), c);
    ASSERT_EQ(rc, 0);
    PointCloud out;
    const auto e = decodePcd(readBytes(file), out, kLimit);
    ASSERT_FALSE(e) << kind << ": " << e->message;
    ASSERT_EQ(out.size(), 300u);
    ASSERT_TRUE(out.hasRings());
    EXPECT_EQ(out.rings[130], 130 % 64);
    EXPECT_EQ(out.points[299].y, 598.f);
    EXPECT_EQ(out.points[7].intensity, 0.25f);
  }
}

TEST(PcdReader, AsciiAndBinaryBodies) {
  PointCloud c;
  const std::string ascii =
      "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity ring\nSIZE 4 4 4 4 2\nTYPE F F F F U\n"
      "COUNT 1 1 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n"
      "1 2 3 0.5 7\n4 5 6 0.25 9\n";
  ASSERT_FALSE(decode(ascii, c));
  ASSERT_EQ(c.size(), 2u);
  EXPECT_EQ(c.points[1].y, 5.f);
  EXPECT_EQ(c.points[0].intensity, 0.5f);
  ASSERT_TRUE(c.hasRings());
  EXPECT_EQ(c.rings[1], 9);

  std::string binary =
      "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\n"
      "POINTS 3\nDATA binary\n";
  const float xyz[9] = {1, 2, 3, 4, 5, 6, 7, 8, 9};
  binary.append(reinterpret_cast<const char*>(xyz), sizeof(xyz));
  ASSERT_FALSE(decode(binary, c));
  ASSERT_EQ(c.size(), 3u);
  EXPECT_EQ(c.points[2].z, 9.f);
  EXPECT_TRUE(decode(binary.substr(0, binary.size() - 4), c));  // truncated
  EXPECT_EQ(c.size(), 0u);
  EXPECT_TRUE(decode(binary + "xxxx", c));  // longer than the header says, not padding
  EXPECT_FALSE(decode(binary + std::string(100, '\0'), c));  // zero padding, as PCL writes
}

// Each malformed body is an error (and names what is wrong), never a crash, an allocation from
// the header's numbers, or a point made up.
TEST(PcdReader, MalformedHeadersAreErrors) {
  const std::string head = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n";
  const struct {
    std::string body, expect;
  } cases[] = {
      {"hello", "no PCD key"},
      {"# A N 7\nFIELDS T 0 0 /\nPOINTS 3\nSIZE 4 4 8072 P\n", "DATA"},  // issue 11 item 2
      {"# A N 7\nFIELDS T 0 0 /\nPOINTS 3\nSIZE 4 4 8072 P\nDATA ascii\n", "SIZE"},
      {head + "COUNT 1 1 -1\nWIDTH 1\nDATA binary\n", "COUNT"},  // COUNT −1
      {head + "COUNT 1 1 0\nWIDTH 1\nDATA binary\n", "COUNT"},
      {head + "WIDTH -1\nDATA binary\n", "WIDTH"},
      {head + "WIDTH 4294967296\nDATA binary\n", "WIDTH"},
      {head + "WIDTH 2\nHEIGHT 2\nPOINTS 3\nDATA ascii\n", "POINTS"},
      {head + "WIDTH 1800000000\nPOINTS 1800000000\nDATA binary\n", "binary data"},  // item 3
      {head + "WIDTH 1800000000\nDATA ascii\n1 2 3\n", "more than"},
      {head + "WIDTH 1\nDATA zip\n", "DATA"},
      {head + "WIDTH 1\nDATA\n", "DATA"},
      {"FIELDS x y\nSIZE 4 4\nTYPE F F\nWIDTH 1\nDATA ascii\n1 2\n", "x, y and z"},
      {"FIELDS x y z\nSIZE 4 4 2\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 2 3\n", "float"},
      {"FIELDS x y z\nSIZE 4 4 4\nTYPE F F I\nWIDTH 1\nDATA ascii\n1 2 3\n", "x, y and z"},
      {"FIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 2 3\n", "SIZE"},
      {head + "FIELDS a\nWIDTH 1\nDATA ascii\n1 2 3\n", "twice"},
      {head + "BOGUS 1\nWIDTH 1\nDATA ascii\n1 2 3\n", "no PCD key"},
      {head + "VIEWPOINT 0 0 0 1 0 0\nWIDTH 1\nDATA ascii\n1 2 3\n", "VIEWPOINT"},
      {head + "WIDTH 0\nDATA ascii\n", "no points"},
      {head + "COUNT 1 1 70000\nWIDTH 1\nDATA binary\n", "COUNT"},
  };
  for (const auto& c : cases) {
    PointCloud cloud;
    const auto e = decode(c.body, cloud);
    ASSERT_TRUE(e) << c.body;
    EXPECT_FALSE(e->too_large) << c.body;
    EXPECT_NE(e->message.find(c.expect), std::string::npos) << e->message << "\n" << c.body;
    EXPECT_EQ(cloud.size(), 0u);
  }
}

// Issue 11 item 7: malformed ASCII points are errors, not points at (0, 0, 0).
TEST(PcdReader, MalformedAsciiPointsAreErrors) {
  const std::string head =
      "FIELDS x y z ring\nSIZE 4 4 4 1\nTYPE F F F U\nWIDTH 2\nDATA ascii\n1 2 3 4\n";
  for (const std::string last : {"foo bar", "1 2 3", "1 2 3 4 5", "1 2 x 4", "1 2 3 256",
                                 "1 2 3 -1", "1 2 3 1.5", "1 2 3e 4", ""}) {
    PointCloud cloud;
    const auto e = decode(head + last + "\n", cloud);
    ASSERT_TRUE(e) << "'" << last << "'";
    EXPECT_EQ(cloud.size(), 0u);
  }
  PointCloud cloud;
  EXPECT_TRUE(decode(head + "\n  5 6 7 8 \r\n\n", cloud) == std::nullopt);
  EXPECT_TRUE(decode(head + "5 6 7 8\n9 9 9 9\n", cloud));                // more than POINTS
  EXPECT_TRUE(decode(head + "\n \r\n", cloud));                           // one short
  EXPECT_TRUE(decode(head + "nan inf -inf 8\n", cloud) == std::nullopt);  // as PCL writes NaN
  EXPECT_TRUE(std::isnan(cloud.points[1].x));
}

std::string compressedBody(std::uint32_t points, std::uint32_t compressed,
                           std::uint32_t decompressed, const std::string& block) {
  std::string s = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH " + std::to_string(points) +
                  "\nDATA binary_compressed\n";
  s.append(reinterpret_cast<const char*>(&compressed), 4);
  s.append(reinterpret_cast<const char*>(&decompressed), 4);
  return s + block;
}

TEST(PcdReader, CompressedSizesAreCheckedBeforeAnyAllocation) {
  PointCloud c;
  // POINTS beyond the data: the sizes disagree (issue 11 item 2).
  EXPECT_TRUE(decode(compressedBody(1000, 2, 12, std::string("\x0b\x00", 2)), c));
  // A stated compressed size that is not the block's.
  EXPECT_TRUE(decode(compressedBody(1, 50, 12, "abc"), c));
  // 1 point = 12 bytes, claimed by a 1-byte block: not a valid LZF stream.
  EXPECT_TRUE(decode(compressedBody(1, 1, 12, std::string(1, '\0')), c));
  // More than LZF can expand to.
  auto e = decode(compressedBody(100000, 3, 1200000, std::string("\xe0\xff\x00", 3)), c);
  ASSERT_TRUE(e);
  EXPECT_NE(e->message.find("cannot decompress"), std::string::npos) << e->message;
  // Consistent but over the caller's limit: too_large (413), nothing allocated.
  std::string block(20000, '\0');
  const std::string big = compressedBody(100000, 20000, 1200000, block);
  e = decodePcd(bytes(big), c, 1u << 20);
  ASSERT_TRUE(e);
  EXPECT_TRUE(e->too_large);
  // Truncated size header.
  EXPECT_TRUE(
      decode("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA binary_compressed\nab", c));
}

TEST(Lzf, LiteralsBackReferencesAndEveryBoundary) {
  // "abcabcabcX": literal run of 3, back reference length 6 at distance 3, literal 'X'.
  const std::uint8_t stream[] = {2, 'a', 'b', 'c', (4 << 5) | 0, 2, 0, 'X'};
  std::vector<std::uint8_t> out(10);
  ASSERT_TRUE(lzfDecompress(stream, out));
  EXPECT_EQ(std::string(out.begin(), out.end()), "abcabcabcX");
  std::vector<std::uint8_t> small(9), large(11);
  EXPECT_FALSE(lzfDecompress(stream, small));                     // would write past the end
  EXPECT_FALSE(lzfDecompress(stream, large));                     // leaves bytes unfilled
  const std::uint8_t before_start[] = {0, 'a', (1 << 5) | 0, 5};  // distance 6 > 1 byte
  std::vector<std::uint8_t> o3(4);
  EXPECT_FALSE(lzfDecompress(before_start, o3));
  const std::uint8_t cut_literal[] = {5, 'a'};
  EXPECT_FALSE(lzfDecompress(cut_literal, o3));
  const std::uint8_t cut_ref[] = {0, 'a', 7 << 5};
  EXPECT_FALSE(lzfDecompress(cut_ref, o3));
}

}  // namespace
}  // namespace terragrid
