// A small JSON value, parser and writer for the network protocol (spec/robot_protocol.md).
// RFC 8259 subset that the protocol needs: objects, arrays, strings (with \uXXXX escapes,
// BMP only), numbers (as double), true/false/null.  The parser limits nesting depth and
// throws JsonError naming the byte offset and the rule broken.
#pragma once
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace robot {

class JsonError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

class Json {
 public:
  enum class Type { kNull, kBool, kNumber, kString, kArray, kObject };
  using Array = std::vector<Json>;
  using Object = std::map<std::string, Json>;

  Json() = default;
  Json(std::nullptr_t) {}
  Json(bool b) : type_(Type::kBool), b_(b) {}
  Json(double d) : type_(Type::kNumber), d_(d) {}
  Json(int i) : type_(Type::kNumber), d_(i) {}
  Json(long i) : type_(Type::kNumber), d_(static_cast<double>(i)) {}
  Json(long long i) : type_(Type::kNumber), d_(static_cast<double>(i)) {}
  Json(unsigned long i) : type_(Type::kNumber), d_(static_cast<double>(i)) {}
  Json(unsigned long long i) : type_(Type::kNumber), d_(static_cast<double>(i)) {}
  Json(const char* s) : type_(Type::kString), s_(s) {}
  Json(std::string s) : type_(Type::kString), s_(std::move(s)) {}
  Json(Array a) : type_(Type::kArray), a_(std::move(a)) {}
  Json(Object o) : type_(Type::kObject), o_(std::move(o)) {}

  static Json parse(const std::string& text, int max_depth = 16);
  std::string dump() const;

  Type type() const { return type_; }
  bool is_null() const { return type_ == Type::kNull; }
  bool is_number() const { return type_ == Type::kNumber; }
  bool is_string() const { return type_ == Type::kString; }
  bool is_object() const { return type_ == Type::kObject; }
  bool is_array() const { return type_ == Type::kArray; }
  bool is_bool() const { return type_ == Type::kBool; }
  double number() const { return d_; }
  bool boolean() const { return b_; }
  const std::string& str() const { return s_; }
  const Array& array() const { return a_; }
  Array& array() { return a_; }
  const Object& object() const { return o_; }
  Object& object() { return o_; }
  /// Object member or nullptr.
  const Json* find(const std::string& key) const;
  Json& operator[](const std::string& key) {
    type_ = Type::kObject;
    return o_[key];
  }
  void push_back(Json v) {
    type_ = Type::kArray;
    a_.push_back(std::move(v));
  }

 private:
  void dump_to(std::string& out) const;
  Type type_ = Type::kNull;
  bool b_ = false;
  double d_ = 0;
  std::string s_;
  Array a_;
  Object o_;
};

}  // namespace robot
