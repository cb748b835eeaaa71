// Little-endian byte writer/reader for map-file sections. The reader checks every
// read against the section's length and every count against what the remaining
// bytes can hold, so a corrupt section raises IoError instead of allocating wildly.
#pragma once

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <string>
#include <type_traits>
#include <vector>

#include <opencv2/core.hpp>

#include "changedet/core/check.hpp"

namespace changedet {

class ByteWriter {
 public:
  template <typename T>
  void put(T v) {
    static_assert(std::is_arithmetic<T>::value, "arithmetic types only");
    std::uint8_t b[sizeof(T)];
    std::memcpy(b, &v, sizeof(T));
    // Stored little-endian whatever the host.
    if (!host_is_little_endian()) std::reverse(b, b + sizeof(T));
    bytes_.insert(bytes_.end(), b, b + sizeof(T));
  }
  void put_u8(std::uint8_t v) { bytes_.push_back(v); }
  void put_u16(std::uint16_t v) { put(v); }
  void put_u32(std::uint32_t v) { put(v); }
  void put_u64(std::uint64_t v) { put(v); }
  void put_i32(std::int32_t v) { put(v); }
  void put_f32(float v) { put(v); }
  void put_f64(double v) { put(v); }
  void put_string(const std::string& s) {
    put_u64(s.size());
    bytes_.insert(bytes_.end(), s.begin(), s.end());
  }
  void put_bytes(const void* p, std::size_t n) {
    const auto* b = static_cast<const std::uint8_t*>(p);
    bytes_.insert(bytes_.end(), b, b + n);
  }
  template <typename T>
  void put_vector(const std::vector<T>& v) {
    put_u64(v.size());
    for (const T& x : v) put(x);
  }
  /// A 2-D cv::Mat of any depth and channels: rows, cols, type, then raw LE elements.
  void put_mat(const cv::Mat& m);

  std::vector<std::uint8_t>& bytes() { return bytes_; }
  std::vector<std::uint8_t> take() { return std::move(bytes_); }
  std::size_t size() const { return bytes_.size(); }

  static bool host_is_little_endian() {
    const std::uint16_t one = 1;
    std::uint8_t b;
    std::memcpy(&b, &one, 1);
    return b == 1;
  }

 private:
  std::vector<std::uint8_t> bytes_;
};

class ByteReader {
 public:
  /// `context` names what is being read ("map.bin: section 'bolcf.index'") in errors.
  ByteReader(const std::uint8_t* data, std::size_t size, std::string context)
      : data_(data), size_(size), context_(std::move(context)) {}
  ByteReader(const std::vector<std::uint8_t>& v, std::string context)
      : ByteReader(v.data(), v.size(), std::move(context)) {}

  template <typename T>
  T get() {
    static_assert(std::is_arithmetic<T>::value, "arithmetic types only");
    need(sizeof(T), "value");
    std::uint8_t b[sizeof(T)];
    std::memcpy(b, data_ + pos_, sizeof(T));
    if (!ByteWriter::host_is_little_endian()) std::reverse(b, b + sizeof(T));
    pos_ += sizeof(T);
    T v;
    std::memcpy(&v, b, sizeof(T));
    return v;
  }
  std::uint8_t get_u8() { return get<std::uint8_t>(); }
  std::uint16_t get_u16() { return get<std::uint16_t>(); }
  std::uint32_t get_u32() { return get<std::uint32_t>(); }
  std::uint64_t get_u64() { return get<std::uint64_t>(); }
  std::int32_t get_i32() { return get<std::int32_t>(); }
  float get_f32() { return get<float>(); }
  double get_f64() { return get<double>(); }
  /// A section's u32 layout number, which must be `supported` (this build's); otherwise an
  /// IoError naming `what` and saying whether a newer changedet wrote it.
  std::uint32_t get_layout(std::uint32_t supported, const char* what) {
    const std::uint32_t layout = get_u32();
    CHANGEDET_IO_CHECK(layout == supported, context_ << ": " << what << " layout " << layout
                                                     << (layout > supported ? " (a newer changedet wrote it)" : "")
                                                     << "; this build reads layout " << supported);
    return layout;
  }
  /// A count of elements of `elem_size` bytes each, bounded by the bytes left.
  std::size_t get_count(std::size_t elem_size, const char* what) {
    const std::uint64_t n = get_u64();
    CHANGEDET_IO_CHECK(elem_size == 0 || n <= remaining() / elem_size,
                       context_ << ": " << what << " count " << n << " exceeds the "
                                << remaining() << " bytes left (corrupt or truncated)");
    return static_cast<std::size_t>(n);
  }
  std::string get_string() {
    const std::size_t n = get_count(1, "string length");
    std::string s(reinterpret_cast<const char*>(data_ + pos_), n);
    pos_ += n;
    return s;
  }
  void get_bytes(void* out, std::size_t n) {
    need(n, "bytes");
    std::memcpy(out, data_ + pos_, n);
    pos_ += n;
  }
  /// The next n bytes in place (no copy), valid as long as the underlying data.
  const std::uint8_t* get_span(std::size_t n) {
    need(n, "bytes");
    const std::uint8_t* p = data_ + pos_;
    pos_ += n;
    return p;
  }
  template <typename T>
  std::vector<T> get_vector() {
    const std::size_t n = get_count(sizeof(T), "vector");
    std::vector<T> v(n);
    for (auto& x : v) x = get<T>();
    return v;
  }
  cv::Mat get_mat();

  std::size_t position() const { return pos_; }
  std::size_t remaining() const { return size_ - pos_; }
  bool at_end() const { return pos_ == size_; }
  const std::string& context() const { return context_; }
  /// Throws unless every byte was consumed (catches layout mismatches).
  void expect_end() const {
    CHANGEDET_IO_CHECK(at_end(), context_ << ": " << remaining() << " unexpected trailing bytes");
  }

 private:
  void need(std::size_t n, const char* what) const {
    CHANGEDET_IO_CHECK(n <= remaining(), context_ << ": truncated while reading " << what
                                                  << " (" << n << " bytes needed, "
                                                  << remaining() << " left)");
  }
  const std::uint8_t* data_;
  std::size_t size_;
  std::size_t pos_ = 0;
  std::string context_;
};

}  // namespace changedet
