#include "robot/json.hpp"

namespace robot {

namespace {
struct TooDeep {};

// "[json.exception.parse_error.101] parse error at line 1, column 3: syntax error ..." ->
// "syntax error ...": the byte offset is given separately, the library's tag is noise.
std::string rule_of(const char* what) {
  std::string s = what;
  const std::size_t tag = s.find("] ");
  if (tag != std::string::npos) s = s.substr(tag + 2);
  const std::size_t col = s.find(", column ");
  if (col != std::string::npos) {
    const std::size_t colon = s.find(": ", col);
    if (colon != std::string::npos) s = s.substr(colon + 2);
  }
  if (s.size() > 200) s = s.substr(0, 200) + "...";  // the token quoted may be long
  return s;
}
}  // namespace

Json parse_json(const std::string& text, int max_depth) {
  try {
    return Json::parse(text, [max_depth](int depth, Json::parse_event_t ev, Json&) {
      if ((ev == Json::parse_event_t::object_start || ev == Json::parse_event_t::array_start) &&
          depth >= max_depth)
        throw TooDeep{};
      return true;
    });
  } catch (const TooDeep&) {
    throw JsonError("JSON: nesting deeper than " + std::to_string(max_depth));
  } catch (const Json::parse_error& e) {
    throw JsonError("JSON at byte " + std::to_string(e.byte) + ": " + rule_of(e.what()));
  } catch (const Json::exception& e) {  // out_of_range.406: number overflow (1e999)
    throw JsonError("JSON: " + rule_of(e.what()));
  }
}

std::string dump_json(const Json& j) { return j.dump(-1, ' ', false, Json::error_handler_t::replace); }

}  // namespace robot
