// Checks that throw with a message naming the bad value.
//
// CHANGEDET_CHECK    -> std::invalid_argument (Python: ValueError): the caller passed bad input.
// CHANGEDET_RUNTIME  -> std::runtime_error    (Python: RuntimeError): a computation or state failed.
// CHANGEDET_IO_CHECK -> changedet::IoError    (a std::runtime_error): a file is missing or corrupt.
#pragma once

#include <sstream>
#include <stdexcept>
#include <string>

namespace changedet {

/// Error raised for a file that cannot be read or written, or whose content is corrupt.
class IoError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

}  // namespace changedet

#define CHANGEDET_THROW_IF_NOT_(cond, Exception, msg) \
  do {                                                \
    if (!(cond)) {                                    \
      std::ostringstream changedet_os_;               \
      changedet_os_ << msg;                           \
      throw Exception(changedet_os_.str());           \
    }                                                 \
  } while (0)

#define CHANGEDET_CHECK(cond, msg) CHANGEDET_THROW_IF_NOT_(cond, std::invalid_argument, msg)
#define CHANGEDET_RUNTIME(cond, msg) CHANGEDET_THROW_IF_NOT_(cond, std::runtime_error, msg)
#define CHANGEDET_IO_CHECK(cond, msg) CHANGEDET_THROW_IF_NOT_(cond, ::changedet::IoError, msg)
