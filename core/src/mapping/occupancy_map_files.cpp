#include "terragrid/occupancy_map_files.hpp"

#include <charconv>

namespace terragrid {
namespace {

// The shortest text that reads back as `v`.
std::string shortest(double v) {
  char buf[32];
  return std::string(buf, std::to_chars(buf, buf + sizeof(buf), v).ptr);
}

}  // namespace

std::string occupancyPgm(const OccupancyRaster& map) {
  const RasterGrid& g = map.grid;
  std::string out = "P5\n# terragrid occupancy, " + shortest(g.spacing) + " m/pixel\n" +
                    std::to_string(g.columns) + " " + std::to_string(g.rows) + "\n255\n";
  const std::size_t header = out.size();
  out.resize(header + g.size(), static_cast<char>(kPgmUnknown));
  for (std::size_t k = 0; k < g.size() && k < map.cells.size(); ++k) {
    unsigned char v = kPgmUnknown;
    if (map.cells[k] == CellOccupancy::kOccupied) v = kPgmOccupied;
    if (map.cells[k] == CellOccupancy::kFree) v = kPgmFree;
    out[header + k] = static_cast<char>(v);
  }
  return out;
}

std::string occupancyYaml(const OccupancyRaster& map, const std::string& image_name) {
  const RasterGrid& g = map.grid;
  return "image: " + image_name +
         "\n"
         "mode: trinary\n"
         "resolution: " +
         shortest(g.spacing) + "\norigin: [" + shortest(g.west) + ", " + shortest(g.south()) +
         ", 0.0]\n"
         "negate: 0\n"
         "occupied_thresh: 0.65\n"
         "free_thresh: 0.196\n";
}

}  // namespace terragrid
