// Extractor + vocabulary + index together: building the localization part of a map from
// a sequence, config files, and the map sections bolcf.*.
#include <atomic>
#include <chrono>
#include <mutex>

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

// Runs fn(i, image) for the listed frames; in parallel unless the source is a video. After the
// first exception the remaining frames are skipped and it is rethrown.
void for_frames(const Sequence& seq, const std::vector<std::size_t>& frames,
                const std::function<void(std::size_t, const cv::Mat&)>& fn) {
  if (seq.kind() == "video") {
    for (std::size_t k = 0; k < frames.size(); ++k) fn(k, seq.load_image(frames[k]));
    return;
  }
  std::exception_ptr error;
  std::atomic<bool> failed{false};
  std::mutex mutex;
  cv::parallel_for_(cv::Range(0, static_cast<int>(frames.size())), [&](const cv::Range& r) {
    for (int k = r.start; k < r.end && !failed; ++k) {
      try {
        fn(static_cast<std::size_t>(k), seq.load_image(frames[k]));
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
  options.check();
  CHANGEDET_CHECK(!seq.empty(), "train_vocabulary: the sequence " << seq.path() << " has no frames");
  // One image tells how many descriptors a frame gives.
  const LocalFeatures first = extractor.extract(seq.load_image(0));
  CHANGEDET_RUNTIME(first.size() > 0, "train_vocabulary: the extractor gave no descriptors for " << seq.path());
  const auto frames = spread_frames(seq.size(), std::max<std::size_t>(1, options.max_train_descriptors / first.size()));
  std::vector<cv::Mat> desc(frames.size());
  std::mutex mutex;
  std::size_t extracted = 0;
  for_frames(seq, frames, [&](std::size_t k, const cv::Mat& img) {
    desc[k] = extractor.extract(img).descriptors;
    if (!progress) return;
    std::lock_guard<std::mutex> lock(mutex);
    progress("vocabulary features", ++extracted, frames.size());
  });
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
  for_frames(seq, frames, [&](std::size_t k, const cv::Mat& img) {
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

void BolcfLocalizer::save(MapFileWriter& map) const {
  const std::string text = extractor_->options().to_json().dump();
  map.add_section("bolcf.extractor", std::vector<std::uint8_t>(text.begin(), text.end()));
  index_.vocabulary().save(map);
  index_.save(map);
}

BolcfLocalizer BolcfLocalizer::load(const MapFileReader& map) {
  CHANGEDET_IO_CHECK(map.has_section("bolcf.extractor"), map.path() << ": no section 'bolcf.extractor'");
  const auto v = map.view("bolcf.extractor");
  const std::string ctx = map.path() + ": section 'bolcf.extractor'";
  LocalFeatureOptions fo;
  try {
    fo = LocalFeatureOptions::from_json(Json::parse(std::string(reinterpret_cast<const char*>(v.data), v.size), ctx));
  } catch (const std::invalid_argument& e) {
    CHANGEDET_IO_CHECK(false, ctx << ": " << e.what());
  }
  auto vocab = std::make_shared<const Vocabulary>(Vocabulary::load(map));
  BolcfLocalizer loc(LocalFeatureExtractor::Create(fo), vocab);
  loc.index_ = BolcfIndex::load(map, vocab);
  return loc;
}

void save_vocabulary_file(const std::string& path, const Vocabulary& vocabulary, const LocalFeatureOptions& features) {
  MapFileWriter w;
  const std::string text = features.to_json().dump();
  w.add_section("bolcf.extractor", std::vector<std::uint8_t>(text.begin(), text.end()));
  vocabulary.save(w);
  w.write(path);
}

Vocabulary load_vocabulary_file(const std::string& path, LocalFeatureOptions* features) {
  MapFileReader r(path);
  Vocabulary v = Vocabulary::load(r);
  if (features) {
    CHANGEDET_IO_CHECK(r.has_section("bolcf.extractor"), path << ": no section 'bolcf.extractor'");
    const auto view = r.view("bolcf.extractor");
    const std::string ctx = path + ": section 'bolcf.extractor'";
    try {
      *features =
          LocalFeatureOptions::from_json(Json::parse(std::string(reinterpret_cast<const char*>(view.data), view.size), ctx));
    } catch (const std::invalid_argument& e) {
      CHANGEDET_IO_CHECK(false, ctx << ": " << e.what());
    }
  }
  return v;
}

BolcfBuildStats build_bolcf_map(const Sequence& seq, const BolcfOptions& options, const std::string& vocabulary_file,
                                MapFileWriter& map) {
  BolcfOptions opts = options;
  std::shared_ptr<const Vocabulary> vocab;
  std::string note;
  if (!vocabulary_file.empty()) {
    LocalFeatureOptions f;
    vocab = std::make_shared<const Vocabulary>(load_vocabulary_file(vocabulary_file, &f));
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
