#pragma once
// The occupancy grid as ROS map_server / Nav2 map_server load it: a binary PGM image (P5, 8 bit)
// and a YAML file of its metadata.
//
// Image: row 0 is the north edge; trinary values as map_saver writes them: occupied 0 (black),
// free 254 (white), unknown 205 (grey). YAML: image (the PGM's file name, relative to the YAML),
// mode trinary, resolution (m per pixel), origin [x, y, yaw] of the lower-left corner of the
// image in the map frame, negate 0, occupied_thresh 0.65, free_thresh 0.196. With negate 0 a
// pixel's occupancy probability is p = (255 − value) / 255: occupied 1.0 > 0.65, free 0.004 <
// 0.196, unknown 0.196 between the two in both loaders (ROS 1 compares p < free_thresh).
#include <string>

#include "terragrid/occupancy_grid.hpp"

namespace terragrid {

inline constexpr unsigned char kPgmOccupied = 0;
inline constexpr unsigned char kPgmFree = 254;
inline constexpr unsigned char kPgmUnknown = 205;

std::string occupancyPgm(const OccupancyRaster& map);
std::string occupancyYaml(const OccupancyRaster& map, const std::string& image_name);

}  // namespace terragrid
