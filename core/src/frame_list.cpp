#include "terragrid/frame_list.hpp"

#include <cctype>
#include <stdexcept>

namespace terragrid {

namespace {
int parseNumber(const std::string& text, const std::string& item) {
  if (text.empty() || text.size() > 9)
    throw std::invalid_argument("bad scan number in '" + item + "'");
  for (char ch : text) {
    if (!std::isdigit(static_cast<unsigned char>(ch))) {
      throw std::invalid_argument("bad scan number in '" + item + "'");
    }
  }
  return std::stoi(text);
}
}  // namespace

std::vector<int> parseFrameList(const std::string& text) {
  std::vector<int> frames;
  std::size_t start = 0;
  while (start <= text.size()) {
    const std::size_t comma = text.find(',', start);
    const std::string item =
        text.substr(start, comma == std::string::npos ? std::string::npos : comma - start);
    if (item.empty()) throw std::invalid_argument("empty item in scan list '" + text + "'");
    const std::size_t dash = item.find('-');
    if (dash == std::string::npos) {
      frames.push_back(parseNumber(item, item));
    } else {
      const int from = parseNumber(item.substr(0, dash), item);
      const int to = parseNumber(item.substr(dash + 1), item);
      const int step = from <= to ? 1 : -1;
      for (int f = from;; f += step) {
        frames.push_back(f);
        if (f == to) break;
      }
    }
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return frames;
}

}  // namespace terragrid
