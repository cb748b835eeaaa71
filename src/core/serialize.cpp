#include "changedet/core/serialize.hpp"

namespace changedet {

void ByteWriter::put_mat(const cv::Mat& m) {
  CHANGEDET_CHECK(m.dims <= 2, "ByteWriter::put_mat: only 2-D matrices, got " << m.dims << " dims");
  put_i32(m.rows);
  put_i32(m.cols);
  put_i32(m.type());
  if (m.empty()) return;
  const cv::Mat c = m.isContinuous() ? m : m.clone();
  const std::size_t esz1 = c.elemSize1();
  const std::size_t n = c.total() * c.channels();
  const auto* p = c.ptr<std::uint8_t>();
  if (host_is_little_endian() || esz1 == 1) {
    put_bytes(p, n * esz1);
  } else {
    for (std::size_t i = 0; i < n; ++i) {
      std::uint8_t b[8];
      std::memcpy(b, p + i * esz1, esz1);
      std::reverse(b, b + esz1);
      put_bytes(b, esz1);
    }
  }
}

cv::Mat ByteReader::get_mat() {
  const int rows = get_i32();
  const int cols = get_i32();
  const int type = get_i32();
  CHANGEDET_IO_CHECK(rows >= 0 && cols >= 0, context_ << ": matrix with negative size " << rows
                                                      << "x" << cols);
  const int depth = CV_MAT_DEPTH(type);
  const int cn = CV_MAT_CN(type);
  CHANGEDET_IO_CHECK(type >= 0 && depth <= CV_64F && cn >= 1 && cn <= 4 && type == CV_MAKETYPE(depth, cn),
                     context_ << ": bad matrix type " << type);
  if (rows == 0 || cols == 0) return cv::Mat(rows, cols, type);
  const std::size_t esz1 = CV_ELEM_SIZE1(type);
  const std::uint64_t n = std::uint64_t(rows) * std::uint64_t(cols) * std::uint64_t(cn);
  CHANGEDET_IO_CHECK(n <= remaining() / esz1, context_ << ": matrix " << rows << "x" << cols
                                                       << " exceeds the " << remaining()
                                                       << " bytes left (corrupt or truncated)");
  cv::Mat m(rows, cols, type);
  get_bytes(m.data, n * esz1);
  if (!ByteWriter::host_is_little_endian() && esz1 > 1) {
    for (std::uint64_t i = 0; i < n; ++i) std::reverse(m.data + i * esz1, m.data + (i + 1) * esz1);
  }
  return m;
}

}  // namespace changedet
