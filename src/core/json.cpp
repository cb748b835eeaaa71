#include "changedet/core/json.hpp"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <sstream>

#include "changedet/core/check.hpp"
#include "changedet/core/map_file.hpp"

namespace changedet {
namespace {

constexpr int kMaxDepth = 256;

class Parser {
 public:
  Parser(const std::string& s, const std::string& src) : s_(s), src_(src) {}

  Json parse_document() {
    Json v = value(0);
    ws();
    if (i_ != s_.size()) fail("trailing characters after the JSON value");
    return v;
  }

 private:
  [[noreturn]] void fail(const std::string& what) const {
    throw IoError(src_ + ": invalid JSON at byte " + std::to_string(i_) + ": " + what);
  }
  void ws() {
    while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\t' || s_[i_] == '\n' || s_[i_] == '\r')) ++i_;
  }
  bool eat(char c) {
    ws();
    if (i_ < s_.size() && s_[i_] == c) {
      ++i_;
      return true;
    }
    return false;
  }
  void expect(char c) {
    if (!eat(c)) fail(std::string("expected '") + c + "'");
  }
  bool literal(const char* w) {
    const std::size_t n = std::char_traits<char>::length(w);
    if (s_.compare(i_, n, w) == 0) {
      i_ += n;
      return true;
    }
    return false;
  }

  Json value(int depth) {
    if (depth > kMaxDepth) fail("nesting deeper than 256");
    ws();
    if (i_ >= s_.size()) fail("unexpected end of input");
    const char c = s_[i_];
    if (c == '{') return object(depth);
    if (c == '[') return array(depth);
    if (c == '"') return Json(string());
    if (literal("true")) return Json(true);
    if (literal("false")) return Json(false);
    if (literal("null")) return Json();
    if (c == '-' || (c >= '0' && c <= '9')) return number();
    fail(std::string("unexpected character '") + c + "'");
  }

  Json object(int depth) {
    ++i_;
    Json o = Json::object();
    if (eat('}')) return o;
    do {
      ws();
      if (i_ >= s_.size() || s_[i_] != '"') fail("expected a string key");
      std::string k = string();
      expect(':');
      o[k] = value(depth + 1);
    } while (eat(','));
    expect('}');
    return o;
  }

  Json array(int depth) {
    ++i_;
    Json a = Json::array();
    if (eat(']')) return a;
    do {
      a.push_back(value(depth + 1));
    } while (eat(','));
    expect(']');
    return a;
  }

  static void utf8(std::string& out, unsigned cp) {
    if (cp < 0x80) {
      out += static_cast<char>(cp);
    } else if (cp < 0x800) {
      out += static_cast<char>(0xC0 | (cp >> 6));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    } else if (cp < 0x10000) {
      out += static_cast<char>(0xE0 | (cp >> 12));
      out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    } else {
      out += static_cast<char>(0xF0 | (cp >> 18));
      out += static_cast<char>(0x80 | ((cp >> 12) & 0x3F));
      out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
      out += static_cast<char>(0x80 | (cp & 0x3F));
    }
  }

  unsigned hex4() {
    if (i_ + 4 > s_.size()) fail("truncated \\u escape");
    unsigned v = 0;
    for (int k = 0; k < 4; ++k) {
      const char h = s_[i_++];
      v <<= 4;
      if (h >= '0' && h <= '9') v |= unsigned(h - '0');
      else if (h >= 'a' && h <= 'f') v |= unsigned(h - 'a' + 10);
      else if (h >= 'A' && h <= 'F') v |= unsigned(h - 'A' + 10);
      else fail("bad hex digit in \\u escape");
    }
    return v;
  }

