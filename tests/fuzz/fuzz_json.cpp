// Fuzz target: the strict JSON parser (core::Json) and its writer.
//
// Input: any bytes, parsed as a JSON document. Invariants of an accepted document: its
// one-line and indented dumps parse back to the same value (same types, same strings,
// numbers exactly equal), and dumping is then stable.
#include "changedet/core.hpp"
#include "fuzz_util.hpp"

namespace {

using namespace changedet;

bool equal(const Json& a, const Json& b) {
  if (a.type() != b.type()) return false;
  switch (a.type()) {
    case Json::Type::Null: return true;
    case Json::Type::Bool: return a.as_bool() == b.as_bool();
    case Json::Type::Number: return a.as_number() == b.as_number();
    case Json::Type::String: return a.as_string() == b.as_string();
    case Json::Type::Array: {
      if (a.size() != b.size()) return false;
      for (std::size_t i = 0; i < a.size(); ++i)
        if (!equal(a.at(i), b.at(i))) return false;
      return true;
    }
    case Json::Type::Object: {
      const auto& x = a.as_object();
      const auto& y = b.as_object();
      if (x.size() != y.size()) return false;
      for (std::size_t i = 0; i < x.size(); ++i)
        if (x[i].first != y[i].first || !equal(x[i].second, y[i].second)) return false;
      return true;
    }
  }
  return false;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  Json v;
  if (!fuzz::accepts([&] { v = Json::parse(text, "fuzz input"); })) return 0;
  for (int indent : {-1, 2}) {
    const std::string out = v.dump(indent);
    Json back;
    if (!fuzz::accepts([&] { back = Json::parse(out, "dump"); })) fuzz::fail("the dump of an accepted document does not parse");
    fuzz::expect(equal(v, back), "dump + parse does not give the same value");
    fuzz::expect(back.dump(indent) == out, "dump is not stable");
  }
  return 0;
}
