// A small JSON value with a strict parser and a writer, for the files of INTERFACES.md
// (objects.json, tasks.json, the CLI's --json outputs). Parsing errors name the source
// and the byte offset; nesting depth and sizes are bounded.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

namespace changedet {

class Json {
 public:
  enum class Type { Null, Bool, Number, String, Array, Object };
  using Array = std::vector<Json>;
  using Object = std::vector<std::pair<std::string, Json>>;  // keeps insertion order

  Json() = default;
  Json(std::nullptr_t) {}
  Json(bool b) : type_(Type::Bool), bool_(b) {}
  Json(int v) : type_(Type::Number), num_(v) {}
  Json(long v) : type_(Type::Number), num_(static_cast<double>(v)) {}
  Json(long long v) : type_(Type::Number), num_(static_cast<double>(v)) {}
  Json(unsigned v) : type_(Type::Number), num_(v) {}
  Json(unsigned long v) : type_(Type::Number), num_(static_cast<double>(v)) {}
  Json(unsigned long long v) : type_(Type::Number), num_(static_cast<double>(v)) {}
  Json(double v) : type_(Type::Number), num_(v) {}
  Json(float v) : type_(Type::Number), num_(v) {}
  Json(const char* s) : type_(Type::String), str_(s) {}
  Json(std::string s) : type_(Type::String), str_(std::move(s)) {}
  Json(Array a) : type_(Type::Array), arr_(std::move(a)) {}
  template <typename T>
  Json(const std::vector<T>& v) : type_(Type::Array) {
    for (const auto& x : v) arr_.emplace_back(x);
  }

  static Json array() { return Json(Array{}); }
  static Json object() {
    Json j;
    j.type_ = Type::Object;
    return j;
  }
  /// Parses text; `source` names it in errors (std::runtime_error subclass IoError).
  static Json parse(const std::string& text, const std::string& source = "JSON");
  static Json parse_file(const std::string& path);

  Type type() const { return type_; }
  bool is_null() const { return type_ == Type::Null; }
  bool is_bool() const { return type_ == Type::Bool; }
  bool is_number() const { return type_ == Type::Number; }
  bool is_string() const { return type_ == Type::String; }
  bool is_array() const { return type_ == Type::Array; }
  bool is_object() const { return type_ == Type::Object; }

  // Typed access; throws std::invalid_argument on the wrong type.
  bool as_bool() const;
  double as_number() const;
  /// An integer; throws unless the number is integral and in range.
  long long as_int() const;
  const std::string& as_string() const;
  const Array& as_array() const;
  Array& as_array();
  const Object& as_object() const;

  // Object access.
  bool contains(const std::string& key) const;
  /// Throws std::invalid_argument naming the key when absent.
  const Json& at(const std::string& key) const;
  /// Inserts (or replaces) and returns the value at key; turns null into an object.
  Json& operator[](const std::string& key);
  // Array access.
  const Json& at(std::size_t i) const;
  void push_back(Json v);
  std::size_t size() const;

  /// Serializes; indent < 0 gives one line. Non-finite numbers are written as null.
  std::string dump(int indent = -1) const;
  /// Writes to a file atomically ("-" = stdout).
  void write_file(const std::string& path, int indent = 2) const;

 private:
  void dump_to(std::string& out, int indent, int level) const;
  Type type_ = Type::Null;
  bool bool_ = false;
  double num_ = 0;
  std::string str_;
  Array arr_;
  Object obj_;
};

}  // namespace changedet
