// Fuzz target: a vocabulary file (what `changedet vocab train` writes) as users pass it to
// `map build --vocabulary` and to every command that loads a map referencing it.
//
// Input: the whole file (a map container with bolcf.vocabulary and bolcf.extractor). It is
// read three ways: the private load (load_vocabulary_file), the shared cached one
// (open_vocabulary_file, twice: the second must be the same object) and the hash alone
// (vocabulary_file_ref, which must agree). An accepted vocabulary must keep the invariants
// of fuzz_vocabulary.hpp; then a map referencing it is written and its vocabulary resolved
// beside it (hash checked), as ChangeDetector::load does.
#include "changedet/bolcf.hpp"
#include "fuzz_util.hpp"
#include "fuzz_vocabulary.hpp"

namespace {

using namespace changedet;

cv::Mat probes(int d) {
  cv::Mat m(3, d, CV_32F);
  cv::RNG rng(4321);
  rng.fill(m, cv::RNG::UNIFORM, 0.0, 1.0);
  return m;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  fuzz::clear_temp_dir();
  const std::string path = fuzz::write_temp_file("input.vocab", data, size);
  fuzz::accepts([&] {
    LocalFeatureOptions features;
    const Vocabulary v = load_vocabulary_file(path, &features);
    MapFileReader r(path);
    fuzz::check_vocabulary(v, r.read("bolcf.vocabulary"), probes(v.dimension()));
    const VocabularyFileRef ref = vocabulary_file_ref(path);
    fuzz::expect(ref.hash == v.file().hash && ref.bytes == size, "vocabulary file: hash or size disagree");

    const auto shared = open_vocabulary_file(path);
    fuzz::expect(open_vocabulary_file(path) == shared, "vocabulary file: a second open did not share the first");
    fuzz::expect(shared->file().hash == ref.hash && shared->size() == v.size(), "vocabulary file: shared copy differs");
    fuzz::expect(cv::norm(shared->exemplars(), v.exemplars(), cv::NORM_INF) == 0, "vocabulary file: shared words differ");

    // A map referencing it: resolved beside the map by file name, hash checked.
    MapVocabularyRef mref;
    mref.hash = ref.hash;
    mref.file_name = "input.vocab";
    mref.bytes = ref.bytes;
    mref.words = v.size();
    mref.dimension = v.dimension();
    mref.encoding = v.encoding();
    MapFileWriter w;
    w.add_section(MapVocabularyRef::kSection, mref.to_bytes());
    w.write(fuzz::temp_dir() + "/refers.map");
    const MapFileReader map(fuzz::temp_dir() + "/refers.map");
    fuzz::expect(load_map_vocabulary(map) == shared, "vocabulary file: the map's vocabulary is not the shared one");
  });
  return 0;
}
