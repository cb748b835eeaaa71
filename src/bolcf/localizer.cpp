// Extractor + vocabulary + index together: building the localization part of a map from
// a sequence, config files, and the map sections bolcf.*.
#include <atomic>
#include <chrono>
#include <algorithm>
#include <mutex>

#include <sys/stat.h>

#include <opencv2/core/persistence.hpp>

#include "changedet/bolcf.hpp"

namespace changedet {

namespace {

Json file_node_to_json(const cv::FileNode& n, const std::string& key) {
  if (n.isInt()) return Json(static_cast<int>(n));
  if (n.isReal()) return Json(static_cast<double>(n));
  if (n.isString()) {
    const std::string s = static_cast<std::string>(n);
    if (s == "true" || s == "True") return Json(true);
    if (s == "false" || s == "False") return Json(false);
    return Json(s);
  }
  if (n.isSeq()) {
    Json a = Json::array();
    for (auto it = n.begin(); it != n.end(); ++it) a.push_back(file_node_to_json(*it, key));
    return a;
  }
  CHANGEDET_CHECK(false, "config: value of '" << key << "' is not a number, string or list");
  return {};
}

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

// Frames spread evenly over the sequence, at most `max_frames`.
std::vector<std::size_t> spread_frames(std::size_t n, std::size_t max_frames) {
  std::vector<std::size_t> out;
  if (n == 0) return out;
  const std::size_t m = std::max<std::size_t>(1, std::min(n, max_frames));
  for (std::size_t i = 0; i < m; ++i) out.push_back(i * n / m);
  return out;
}

// Runs fn(i, image) for the listed frames, decoded with `flags`; in parallel unless the source
// is a video. After the first exception the remaining frames are skipped and it is rethrown.
void for_frames(const Sequence& seq, const std::vector<std::size_t>& frames, int flags,
                const std::function<void(std::size_t, const cv::Mat&)>& fn) {
  if (seq.kind() == "video") {
    for (std::size_t k = 0; k < frames.size(); ++k) fn(k, seq.load_image(frames[k], flags));
    return;
  }
  std::exception_ptr error;
  std::atomic<bool> failed{false};
  std::mutex mutex;
  cv::parallel_for_(cv::Range(0, static_cast<int>(frames.size())), [&](const cv::Range& r) {
    for (int k = r.start; k < r.end && !failed; ++k) {
      try {
        fn(static_cast<std::size_t>(k), seq.load_image(frames[k], flags));
      } catch (...) {
        std::lock_guard<std::mutex> lock(mutex);
        if (!error) error = std::current_exception();
        failed = true;
      }
    }
  });
  if (error) std::rethrow_exception(error);
}

}  // namespace

BolcfOptions BolcfOptions::from_config_file(const std::string& path) {
  const cv::FileStorage fs = open_file_storage(path, "config");
  BolcfOptions o;
  // fs["bolcf"] asserts unless the top level is a mapping (fuzz_options finding).
  const cv::FileNode top = fs.root();
  if (top.empty() || top.isNone()) return o;
  CHANGEDET_IO_CHECK(top.isMap(), path << ": expected a mapping at the top of the config");
  const cv::FileNode root = top["bolcf"];
  if (root.empty() || root.isNone()) return o;
  CHANGEDET_CHECK(root.isMap(), path << ": 'bolcf' must be a mapping");
  Json features = o.features.to_json();
  for (auto it = root.begin(); it != root.end(); ++it) {
    const cv::FileNode n = *it;
    const std::string key = n.name();
    Json v;
    try {
      v = file_node_to_json(n, key);
    } catch (const cv::Exception& e) {
      CHANGEDET_IO_CHECK(false, path << ": cannot read bolcf option '" << key << "': " << e.what());
    }
    if (key == "words") o.vocabulary.words = static_cast<int>(v.as_int());
    else if (key == "branching") o.vocabulary.branching = static_cast<int>(v.as_int());
    else if (key == "iterations") o.vocabulary.iterations = static_cast<int>(v.as_int());
    else if (key == "max_node_samples") o.vocabulary.max_node_samples = static_cast<int>(v.as_int());
    else if (key == "max_train_descriptors" || key == "seed") {
      // Negative numbers used to wrap around to huge unsigned values.
      CHANGEDET_CHECK(v.as_int() >= 0, path << ": bolcf option '" << key << "' must be >= 0, got " << v.as_int());
      if (key == "seed") o.vocabulary.seed = static_cast<std::uint64_t>(v.as_int());
      else o.vocabulary.max_train_descriptors = static_cast<std::size_t>(v.as_int());
    }
    else if (features.contains(key)) features[key] = v;
    else CHANGEDET_CHECK(false, path << ": unknown bolcf option '" << key << "'");
  }
  try {
    o.features = LocalFeatureOptions::from_json(features);
    o.vocabulary.check();
  } catch (const std::invalid_argument& e) {
    CHANGEDET_CHECK(false, path << ": " << e.what());
  }
  return o;
}

Json BolcfOptions::to_json() const {
  Json j = Json::object();
  j["features"] = features.to_json();
  Json v = Json::object();
  v["words"] = vocabulary.words;
  v["branching"] = vocabulary.branching;
  v["iterations"] = vocabulary.iterations;
  v["max_node_samples"] = vocabulary.max_node_samples;
  v["max_train_descriptors"] = static_cast<unsigned long long>(vocabulary.max_train_descriptors);
  v["seed"] = static_cast<unsigned long long>(vocabulary.seed);
  j["vocabulary"] = v;
  return j;
}

Vocabulary train_vocabulary(const Sequence& seq, const LocalFeatureExtractor& extractor, const VocabularyOptions& options,
                            VocabularyStats* stats, const BolcfProgress& progress) {
  return train_vocabulary(std::vector<const Sequence*>{&seq}, extractor, options, stats, progress);
}

Vocabulary train_vocabulary(const std::vector<const Sequence*>& seqs, const LocalFeatureExtractor& extractor,
                            const VocabularyOptions& options, VocabularyStats* stats, const BolcfProgress& progress) {
  options.check();
  CHANGEDET_CHECK(!seqs.empty(), "train_vocabulary: no sequences");
  std::size_t total = 0;
  for (const Sequence* seq : seqs) {
    CHANGEDET_CHECK(seq != nullptr, "train_vocabulary: null sequence");
    CHANGEDET_CHECK(!seq->empty(), "train_vocabulary: the sequence " << seq->path() << " has no frames");
    total += seq->size();
  }
  // One image tells how many descriptors a frame gives.
  const LocalFeatures first = extractor.extract(seqs[0]->load_image(0, extractor.decode_flags()));
  CHANGEDET_RUNTIME(first.size() > 0, "train_vocabulary: the extractor gave no descriptors for " << seqs[0]->path());
  const std::size_t budget = std::max<std::size_t>(1, options.max_train_descriptors / first.size());
  // Frames evenly spread over each sequence, the budget shared in proportion to their lengths.
  std::vector<std::vector<std::size_t>> frames(seqs.size());
  std::size_t all_frames = 0;
  for (std::size_t s = 0; s < seqs.size(); ++s) {
    const std::size_t share = std::max<std::size_t>(1, budget * seqs[s]->size() / total);
    frames[s] = spread_frames(seqs[s]->size(), share);
    all_frames += frames[s].size();
  }
  std::vector<cv::Mat> desc;
  std::mutex mutex;
  std::size_t extracted = 0;
  for (std::size_t s = 0; s < seqs.size(); ++s) {
    std::vector<cv::Mat> d(frames[s].size());
    for_frames(*seqs[s], frames[s], extractor.decode_flags(), [&](std::size_t k, const cv::Mat& img) {
      d[k] = extractor.extract(img).descriptors;
      if (!progress) return;
      std::lock_guard<std::mutex> lock(mutex);
      progress("vocabulary features", ++extracted, all_frames);
    });
    for (auto& m : d)
      if (!m.empty()) desc.push_back(std::move(m));
  }
  cv::Mat all;
  cv::vconcat(desc, all);
  std::function<void(std::size_t, std::size_t)> on_split;
  if (progress) on_split = [&](std::size_t words, std::size_t most) { progress("vocabulary", words, most); };
  return Vocabulary::train(all, options, stats, on_split);
}

BolcfLocalizer::BolcfLocalizer(std::unique_ptr<LocalFeatureExtractor> extractor, std::shared_ptr<const Vocabulary> vocabulary)
    : extractor_(std::move(extractor)), index_(std::move(vocabulary)) {
  CHANGEDET_CHECK(extractor_ != nullptr, "BolcfLocalizer: no extractor");
  CHANGEDET_CHECK(extractor_->dimension() == index_.vocabulary().dimension(),
                  "BolcfLocalizer: descriptor dimension mismatch: the extractor gives " << extractor_->dimension()
                                                         << ", the vocabulary has " << index_.vocabulary().dimension());
}

BolcfLocalizer BolcfLocalizer::build(const Sequence& seq, const BolcfOptions& options,
                                     std::shared_ptr<const Vocabulary> vocabulary, BolcfBuildStats* stats,
                                     const BolcfProgress& progress) {
  CHANGEDET_CHECK(!seq.empty(), "BolcfLocalizer::build: the sequence " << seq.path() << " has no frames");
  auto extractor = LocalFeatureExtractor::Create(options.features);
  BolcfBuildStats st;
  if (!vocabulary) {
    vocabulary = std::make_shared<const Vocabulary>(train_vocabulary(seq, *extractor, options.vocabulary, &st.vocabulary, progress));
    st.trained_on_map = true;
  }
  BolcfLocalizer loc(std::move(extractor), vocabulary);
  std::vector<std::size_t> frames(seq.size());
  for (std::size_t i = 0; i < frames.size(); ++i) frames[i] = i;
  std::vector<std::vector<std::uint32_t>> codes(frames.size());
  std::atomic<long long> extract_us{0};
  std::mutex progress_mutex;
  std::size_t indexed = 0;
  for_frames(seq, frames, loc.extractor_->decode_flags(), [&](std::size_t k, const cv::Mat& img) {
    const auto t0 = std::chrono::steady_clock::now();
    const LocalFeatures f = loc.extractor_->extract(img);
    extract_us += static_cast<long long>(ms_since(t0) * 1000);
    CHANGEDET_RUNTIME(f.size() > 0, "BolcfLocalizer::build: no descriptors for frame " << k << " of " << seq.path());
    codes[k] = vocabulary->encode(f.descriptors);
    if (!progress) return;
    std::lock_guard<std::mutex> lock(progress_mutex);
    progress("localization index", ++indexed, frames.size());
  });
  for (std::size_t k = 0; k < frames.size(); ++k) loc.index_.add(static_cast<int>(frames[k]), codes[k]);
  st.frames = loc.index_.size();
  st.words = vocabulary->size();
  st.bytes_per_image = loc.index_.bytes_per_image();
  st.extract_ms = extract_us.load() / 1000.0;
  if (stats) *stats = st;
  return loc;
}

void BolcfLocalizer::add_image(int frame, const cv::Mat& image) {
  const LocalFeatures f = extractor_->extract(image);
  index_.add_descriptors(frame, f.descriptors);
}

std::vector<QueryResult> BolcfLocalizer::localize(const cv::Mat& image, const QueryOptions& options,
                                                  QueryStats* stats) const {
  const LocalFeatures f = extractor_->extract(image);
  return index_.query(f.descriptors, options, stats);
}

namespace {

LocalFeatureOptions read_extractor_options(const MapFileReader& map) {
  CHANGEDET_IO_CHECK(map.has_section("bolcf.extractor"), map.path() << ": no section 'bolcf.extractor'");
  const auto v = map.view("bolcf.extractor");
  const std::string ctx = map.path() + ": section 'bolcf.extractor'";
  try {
    return LocalFeatureOptions::from_json(Json::parse(std::string(reinterpret_cast<const char*>(v.data), v.size), ctx));
  } catch (const std::invalid_argument& e) {
    CHANGEDET_IO_CHECK(false, ctx << ": " << e.what());
  }
  return {};
}

std::string file_name_of(const std::string& path) {
  const auto slash = path.find_last_of('/');
  return slash == std::string::npos ? path : path.substr(slash + 1);
}

std::string folder_of(const std::string& path) {
  const auto slash = path.find_last_of('/');
  return slash == std::string::npos ? std::string(".") : (slash == 0 ? std::string("/") : path.substr(0, slash));
}

// The ref of an open vocabulary file: the FNV-1a 64 of its (CRC-checked) vocabulary section.
VocabularyFileRef ref_of(const MapFileReader& r) {
  CHANGEDET_IO_CHECK(r.has_section("bolcf.vocabulary"),
                     r.path() << ": no section 'bolcf.vocabulary' (not a vocabulary file from `changedet vocab train`)");
  const auto view = r.view("bolcf.vocabulary");
  VocabularyFileRef ref;
  ref.hash = fnv1a64(view.data, view.size);
  ref.path = r.path();
  ref.bytes = r.file_size();
  return ref;
}

// Process-wide cache of open vocabulary files by content hash (weak: a vocabulary lives as
// long as a map or caller holds it). Files are always hashed (a file rewritten in place
// keeps its inode and may keep its size and mtime), so the cache saves the decoding and the
// memory, never the check.
struct VocabularyCache {
  struct Entry {
    std::uint64_t hash = 0;
    std::weak_ptr<const Vocabulary> vocabulary;
  };
  std::mutex mutex;
  std::vector<Entry> entries;
  static VocabularyCache& get() {
    static VocabularyCache c;
    return c;
  }
  std::shared_ptr<const Vocabulary> find(std::uint64_t hash) {
    for (const auto& e : entries)
      if (e.hash == hash)
        if (auto v = e.vocabulary.lock()) return v;
    return nullptr;
  }
};

}  // namespace

void BolcfLocalizer::save(MapFileWriter& map) const {
  const std::string text = extractor_->options().to_json().dump();
  map.add_section("bolcf.extractor", std::vector<std::uint8_t>(text.begin(), text.end()));
  const Vocabulary& v = index_.vocabulary();
  if (v.file().hash != 0) {
    MapVocabularyRef ref;
    ref.hash = v.file().hash;
    ref.file_name = file_name_of(v.file().path);
    ref.bytes = v.file().bytes;
    ref.words = v.size();
    ref.dimension = v.dimension();
    ref.encoding = v.encoding();
    map.add_section(MapVocabularyRef::kSection, ref.to_bytes());
  } else {
    v.save(map);
  }
  index_.save(map);
}

BolcfLocalizer BolcfLocalizer::load(const MapFileReader& map, const std::string& vocabulary_file) {
  const LocalFeatureOptions fo = read_extractor_options(map);
  auto vocab = load_map_vocabulary(map, vocabulary_file);
  BolcfLocalizer loc(LocalFeatureExtractor::Create(fo), vocab);
  loc.index_ = BolcfIndex::load(map, vocab);
  return loc;
}

std::uint64_t save_vocabulary_file(const std::string& path, const Vocabulary& vocabulary,
                                   const LocalFeatureOptions& features, VocabularyEncoding encoding) {
  CHANGEDET_CHECK(!vocabulary.empty(), "save_vocabulary_file: the vocabulary is empty");
  MapFileWriter w;
  const std::string text = features.to_json().dump();
  w.add_section("bolcf.extractor", std::vector<std::uint8_t>(text.begin(), text.end()));
  std::vector<std::uint8_t> bytes = vocabulary.to_bytes(encoding);
  const std::uint64_t hash = fnv1a64(bytes.data(), bytes.size());
  w.add_section("bolcf.vocabulary", std::move(bytes));
  w.write(path);
  return hash;
}

Vocabulary load_vocabulary_file(const std::string& path, LocalFeatureOptions* features) {
  MapFileReader r(path);
  const VocabularyFileRef ref = ref_of(r);
  const auto view = r.view("bolcf.vocabulary");
  Vocabulary v = Vocabulary::from_bytes(view.data, view.size, path + ": section 'bolcf.vocabulary'");
  v.set_file(ref);
  if (features) *features = read_extractor_options(r);
  return v;
}

VocabularyFileRef vocabulary_file_ref(const std::string& path) {
  MapFileReader r(path);
  return ref_of(r);
}

std::shared_ptr<const Vocabulary> open_vocabulary_file(const std::string& path, LocalFeatureOptions* features) {
  VocabularyCache& cache = VocabularyCache::get();
  auto reader = std::make_shared<const MapFileReader>(path);  // IoError naming the file when unreadable
  const VocabularyFileRef ref = ref_of(*reader);
  const LocalFeatureOptions f = read_extractor_options(*reader);
  if (features) *features = f;
  {
    std::lock_guard<std::mutex> lock(cache.mutex);
    if (auto v = cache.find(ref.hash)) return v;
  }
  const auto view = reader->view("bolcf.vocabulary");
  auto v = std::make_shared<Vocabulary>(
      Vocabulary::from_bytes(view.data, view.size, path + ": section 'bolcf.vocabulary'", reader));
  v->set_file(ref);
  std::lock_guard<std::mutex> lock(cache.mutex);
  if (auto other = cache.find(ref.hash)) return other;  // another thread opened it meanwhile
  cache.entries.erase(std::remove_if(cache.entries.begin(), cache.entries.end(),
                                     [](const VocabularyCache::Entry& e) { return e.vocabulary.expired(); }),
                      cache.entries.end());
  cache.entries.push_back({ref.hash, v});
  return v;
}

std::vector<std::uint8_t> MapVocabularyRef::to_bytes() const {
  ByteWriter w;
  w.put_u32(1);  // layout
  w.put_u64(hash);
  w.put_u64(bytes);
  w.put_i32(words);
  w.put_i32(dimension);
  w.put_u8(static_cast<std::uint8_t>(encoding));  // 0 float32, 1 uint8, 2 pq16, 3 pq32
  w.put_string(file_name);
  return w.take();
}

MapVocabularyRef MapVocabularyRef::from_bytes(const std::uint8_t* data, std::size_t size, const std::string& context) {
  ByteReader r(data, size, context);
  const std::uint32_t layout = r.get_u32();
  CHANGEDET_IO_CHECK(layout == 1, context << ": vocabulary reference layout " << layout << " (1 expected)");
  MapVocabularyRef ref;
  ref.hash = r.get_u64();
  ref.bytes = r.get_u64();
  ref.words = r.get_i32();
  ref.dimension = r.get_i32();
  const std::uint8_t enc = r.get_u8();
  CHANGEDET_IO_CHECK(enc <= static_cast<std::uint8_t>(VocabularyEncoding::Pq32),
                     context << ": vocabulary encoding " << int(enc) << " (0 float32, 1 uint8, 2 pq16, 3 pq32 expected)");
  ref.encoding = static_cast<VocabularyEncoding>(enc);
  ref.file_name = r.get_string();
  r.expect_end();
  CHANGEDET_IO_CHECK(ref.words >= 1 && ref.words <= Vocabulary::kMaxWords && ref.dimension >= 1 && ref.dimension <= 65536,
                     context << ": " << ref.words << " words of dimension " << ref.dimension);
  // A file name (a hint looked up beside the map), never a path.
  CHANGEDET_IO_CHECK(!ref.file_name.empty() && ref.file_name.size() <= 255 && ref.file_name != "." &&
                         ref.file_name != ".." && ref.file_name.find('/') == std::string::npos &&
                         ref.file_name.find('\0') == std::string::npos,
                     context << ": vocabulary file name '" << ref.file_name << "' is not a plain file name");
  return ref;
}

bool MapVocabularyRef::read(const MapFileReader& map, MapVocabularyRef& ref) {
  if (!map.has_section(kSection)) return false;
  const auto v = map.view(kSection);
  ref = from_bytes(v.data, v.size, map.path() + ": section '" + kSection + "'");
  return true;
}

std::string find_map_vocabulary(const MapFileReader& map, const MapVocabularyRef& ref, const std::string& vocabulary_file) {
  if (!vocabulary_file.empty()) return vocabulary_file;
  const std::string beside = folder_of(map.path()) + "/" + ref.file_name;
  struct stat st {};
  CHANGEDET_IO_CHECK(::stat(beside.c_str(), &st) == 0,
                     map.path() << ": the map references the vocabulary file '" << ref.file_name << "' (hash "
                                << hash_hex(ref.hash) << ", " << ref.words
                                << " words), not found beside the map at " << beside
                                << "; give it with --vocabulary FILE (Python: ChangeDetector.load(path, vocabulary=FILE))");
  return beside;
}

std::shared_ptr<const Vocabulary> load_map_vocabulary(const MapFileReader& map, const std::string& vocabulary_file) {
  MapVocabularyRef ref;
  if (!MapVocabularyRef::read(map, ref)) {
    CHANGEDET_IO_CHECK(map.has_section("bolcf.vocabulary"),
                       map.path() << ": no section 'bolcf.vocabulary' or '" << MapVocabularyRef::kSection << "'");
    return std::make_shared<const Vocabulary>(Vocabulary::load(map));
  }
  const std::string path = find_map_vocabulary(map, ref, vocabulary_file);
  auto v = open_vocabulary_file(path);
  CHANGEDET_IO_CHECK(v->file().hash == ref.hash,
                     map.path() << ": built with the vocabulary '" << ref.file_name << "' of hash "
                                << hash_hex(ref.hash) << ", but " << path << " has hash "
                                << v->file().hash_hex() << " (" << v->size()
                                << " words): another vocabulary; give the one the map was built with, or rebuild the map "
                                   "with `changedet map build --vocabulary "
                                << path << "`");
  return v;
}

BolcfBuildStats build_bolcf_map(const Sequence& seq, const BolcfOptions& options, const std::string& vocabulary_file,
                                MapFileWriter& map) {
  BolcfOptions opts = options;
  std::shared_ptr<const Vocabulary> vocab;
  std::string note;
  if (!vocabulary_file.empty()) {
    LocalFeatureOptions f;
    vocab = open_vocabulary_file(vocabulary_file, &f);
    if (f.to_json().dump() != opts.features.to_json().dump())
      note = "features of the vocabulary file " + vocabulary_file + " are used: " + f.to_json().dump();
    else
      note = "vocabulary from " + vocabulary_file;
    opts.features = f;
  }
  BolcfBuildStats st;
  const BolcfLocalizer loc = BolcfLocalizer::build(seq, opts, vocab, &st);
  if (st.trained_on_map)
    note = "no --vocabulary given: the vocabulary (" + std::to_string(st.words) + " words) was trained on the map's own " +
           std::to_string(st.frames) + " frames";
  st.note = note;
  loc.save(map);
  return st;
}

}  // namespace changedet
