#include "robot/json.hpp"

#include <cmath>
#include <cstdio>
#include <cstdlib>

namespace robot {

namespace {
struct Parser {
  const std::string& s;
  std::size_t i = 0;
  int max_depth;

  [[noreturn]] void fail(const std::string& what) const {
    throw JsonError("JSON at byte " + std::to_string(i) + ": " + what);
  }
  void ws() {
    while (i < s.size() && (s[i] == ' ' || s[i] == '\t' || s[i] == '\n' || s[i] == '\r')) ++i;
  }
  bool lit(const char* w) {
    std::size_t n = 0;
    while (w[n]) ++n;
    if (s.compare(i, n, w) == 0) {
      i += n;
      return true;
    }
    return false;
  }
  static void utf8(std::string& out, unsigned cp) {
    if (cp < 0x80) out += static_cast<char>(cp);
    else if (cp < 0x800) {
      out += static_cast<char>(0xC0 | (cp >> 6));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    } else {
      out += static_cast<char>(0xE0 | (cp >> 12));
      out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    }
  }
  std::string string() {
    ++i;  // opening quote
    std::string out;
    while (true) {
      if (i >= s.size()) fail("unterminated string");
      const unsigned char c = static_cast<unsigned char>(s[i++]);
      if (c == '"') return out;
      if (c < 0x20) fail("control character in string");
      if (c >= 0x80) {  // must be well-formed UTF-8 (replies echo strings back)
        const int n = (c >= 0xC2 && c <= 0xDF) ? 1 : (c >= 0xE0 && c <= 0xEF) ? 2 : (c >= 0xF0 && c <= 0xF4) ? 3 : -1;
        if (n < 0 || i + static_cast<std::size_t>(n) > s.size()) fail("invalid UTF-8 in string");
        out += static_cast<char>(c);
        for (int k = 0; k < n; ++k) {
          const unsigned char d = static_cast<unsigned char>(s[i++]);
          if ((d & 0xC0) != 0x80) fail("invalid UTF-8 in string");
          out += static_cast<char>(d);
        }
        continue;
      }
      if (c != '\\') {
        out += static_cast<char>(c);
        continue;
      }
      if (i >= s.size()) fail("unterminated escape");
      const char e = s[i++];
      switch (e) {
        case '"': out += '"'; break;
        case '\\': out += '\\'; break;
        case '/': out += '/'; break;
        case 'b': out += '\b'; break;
        case 'f': out += '\f'; break;
        case 'n': out += '\n'; break;
        case 'r': out += '\r'; break;
        case 't': out += '\t'; break;
        case 'u': {
          if (i + 4 > s.size()) fail("short \\u escape");
          unsigned cp = 0;
          for (int k = 0; k < 4; ++k) {
            const char h = s[i++];
            cp <<= 4;
            if (h >= '0' && h <= '9') cp |= static_cast<unsigned>(h - '0');
            else if (h >= 'a' && h <= 'f') cp |= static_cast<unsigned>(h - 'a' + 10);
            else if (h >= 'A' && h <= 'F') cp |= static_cast<unsigned>(h - 'A' + 10);
            else fail("bad hex digit in \\u escape");
          }
          utf8(out, cp);
          break;
        }
        default: fail(std::string("bad escape \\") + e);
      }
    }
  }
  Json value(int depth) {
    if (depth > max_depth) fail("nesting deeper than " + std::to_string(max_depth));
    ws();
    if (i >= s.size()) fail("unexpected end of input");
    const char c = s[i];
    if (c == '{') {
      ++i;
      Json::Object o;
      ws();
      if (i < s.size() && s[i] == '}') {
        ++i;
        return Json(std::move(o));
      }
      while (true) {
        ws();
        if (i >= s.size() || s[i] != '"') fail("object key must be a string");
        std::string k = string();
        ws();
        if (i >= s.size() || s[i] != ':') fail("expected ':' after object key");
        ++i;
        o[k] = value(depth + 1);
        ws();
        if (i < s.size() && s[i] == ',') {
          ++i;
          continue;
        }
        if (i < s.size() && s[i] == '}') {
          ++i;
          return Json(std::move(o));
        }
        fail("expected ',' or '}' in object");
      }
    }
    if (c == '[') {
      ++i;
      Json::Array a;
      ws();
      if (i < s.size() && s[i] == ']') {
        ++i;
        return Json(std::move(a));
      }
      while (true) {
        a.push_back(value(depth + 1));
        ws();
        if (i < s.size() && s[i] == ',') {
          ++i;
          continue;
        }
        if (i < s.size() && s[i] == ']') {
          ++i;
          return Json(std::move(a));
        }
        fail("expected ',' or ']' in array");
      }
    }
    if (c == '"') return Json(string());
    if (lit("true")) return Json(true);
    if (lit("false")) return Json(false);
    if (lit("null")) return Json(nullptr);
    if (c == '-' || (c >= '0' && c <= '9')) {
      const char* b = s.c_str() + i;
      char* e = nullptr;
      const double d = std::strtod(b, &e);
      if (e == b || !std::isfinite(d)) fail("bad number");
      i += static_cast<std::size_t>(e - b);
      return Json(d);
    }
    if (static_cast<unsigned char>(c) < 0x20 || static_cast<unsigned char>(c) >= 0x7F) {
      char b[48];
      std::snprintf(b, sizeof b, "unexpected byte 0x%02X", static_cast<unsigned char>(c));
      fail(b);
    }
    fail(std::string("unexpected character '") + c + "'");
  }
};

void dump_string(const std::string& v, std::string& out) {
  out += '"';
  for (const char ch : v) {
    const unsigned char c = static_cast<unsigned char>(ch);
    if (c == '"') out += "\\\"";
    else if (c == '\\') out += "\\\\";
    else if (c == '\n') out += "\\n";
    else if (c < 0x20) {
      char b[8];
      std::snprintf(b, sizeof b, "\\u%04x", c);
      out += b;
    } else out += ch;
  }
  out += '"';
}
}  // namespace

Json Json::parse(const std::string& text, int max_depth) {
  Parser p{text, 0, max_depth};
  Json v = p.value(0);
  p.ws();
  if (p.i != text.size()) p.fail("trailing characters after the value");
  return v;
}

const Json* Json::find(const std::string& key) const {
  if (type_ != Type::kObject) return nullptr;
  const auto it = o_.find(key);
  return it == o_.end() ? nullptr : &it->second;
}

void Json::dump_to(std::string& out) const {
  switch (type_) {
    case Type::kNull: out += "null"; break;
    case Type::kBool: out += b_ ? "true" : "false"; break;
    case Type::kNumber: {
      if (!std::isfinite(d_)) {
        out += "null";  // JSON has no inf/NaN; the protocol documents null for them
        break;
      }
      char b[32];
      if (d_ == std::floor(d_) && std::fabs(d_) < 1e15) std::snprintf(b, sizeof b, "%.0f", d_);
      else std::snprintf(b, sizeof b, "%.12g", d_);
      out += b;
      break;
    }
    case Type::kString: dump_string(s_, out); break;
    case Type::kArray: {
      out += '[';
      for (std::size_t k = 0; k < a_.size(); ++k) {
        if (k) out += ',';
        a_[k].dump_to(out);
      }
      out += ']';
      break;
    }
    case Type::kObject: {
      out += '{';
      bool first = true;
      for (const auto& kv : o_) {
        if (!first) out += ',';
        first = false;
        dump_string(kv.first, out);
        out += ':';
        kv.second.dump_to(out);
      }
      out += '}';
      break;
    }
  }
}

std::string Json::dump() const {
  std::string out;
  dump_to(out);
  return out;
}

}  // namespace robot