  std::string string() {
    ++i_;  // opening quote
    std::string out;
    while (true) {
      if (i_ >= s_.size()) fail("unterminated string");
      const char c = s_[i_++];
      if (c == '"') return out;
      if (static_cast<unsigned char>(c) < 0x20) fail("control character in string");
      if (c != '\\') {
        out += c;
        continue;
      }
      if (i_ >= s_.size()) fail("unterminated escape");
      const char e = s_[i_++];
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
          unsigned cp = hex4();
          if (cp >= 0xD800 && cp < 0xDC00) {
            if (i_ + 2 <= s_.size() && s_[i_] == '\\' && s_[i_ + 1] == 'u') {
              i_ += 2;
              const unsigned lo = hex4();
              if (lo < 0xDC00 || lo >= 0xE000) fail("bad surrogate pair");
              cp = 0x10000 + ((cp - 0xD800) << 10) + (lo - 0xDC00);
            } else {
              fail("lone surrogate");
            }
          } else if (cp >= 0xDC00 && cp < 0xE000) {
            fail("lone surrogate");
          }
          utf8(out, cp);
          break;
        }
        default: fail("bad escape");
      }
    }
  }

  Json number() {
    const std::size_t start = i_;
    if (s_[i_] == '-') ++i_;
    const auto digits = [&] {
      const std::size_t b = i_;
      while (i_ < s_.size() && s_[i_] >= '0' && s_[i_] <= '9') ++i_;
      return i_ - b;
    };
    if (i_ < s_.size() && s_[i_] == '0') {
      ++i_;
    } else if (digits() == 0) {
      fail("bad number");
    }
    if (i_ < s_.size() && s_[i_] == '.') {
      ++i_;
      if (digits() == 0) fail("bad fraction");
    }
    if (i_ < s_.size() && (s_[i_] == 'e' || s_[i_] == 'E')) {
      ++i_;
      if (i_ < s_.size() && (s_[i_] == '+' || s_[i_] == '-')) ++i_;
      if (digits() == 0) fail("bad exponent");
    }
    const std::string tok = s_.substr(start, i_ - start);
    const double v = std::strtod(tok.c_str(), nullptr);
    if (!std::isfinite(v)) fail("number out of range");
    return Json(v);
  }

  const std::string& s_;
  const std::string& src_;
  std::size_t i_ = 0;
};

void escape(std::string& out, const std::string& s) {
  out += '"';
  for (unsigned char c : s) {
    switch (c) {
      case '"': out += "\\\""; break;
      case '\\': out += "\\\\"; break;
      case '\n': out += "\\n"; break;
      case '\r': out += "\\r"; break;
      case '\t': out += "\\t"; break;
      default:
        if (c < 0x20) {
          char buf[8];
          std::snprintf(buf, sizeof buf, "\\u%04x", c);
          out += buf;
        } else {
          out += static_cast<char>(c);
        }
    }
  }
  out += '"';
}

const char* type_name(Json::Type t) {
  switch (t) {
    case Json::Type::Null: return "null";
    case Json::Type::Bool: return "bool";
    case Json::Type::Number: return "number";
    case Json::Type::String: return "string";
    case Json::Type::Array: return "array";
    case Json::Type::Object: return "object";
  }
  return "?";
}

}  // namespace

Json Json::parse(const std::string& text, const std::string& source) {
  return Parser(text, source).parse_document();
}

Json Json::parse_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  CHANGEDET_IO_CHECK(in, path << ": cannot open JSON file");
  std::ostringstream ss;
  ss << in.rdbuf();
  return parse(ss.str(), path);
}

#define CHANGEDET_JSON_TYPE(T, want)                                                                \
  CHANGEDET_CHECK(type_ == T, "JSON: expected " << (want) << ", found " << type_name(type_))

bool Json::as_bool() const {
  CHANGEDET_JSON_TYPE(Type::Bool, "bool");
  return bool_;
}
double Json::as_number() const {
  CHANGEDET_JSON_TYPE(Type::Number, "number");
  return num_;
}
long long Json::as_int() const {
  CHANGEDET_JSON_TYPE(Type::Number, "number");
  CHANGEDET_CHECK(std::floor(num_) == num_ && std::fabs(num_) < 9e15, "JSON: expected an integer, found " << num_);
  return static_cast<long long>(num_);
}
const std::string& Json::as_string() const {
  CHANGEDET_JSON_TYPE(Type::String, "string");
  return str_;
}
const Json::Array& Json::as_array() const {
  CHANGEDET_JSON_TYPE(Type::Array, "array");
  return arr_;
}
Json::Array& Json::as_array() {
  CHANGEDET_JSON_TYPE(Type::Array, "array");
  return arr_;
}
const Json::Object& Json::as_object() const {
  CHANGEDET_JSON_TYPE(Type::Object, "object");
  return obj_;
}

