// JSON of the network protocol (spec/robot_protocol.md) on nlohmann/json (Debian
// nlohmann-json3-dev, header-only).  What the protocol adds to the library lives here, in one
// place: a nesting limit on what a client sends, one-line error texts that name the byte offset,
// the replace-invalid-UTF-8 rule when dumping (an error text may quote a client's bytes), and a
// few typed accessors that return nullptr instead of throwing.
#pragma once
#include <cstddef>
#include <stdexcept>
#include <string>

#include <nlohmann/json.hpp>

namespace robot {

using Json = nlohmann::json;

class JsonError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// Parses one JSON text; throws JsonError ("JSON at byte N: rule") on any syntax error, number
/// overflow (JSON has no infinity), invalid UTF-8 or nesting deeper than max_depth.
Json parse_json(const std::string& text, int max_depth = 16);

/// Compact dump (no spaces, keys sorted, non-finite numbers as null, invalid UTF-8 replaced by
/// U+FFFD): the bytes of a frame's payload.
std::string dump_json(const Json& j);

/// Member `key` of an object, or nullptr (also when `j` is not an object).
inline const Json* member(const Json& j, const char* key) {
  if (!j.is_object()) return nullptr;
  const auto it = j.find(key);
  return it == j.end() ? nullptr : &*it;
}

}  // namespace robot
