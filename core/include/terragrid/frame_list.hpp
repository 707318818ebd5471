#pragma once
// Scan lists of the command lines: "0-2", "9-3,2-0" (ranges may run down), "5,7,9".
#include <string>
#include <vector>

namespace terragrid {

// Parses a comma list of scan numbers and ranges, in the order written. Throws
// std::invalid_argument naming the bad item.
std::vector<int> parseFrameList(const std::string& text);

}  // namespace terragrid
