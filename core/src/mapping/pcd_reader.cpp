#include "terragrid/pcd_reader.hpp"

#include <charconv>
#include <cmath>
#include <cstring>
#include <limits>
#include <string_view>

#include "terragrid/lzf.hpp"

namespace terragrid {
namespace {

using Tokens = std::vector<std::string_view>;

bool isSpace(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f'; }

void split(std::string_view line, Tokens& out) {
  out.clear();
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && isSpace(line[i])) ++i;
    const std::size_t start = i;
    while (i < line.size() && !isSpace(line[i])) ++i;
    if (i > start) out.push_back(line.substr(start, i - start));
  }
}

// A short, printable excerpt of client text for a message (the body may hold any bytes).
std::string shown(std::string_view s) {
  constexpr std::size_t kMax = 40;
  std::string out;
  for (const char ch : s.substr(0, kMax)) out += (ch >= 0x20 && ch < 0x7f) ? ch : '?';
  if (s.size() > kMax) out += "...";
  return out;
}

PcdError bad(const std::string& message) { return {false, "PCD " + message}; }

bool parseUnsigned(std::string_view t, std::uint64_t& v) {
  const auto [ptr, ec] = std::from_chars(t.data(), t.data() + t.size(), v);
  return !t.empty() && ec == std::errc() && ptr == t.data() + t.size();
}

// What may follow the data: nothing, or zeros (PCL's untyped writer pads files to whole pages).
bool zeroPadding(std::span<const std::uint8_t> tail) {
  for (const std::uint8_t b : tail)
    if (b != 0) return false;
  return true;
}

bool parseDouble(std::string_view t, double& v) {
  const auto [ptr, ec] = std::from_chars(t.data(), t.data() + t.size(), v);
  return !t.empty() && ec == std::errc() && ptr == t.data() + t.size();
}

// One ASCII value of a field's type: floats any double (nan/inf allowed, as PCL writes them),
// integers whole and inside their type's range.
bool parseAsciiValue(std::string_view t, const PcdField& f, double& v) {
  if (f.type == 'F') return parseDouble(t, v);
  const auto* first = t.data();
  const auto* last = t.data() + t.size();
  const unsigned bits = static_cast<unsigned>(8 * f.size);
  if (f.type == 'U') {
    std::uint64_t u = 0;
    const auto [ptr, ec] = std::from_chars(first, last, u);
    if (t.empty() || ec != std::errc() || ptr != last) return false;
    if (bits < 64 && u >> bits) return false;
    v = static_cast<double>(u);
    return true;
  }
  std::int64_t i = 0;
  const auto [ptr, ec] = std::from_chars(first, last, i);
  if (t.empty() || ec != std::errc() || ptr != last) return false;
  if (bits < 64) {
    const std::int64_t hi = (std::int64_t{1} << (bits - 1)) - 1;
    if (i > hi || i < -hi - 1) return false;
  }
  v = static_cast<double>(i);
  return true;
}

// One binary element (little-endian, as PCL writes on every platform we run on).
double binaryValue(const std::uint8_t* p, const PcdField& f) {
  auto get = [p](auto v) {
    std::memcpy(&v, p, sizeof(v));
    return static_cast<double>(v);
  };
  if (f.type == 'F') return f.size == 4 ? get(float{}) : get(double{});
  if (f.type == 'U') {
    switch (f.size) {
      case 1:
        return get(std::uint8_t{});
      case 2:
        return get(std::uint16_t{});
      case 4:
        return get(std::uint32_t{});
      default:
        return get(std::uint64_t{});
    }
  }
  switch (f.size) {
    case 1:
      return get(std::int8_t{});
    case 2:
      return get(std::int16_t{});
    case 4:
      return get(std::int32_t{});
    default:
      return get(std::int64_t{});
  }
}

enum Key : unsigned {
  kVersion = 1,
  kFields = 2,
  kSize = 4,
  kType = 8,
  kCount = 16,
  kWidth = 32,
  kHeight = 64,
  kViewpoint = 128,
  kPoints = 256
};

// Fields of the header the reader uses, by index into header.fields (-1: absent).
struct Used {
  int x = -1, y = -1, z = -1, intensity = -1, ring = -1;
};

Used findUsed(const PcdHeader& h) {
  Used u;
  for (std::size_t i = 0; i < h.fields.size(); ++i) {
    const std::string& n = h.fields[i].name;
    const int k = static_cast<int>(i);
    if (n == "x" && u.x < 0) u.x = k;
    if (n == "y" && u.y < 0) u.y = k;
    if (n == "z" && u.z < 0) u.z = k;
    if (n == "intensity" && u.intensity < 0) u.intensity = k;
    if (n == "ring" && u.ring < 0) u.ring = k;
  }
  return u;
}

// Stores point i from the values of the used fields; false for a ring that is not a whole
// number in 0…65535.
bool store(PointCloud& cloud, std::size_t i, double x, double y, double z, double intensity,
           double ring, bool has_ring) {
  LidarPoint& q = cloud.points[i];
  q.x = static_cast<float>(x);
  q.y = static_cast<float>(y);
  q.z = static_cast<float>(z);
  q.intensity = static_cast<float>(intensity);
  if (has_ring) {
    if (!(ring >= 0.0 && ring <= 65535.0) || ring != std::floor(ring)) return false;
    cloud.rings[i] = static_cast<std::uint16_t>(ring);
  }
  return true;
}

std::optional<PcdError> decodeAscii(std::string_view text, const PcdHeader& h, const Used& u,
                                    PointCloud& cloud) {
  std::size_t values_per_point = 0;
  for (const PcdField& f : h.fields) values_per_point += f.count;
  // Every value takes at least one character and one separator: bound the points by the text
  // before allocating for them.
  const std::uint64_t n = h.points;
  if (n > (text.size() + 1) / (2 * values_per_point))
    return bad("header says " + std::to_string(n) + " points, more than its " +
               std::to_string(text.size()) + " bytes of ASCII data can hold");
  cloud.points.resize(static_cast<std::size_t>(n));
  if (u.ring >= 0) cloud.rings.resize(static_cast<std::size_t>(n));
  // Where each field's first value sits among a line's values.
  std::vector<std::size_t> first(h.fields.size());
  for (std::size_t f = 0, k = 0; f < h.fields.size(); k += h.fields[f].count, ++f) first[f] = k;
  Tokens tokens;
  std::size_t pos = 0, read = 0;
  while (pos < text.size()) {
    std::size_t end = text.find('\n', pos);
    if (end == std::string_view::npos) end = text.size();
    const std::string_view line = text.substr(pos, end - pos);
    pos = end + 1;
    split(line, tokens);
    if (tokens.empty()) continue;
    if (read == n) return bad("ASCII data holds more points than POINTS " + std::to_string(n));
    if (tokens.size() != values_per_point)
      return bad("ASCII point " + std::to_string(read) + " has " + std::to_string(tokens.size()) +
                 " values, the header says " + std::to_string(values_per_point));
    double used[5] = {0, 0, 0, 0, 0};
    const int which[5] = {u.x, u.y, u.z, u.intensity, u.ring};
    for (std::size_t f = 0; f < h.fields.size(); ++f) {
      for (std::size_t e = 0; e < h.fields[f].count; ++e) {
        double v = 0;
        const std::string_view t = tokens[first[f] + e];
        if (!parseAsciiValue(t, h.fields[f], v))
          return bad("ASCII point " + std::to_string(read) + ": '" + shown(t) +
                     "' is not a value of field '" + shown(h.fields[f].name) + "' (type " +
                     h.fields[f].type + std::to_string(h.fields[f].size) + ")");
        if (e != 0) continue;
        for (int k = 0; k < 5; ++k)
          if (which[k] == static_cast<int>(f)) used[k] = v;
      }
    }
    if (!store(cloud, read, used[0], used[1], used[2], used[3], used[4], u.ring >= 0))
      return bad("point " + std::to_string(read) + " has ring out of 0..65535");
    ++read;
  }
  if (read != n)
    return bad("ASCII data holds " + std::to_string(read) + " points, the header says " +
               std::to_string(n));
  return std::nullopt;
}

// Records in `data`: point i's element of field f at data + i·stride + base(f).
template <typename Base>
std::optional<PcdError> decodeRecords(const std::uint8_t* data, std::size_t stride, Base&& base,
                                      const PcdHeader& h, const Used& u, PointCloud& cloud) {
  const std::size_t n = static_cast<std::size_t>(h.points);
  cloud.points.resize(n);
  if (u.ring >= 0) cloud.rings.resize(n);
  auto value = [&](int f, std::size_t i) {
    if (f < 0) return 0.0;
    const PcdField& field = h.fields[static_cast<std::size_t>(f)];
    return binaryValue(data + base(static_cast<std::size_t>(f), i, stride), field);
  };
  for (std::size_t i = 0; i < n; ++i) {
    if (!store(cloud, i, value(u.x, i), value(u.y, i), value(u.z, i), value(u.intensity, i),
               value(u.ring, i), u.ring >= 0))
      return bad("point " + std::to_string(i) + " has ring out of 0..65535");
  }
  return std::nullopt;
}

std::optional<PcdError> decodeBody(std::span<const std::uint8_t> body, const PcdHeader& h,
                                   const Used& u, PointCloud& cloud,
                                   std::size_t max_decoded_bytes) {
  const std::span<const std::uint8_t> rest = body.subspan(h.data_offset);
  const std::uint64_t n = h.points;
  const std::size_t step = h.point_step;
  if (h.data == PcdData::kAscii) {
    return decodeAscii({reinterpret_cast<const char*>(rest.data()), rest.size()}, h, u, cloud);
  }
  if (h.data == PcdData::kBinary) {
    if (n > rest.size() / step || !zeroPadding(rest.subspan(n * step)))
      return bad("binary data is " + std::to_string(rest.size()) + " bytes, the header says " +
                 std::to_string(n) + " points of " + std::to_string(step) + " bytes");
    return decodeRecords(
        rest.data(), step,
        [&](std::size_t f, std::size_t i, std::size_t stride) {
          return i * stride + h.fields[f].offset;
        },
        h, u, cloud);
  }
  // binary_compressed: two little-endian uint32 (compressed, decompressed size), then the LZF
  // block; decompressed, the fields are stored one after the other (all x, then all y, ...).
  if (rest.size() < 8) return bad("binary_compressed data is shorter than its 8-byte size header");
  std::uint32_t compressed = 0, decompressed = 0;
  std::memcpy(&compressed, rest.data(), 4);
  std::memcpy(&decompressed, rest.data() + 4, 4);
  if (rest.size() - 8 < compressed || !zeroPadding(rest.subspan(8 + compressed)))
    return bad("binary_compressed block is " + std::to_string(rest.size() - 8) +
               " bytes, its size header says " + std::to_string(compressed));
  if (n > std::numeric_limits<std::uint32_t>::max() / step || n * step != decompressed)
    return bad("binary_compressed data decompresses to " + std::to_string(decompressed) +
               " bytes, the header says " + std::to_string(n) + " points of " +
               std::to_string(step) + " bytes");
  // LZF produces at most 264 bytes from one 3-byte token: a larger claim cannot be true.
  if (static_cast<std::uint64_t>(decompressed) > 88ull * compressed + 32)
    return bad("binary_compressed block of " + std::to_string(compressed) +
               " bytes cannot decompress to " + std::to_string(decompressed));
  if (decompressed > max_decoded_bytes)
    return PcdError{true, "PCD binary_compressed data decompresses to " +
                              std::to_string(decompressed) + " bytes, over the limit of " +
                              std::to_string(max_decoded_bytes)};
  std::vector<std::uint8_t> plain(decompressed);
  if (!lzfDecompress(rest.subspan(8, compressed), plain))
    return bad("binary_compressed block is not valid LZF data of the size it states");
  return decodeRecords(
      plain.data(), 0,
      [&](std::size_t f, std::size_t i, std::size_t) {
        return static_cast<std::size_t>(n) * h.fields[f].offset +
               i * h.fields[f].size * h.fields[f].count;
      },
      h, u, cloud);
}

}  // namespace