bool Json::contains(const std::string& key) const {
  if (type_ != Type::Object) return false;
  for (const auto& kv : obj_)
    if (kv.first == key) return true;
  return false;
}

const Json& Json::at(const std::string& key) const {
  CHANGEDET_JSON_TYPE(Type::Object, "object");
  for (const auto& kv : obj_)
    if (kv.first == key) return kv.second;
  throw std::invalid_argument("JSON: missing key '" + key + "'");
}

Json& Json::operator[](const std::string& key) {
  if (type_ == Type::Null) type_ = Type::Object;
  CHANGEDET_JSON_TYPE(Type::Object, "object");
  for (auto& kv : obj_)
    if (kv.first == key) return kv.second;
  obj_.emplace_back(key, Json());
  return obj_.back().second;
}

const Json& Json::at(std::size_t i) const {
  CHANGEDET_JSON_TYPE(Type::Array, "array");
  CHANGEDET_CHECK(i < arr_.size(), "JSON: index " << i << " out of range (size " << arr_.size() << ")");
  return arr_[i];
}

void Json::push_back(Json v) {
  if (type_ == Type::Null) type_ = Type::Array;
  CHANGEDET_JSON_TYPE(Type::Array, "array");
  arr_.push_back(std::move(v));
}

std::size_t Json::size() const {
  if (type_ == Type::Array) return arr_.size();
  if (type_ == Type::Object) return obj_.size();
  return 0;
}

void Json::dump_to(std::string& out, int indent, int level) const {
  const auto newline = [&](int l) {
    if (indent < 0) return;
    out += '\n';
    out.append(static_cast<std::size_t>(indent * l), ' ');
  };
  switch (type_) {
    case Type::Null: out += "null"; break;
    case Type::Bool: out += bool_ ? "true" : "false"; break;
    case Type::Number: {
      if (!std::isfinite(num_)) {
        out += "null";
      } else if (std::floor(num_) == num_ && std::fabs(num_) < 1e15) {
        out += std::to_string(static_cast<long long>(num_));
      } else {
        // The shortest of 15, 16 or 17 significant digits that reads back exactly, so
        // that files we write (tasks.json, poses) parse to the very numbers we held.
        char buf[32];
        for (int digits = 15; digits <= 17; ++digits) {
          std::snprintf(buf, sizeof buf, "%.*g", digits, num_);
          if (std::strtod(buf, nullptr) == num_) break;
        }
        out += buf;
      }
      break;
    }
    case Type::String: escape(out, str_); break;
    case Type::Array: {
      out += '[';
      // Short arrays of numbers stay on one line (poses, boxes).
      bool flat = arr_.size() <= 16;
      for (const auto& v : arr_) flat = flat && v.type_ == Type::Number;
      for (std::size_t k = 0; k < arr_.size(); ++k) {
        if (k) out += flat && indent >= 0 ? ", " : ",";
        if (!flat) newline(level + 1);
        arr_[k].dump_to(out, indent, level + 1);
      }
      if (!flat && !arr_.empty()) newline(level);
      out += ']';
      break;
    }
    case Type::Object: {
      out += '{';
      for (std::size_t k = 0; k < obj_.size(); ++k) {
        if (k) out += ',';
        newline(level + 1);
        escape(out, obj_[k].first);
        out += indent >= 0 ? ": " : ":";
        obj_[k].second.dump_to(out, indent, level + 1);
      }
      if (!obj_.empty()) newline(level);
      out += '}';
      break;
    }
  }
}

std::string Json::dump(int indent) const {
  std::string out;
  dump_to(out, indent, 0);
  return out;
}

void Json::write_file(const std::string& path, int indent) const {
  const std::string s = dump(indent) + "\n";
  if (path == "-") {
    std::cout << s << std::flush;
    return;
  }
  write_file_atomically(path, s.data(), s.size());
}

}  // namespace changedet