std::optional<PcdError> readPcdHeader(std::span<const std::uint8_t> body, PcdHeader& header) {
  header = PcdHeader{};
  const std::string_view text(reinterpret_cast<const char*>(body.data()), body.size());
  Tokens t, fields, sizes, types, counts;
  std::optional<std::uint64_t> width, height, points;
  unsigned seen = 0;
  std::size_t pos = 0;
  bool data_found = false;
  auto once = [&](Key k, std::string_view name) -> std::optional<PcdError> {
    if (seen & k) return bad("header has " + std::string(name) + " twice");
    seen |= k;
    return std::nullopt;
  };
  auto count = [&](std::string_view name, std::optional<std::uint64_t>& out,
                   const Tokens& v) -> std::optional<PcdError> {
    std::uint64_t x = 0;
    if (v.size() != 2 || !parseUnsigned(v[1], x) || x > std::numeric_limits<std::uint32_t>::max())
      return bad(std::string(name) + " must be one whole number in [0, 4294967295]");
    out = x;
    return std::nullopt;
  };
  while (!data_found) {
    if (pos >= text.size()) return bad("header has no DATA line");
    std::size_t end = text.find('\n', pos);
    if (end == std::string_view::npos) end = text.size();
    const std::string_view line = text.substr(pos, end - pos);
    pos = end < text.size() ? end + 1 : text.size();
    split(line, t);
    if (t.empty() || t[0].front() == '#') continue;
    const std::string_view key = t[0];
    std::optional<PcdError> e;
    if (key == "VERSION") {
      if ((e = once(kVersion, key))) return e;
      static const char* const kKnown[] = {"0.7", ".7", "0.6", ".6", "0.5", ".5"};
      bool ok = t.size() == 2;
      if (ok) {
        ok = false;
        for (const char* v : kKnown) ok = ok || t[1] == v;
      }
      if (!ok) return bad("VERSION must be 0.5, 0.6 or 0.7");
    } else if (key == "FIELDS" || key == "COLUMNS") {
      if ((e = once(kFields, "FIELDS"))) return e;
      fields.assign(t.begin() + 1, t.end());
      if (fields.empty() || fields.size() > kPcdMaxFields)
        return bad("FIELDS must name 1 to " + std::to_string(kPcdMaxFields) + " fields");
    } else if (key == "SIZE") {
      if ((e = once(kSize, key))) return e;
      sizes.assign(t.begin() + 1, t.end());
    } else if (key == "TYPE") {
      if ((e = once(kType, key))) return e;
      types.assign(t.begin() + 1, t.end());
    } else if (key == "COUNT") {
      if ((e = once(kCount, key))) return e;
      counts.assign(t.begin() + 1, t.end());
    } else if (key == "WIDTH") {
      if ((e = once(kWidth, key)) || (e = count(key, width, t))) return e;
    } else if (key == "HEIGHT") {
      if ((e = once(kHeight, key)) || (e = count(key, height, t))) return e;
    } else if (key == "POINTS") {
      if ((e = once(kPoints, key)) || (e = count(key, points, t))) return e;
    } else if (key == "VIEWPOINT") {
      if ((e = once(kViewpoint, key))) return e;
      bool ok = t.size() == 8;
      for (std::size_t i = 1; ok && i < t.size(); ++i) {
        double v = 0;
        ok = parseDouble(t[i], v) && std::isfinite(v);
      }
      if (!ok) return bad("VIEWPOINT must be 7 finite numbers (tx ty tz qw qx qy qz)");
    } else if (key == "DATA") {
      if (t.size() != 2) return bad("DATA must be ascii, binary or binary_compressed");
      if (t[1] == "ascii") {
        header.data = PcdData::kAscii;
      } else if (t[1] == "binary") {
        header.data = PcdData::kBinary;
      } else if (t[1] == "binary_compressed") {
        header.data = PcdData::kBinaryCompressed;
      } else {
        return bad("DATA must be ascii, binary or binary_compressed, got '" + shown(t[1]) + "'");
      }
      header.data_offset = pos;
      data_found = true;
    } else {
      return bad("header line '" + shown(line) + "' has no PCD key");
    }
  }

  if (fields.empty()) return bad("header has no FIELDS");
  if (sizes.size() != fields.size() || types.size() != fields.size())
    return bad("header needs SIZE and TYPE with one entry per field (" +
               std::to_string(fields.size()) + ")");
  if ((seen & kCount) && counts.size() != fields.size())
    return bad("COUNT needs one entry per field (" + std::to_string(fields.size()) + ")");
  std::size_t step = 0;
  for (std::size_t i = 0; i < fields.size(); ++i) {
    PcdField f;
    f.name = std::string(fields[i]);
    std::uint64_t size = 0, n = 1;
    if (!parseUnsigned(sizes[i], size) || (size != 1 && size != 2 && size != 4 && size != 8))
      return bad("SIZE of field '" + shown(f.name) + "' must be 1, 2, 4 or 8");
    if (types[i].size() != 1 || std::string_view("FIU").find(types[i][0]) == std::string::npos)
      return bad("TYPE of field '" + shown(f.name) + "' must be F, I or U");
    f.type = types[i][0];
    if (f.type == 'F' && size != 4 && size != 8)
      return bad("float field '" + shown(f.name) + "' must have SIZE 4 or 8");
    if (seen & kCount) {
      if (!parseUnsigned(counts[i], n) || n < 1 || n > kPcdMaxPointStep)
        return bad("COUNT of field '" + shown(f.name) + "' must be a whole number in [1, " +
                   std::to_string(kPcdMaxPointStep) + "]");
    }
    f.size = static_cast<std::size_t>(size);
    f.count = static_cast<std::size_t>(n);
    f.offset = step;
    step += f.size * f.count;
    if (step > kPcdMaxPointStep)
      return bad("a point is over " + std::to_string(kPcdMaxPointStep) + " bytes");
    header.fields.push_back(std::move(f));
  }
  header.point_step = step;
  if (!width && !points) return bad("header needs WIDTH (and HEIGHT, POINTS)");
  header.height = height.value_or(1);
  header.width = width ? *width : *points / std::max<std::uint64_t>(header.height, 1);
  header.points = header.width * header.height;
  if (points && *points != header.points)
    return bad("POINTS " + std::to_string(*points) + " is not WIDTH × HEIGHT (" +
               std::to_string(header.width) + " × " + std::to_string(header.height) + ")");
  return std::nullopt;
}

std::optional<PcdError> decodePcd(std::span<const std::uint8_t> body, PointCloud& cloud,
                                  std::size_t max_decoded_bytes) {
  cloud.points.clear();
  cloud.rings.clear();
  PcdHeader h;
  std::optional<PcdError> error = readPcdHeader(body, h);
  if (!error) {
    const Used u = findUsed(h);
    auto isFloat = [&](int f) {
      return f >= 0 && h.fields[static_cast<std::size_t>(f)].type == 'F';
    };
    if (!isFloat(u.x) || !isFloat(u.y) || !isFloat(u.z)) {
      error = bad("needs float fields x, y and z");
    } else if (h.points == 0) {
      error = bad("holds no points");
    } else {
      error = decodeBody(body, h, u, cloud, max_decoded_bytes);
    }
  }
  if (error) {
    cloud.points.clear();
    cloud.rings.clear();
  }
  return error;
}

}  // namespace terragrid
