// Python bindings of BoLCF localization: local feature extractors, the vocabulary, the
// NBNN index (from numpy float32 descriptors, so users can bring their own network's
// features) and the localizer with its map sections.
#include <pybind11/stl.h>
#include <pybind11/functional.h>

#include <unordered_set>

#include "changedet/bolcf.hpp"
#include "changedet/core.hpp"
#include "numpy_cv.hpp"
#include "registry.hpp"

namespace py = pybind11;
using namespace changedet;

namespace {

cv::Mat descriptors_from_numpy(const py::array& a, const char* what) {
  const cv::Mat m = python::matrix_from_numpy(a, CV_32F, what);
  if (m.dims != 2 || m.channels() != 1) throw py::value_error(std::string(what) + ": expected a 2-D array (N, D)");
  return m;
}

std::vector<std::uint32_t> codes_from_python(const py::object& o) {
  const auto a = py::array_t<std::int64_t, py::array::c_style | py::array::forcecast>::ensure(o);
  if (!a || a.ndim() != 1) throw py::value_error("codes: expected a 1-D array of word codes");
  std::vector<std::uint32_t> out;
  auto r = a.unchecked<1>();
  for (py::ssize_t i = 0; i < a.shape(0); ++i) {
    if (r(i) < 0 || r(i) >= Vocabulary::kMaxWords)
      throw py::value_error("codes: word code " + std::to_string(r(i)) + " is not in 0..2^20-1");
    out.push_back(static_cast<std::uint32_t>(r(i)));
  }
  return out;
}

py::array codes_to_numpy(const std::vector<std::uint32_t>& c) {
  py::array_t<std::uint32_t> a(static_cast<py::ssize_t>(c.size()));
  std::copy(c.begin(), c.end(), a.mutable_data());
  return a;
}

py::array nd_to_numpy(const cv::Mat& m) {
  std::vector<py::ssize_t> shape;
  for (int d = 0; d < m.dims; ++d) shape.push_back(m.size[d]);
  py::array_t<float> a(shape);
  std::memcpy(a.mutable_data(), m.ptr<float>(), m.total() * sizeof(float));
  return a;
}

py::array positions_to_numpy(const std::vector<cv::Point2f>& p) {
  py::array_t<float> a({static_cast<py::ssize_t>(p.size()), py::ssize_t(2)});
  auto r = a.mutable_unchecked<2>();
  for (std::size_t i = 0; i < p.size(); ++i) r(i, 0) = p[i].x, r(i, 1) = p[i].y;
  return a;
}

QueryOptions make_query_options(const std::optional<QueryOptions>& base, int top_r, bool exact, int exclude_frame,
                                int exclusion, const std::optional<std::vector<int>>& allowed_frames) {
  QueryOptions o = base ? *base : QueryOptions{};
  if (!base) {
    o.top_r = top_r;
    o.exact = exact;
    o.exclude_frame = exclude_frame;
    o.exclusion = exclusion;
  }
  if (allowed_frames) {
    auto set = std::make_shared<std::unordered_set<int>>(allowed_frames->begin(), allowed_frames->end());
    o.allowed = [set](int f) { return set->count(f) > 0; };
  }
  return o;
}

}  // namespace

CHANGEDET_PYTHON_BINDINGS(10, bolcf) {
  py::class_<LocalFeatureOptions>(m, "LocalFeatureOptions",
                                  "Options of a local feature extractor (type 'dense_rootsift' built-in, or 'dnn').")
      .def(py::init([](py::kwargs kw) {
             LocalFeatureOptions o;
             py::object self = py::cast(o);
             for (auto item : kw) py::setattr(self, item.first, item.second);
             return self.cast<LocalFeatureOptions>();
           }))
      .def_readwrite("type", &LocalFeatureOptions::type)
      .def_readwrite("grid_cols", &LocalFeatureOptions::grid_cols)
      .def_readwrite("grid_rows", &LocalFeatureOptions::grid_rows)
      .def_readwrite("image_width", &LocalFeatureOptions::image_width)
      .def_readwrite("patch_scales", &LocalFeatureOptions::patch_scales)
      .def_readwrite("descriptor", &LocalFeatureOptions::descriptor)
      .def_readwrite("root", &LocalFeatureOptions::root)
      .def_readwrite("equalize", &LocalFeatureOptions::equalize)
      .def_readwrite("model", &LocalFeatureOptions::model)
      .def_readwrite("config", &LocalFeatureOptions::config)
      .def_readwrite("framework", &LocalFeatureOptions::framework)
      .def_readwrite("layer", &LocalFeatureOptions::layer)
      .def_readwrite("input_width", &LocalFeatureOptions::input_width)
      .def_readwrite("input_height", &LocalFeatureOptions::input_height)
      .def_property(
          "mean", [](const LocalFeatureOptions& o) { return std::vector<double>{o.mean[0], o.mean[1], o.mean[2]}; },
          [](LocalFeatureOptions& o, const std::vector<double>& v) {
            if (v.empty() || v.size() > 4) throw py::value_error("mean: 1..4 numbers expected");
            o.mean = cv::Scalar(0, 0, 0, 0);
            for (std::size_t i = 0; i < v.size(); ++i) o.mean[static_cast<int>(i)] = v[i];
          })
      .def_readwrite("scale", &LocalFeatureOptions::scale)
      .def_readwrite("swap_rb", &LocalFeatureOptions::swap_rb)
      .def_readwrite("l2_normalize", &LocalFeatureOptions::l2_normalize)
      .def("check", &LocalFeatureOptions::check, "Raises ValueError naming the first bad field.")
      .def("__repr__", [](const LocalFeatureOptions& o) { return "LocalFeatureOptions(" + o.to_json().dump() + ")"; });

  py::class_<LocalFeatures>(m, "LocalFeatures", "A grid of descriptors of one image.")
      .def_property_readonly("descriptors", [](const LocalFeatures& f) { return python::mat_to_numpy(f.descriptors); })
      .def_property_readonly("positions", [](const LocalFeatures& f) { return positions_to_numpy(f.positions); },
                             "(N, 2) float32 pixel positions")
      .def_property_readonly("image_size", [](const LocalFeatures& f) { return py::make_tuple(f.image_size.width, f.image_size.height); })
      .def("__len__", &LocalFeatures::size);

  py::class_<LocalFeatureExtractor, std::shared_ptr<LocalFeatureExtractor>>(m, "LocalFeatureExtractor",
                                                                            "Image -> grid of local descriptors.")
      .def_static(
          "create",
          [](const LocalFeatureOptions& o) { return std::shared_ptr<LocalFeatureExtractor>(LocalFeatureExtractor::Create(o)); },
          py::arg("options") = LocalFeatureOptions{})
      .def(
          "extract",
          [](const LocalFeatureExtractor& e, const py::array& image) {
            const cv::Mat img = python::image_from_numpy(image);
            py::gil_scoped_release release;
            return e.extract(img);
          },
          py::arg("image"), "Descriptors of a uint8 gray/BGR image.")
      .def_property_readonly("dimension", &LocalFeatureExtractor::dimension)
      .def_property_readonly("options", &LocalFeatureExtractor::options)
      .def_property_readonly("decode_flags", &LocalFeatureExtractor::decode_flags,
                             "The cheapest cv2.IMREAD_* decode that keeps what extract uses "
                             "(cv2.IMREAD_GRAYSCALE for dense RootSIFT).");

  m.def("read_onnx_tensor", [](const std::string& p) { return nd_to_numpy(read_onnx_tensor(p)); }, py::arg("path"),
        "An ONNX TensorProto .pb file (float) as a numpy array.");

  py::enum_<WordSearch>(m, "WordSearch", "How the fast search finds the nearest words of a large vocabulary.")
      .value("VOCABULARY_TREE", WordSearch::VocabularyTree, "best-bin-first in the vocabulary's k-means tree (default)")
      .value("FLANN", WordSearch::Flann, "4 randomized FLANN kd-trees over the exemplars");

  py::class_<VocabularyOptions>(m, "VocabularyOptions", "Hierarchical k-means options (SPEC: up to 2^20 words).")
      .def(py::init([](py::kwargs kw) {
             VocabularyOptions o;
             py::object self = py::cast(o);
             for (auto item : kw) py::setattr(self, item.first, item.second);
             return self.cast<VocabularyOptions>();
           }))
      .def_readwrite("words", &VocabularyOptions::words)
      .def_readwrite("branching", &VocabularyOptions::branching)
      .def_readwrite("iterations", &VocabularyOptions::iterations)
      .def_readwrite("max_node_samples", &VocabularyOptions::max_node_samples)
      .def_readwrite("max_train_descriptors", &VocabularyOptions::max_train_descriptors)
      .def_readwrite("seed", &VocabularyOptions::seed)
      .def("check", &VocabularyOptions::check);

  py::class_<VocabularyStats>(m, "VocabularyStats")
      .def_readonly("descriptors", &VocabularyStats::descriptors)
      .def_readonly("words", &VocabularyStats::words)
      .def_readonly("depth", &VocabularyStats::depth)
      .def_readonly("nodes", &VocabularyStats::nodes)
      .def_readonly("mean_quantization_error", &VocabularyStats::mean_quantization_error)
      .def_readonly("ms", &VocabularyStats::ms);

  py::class_<Vocabulary, std::shared_ptr<Vocabulary>>(m, "Vocabulary", "Vocabulary tree; leaves are the words.")
      .def_static(
          "train",
          [](const py::array& d, const VocabularyOptions& o) {
            const cv::Mat x = descriptors_from_numpy(d, "descriptors");
            VocabularyStats st;
            std::shared_ptr<Vocabulary> v;
            {
              py::gil_scoped_release release;
              v = std::make_shared<Vocabulary>(Vocabulary::train(x, o, &st));
            }
            return std::make_pair(v, st);
          },
          py::arg("descriptors"), py::arg("options") = VocabularyOptions{},
          "Trains on (N, D) float32 descriptors; returns (vocabulary, stats).")
      .def_static("load_file", [](const std::string& p) { return std::make_shared<Vocabulary>(load_vocabulary_file(p)); },
                  py::arg("path"), "A private copy of a vocabulary file's words.")
      .def_static(
          "open_file",
          [](const std::string& p) {
            std::shared_ptr<const Vocabulary> v;
            {
              py::gil_scoped_release release;
              v = open_vocabulary_file(p);
            }
            return std::const_pointer_cast<Vocabulary>(v);
          },
          py::arg("path"),
          "A vocabulary file shared by every map of the process that uses it (cached by file and content hash; "
          "float32 files and the codes of pq16 / pq32 ones memory-mapped in place).")
      .def(
          "save_vocabulary_file",
          [](const Vocabulary& v, const std::string& path, const LocalFeatureOptions& features, const std::string& encoding) {
            const VocabularyEncoding e = vocabulary_encoding_from_string(encoding);
            py::gil_scoped_release release;
            return hash_hex(save_vocabulary_file(path, v, features, e));
          },
          py::arg("path"), py::arg("features") = LocalFeatureOptions{}, py::arg("encoding") = "uint8",
          "Writes a vocabulary file (what `changedet vocab train` writes: words + the features they were trained on; "
          "encoding 'uint8', 'float32', 'pq16' or 'pq32'); returns its content hash (16 hex digits), what maps built with it reference.")
      .def_property_readonly("hash", [](const Vocabulary& v) { return v.file().hash ? v.file().hash_hex() : std::string(); },
                             "Content hash of the vocabulary file it was opened from ('' when not from a file).")
      .def_property_readonly("file_path", [](const Vocabulary& v) { return v.file().path; })
      .def_property_readonly("file_bytes", [](const Vocabulary& v) { return v.file().bytes; })
      .def_property_readonly("encoding", [](const Vocabulary& v) { return std::string(to_string(v.encoding())); })
      .def("save_file", &Vocabulary::save_file, py::arg("path"), "Writes a file holding only bolcf.vocabulary.")
      .def("__len__", &Vocabulary::size)
      .def_property_readonly("size", &Vocabulary::size)
      .def_property_readonly("dimension", &Vocabulary::dimension)
      .def_property_readonly("exemplars", [](const Vocabulary& v) { return python::mat_to_numpy(v.exemplars()); })
      .def(
          "encode",
          [](const Vocabulary& v, const py::array& d) {
            const cv::Mat x = descriptors_from_numpy(d, "descriptors");
            std::vector<std::uint32_t> c;
            {
              py::gil_scoped_release release;
              c = v.encode(x);
            }
            return codes_to_numpy(c);
          },
          py::arg("descriptors"), "Word code (uint32) of each row.")
      .def(
          "nearest_words",
          [](const Vocabulary& v, const py::array& d, int k, int checks, WordSearch method) {
            const cv::Mat x = descriptors_from_numpy(d, "queries");
            std::vector<std::uint32_t> w;
            std::vector<float> dist;
            {
              py::gil_scoped_release release;
              v.nearest_words(x, k, checks, w, dist, method);
            }
            const int kk = std::min(k, v.size());
            py::array_t<std::uint32_t> wa({static_cast<py::ssize_t>(x.rows), static_cast<py::ssize_t>(kk)});
            py::array_t<float> da({static_cast<py::ssize_t>(x.rows), static_cast<py::ssize_t>(kk)});
            std::copy(w.begin(), w.end(), wa.mutable_data());
            std::copy(dist.begin(), dist.end(), da.mutable_data());
            return py::make_tuple(wa, da);
          },
          py::arg("queries"), py::arg("k"), py::arg("checks") = 512, py::arg("method") = WordSearch::Flann,
          "(words, distances), each (N, k), ascending; exact up to 2,048 words, else approximate by `method`.");

  m.def(
      "train_vocabulary",
      [](const std::shared_ptr<Sequence>& s, const LocalFeatureExtractor& e, const VocabularyOptions& o) {
        VocabularyStats st;
        std::shared_ptr<Vocabulary> v;
        {
          py::gil_scoped_release release;
          v = std::make_shared<Vocabulary>(train_vocabulary(*s, e, o, &st));
        }
        return std::make_pair(v, st);
      },
      py::arg("sequence"), py::arg("extractor"), py::arg("options") = VocabularyOptions{},
      "Extracts every frame's features and trains a vocabulary; returns (vocabulary, stats).");

  py::class_<QueryOptions>(m, "QueryOptions", "NBNN query options (top_r = SPEC R).")
      .def(py::init([](py::kwargs kw) {
             QueryOptions o;
             py::object self = py::cast(o);
             for (auto item : kw) py::setattr(self, item.first, item.second);
             return self.cast<QueryOptions>();
           }))
      .def_readwrite("top_r", &QueryOptions::top_r)
      .def_readwrite("exact", &QueryOptions::exact)
      .def_readwrite("knn_words", &QueryOptions::knn_words)
      .def_readwrite("word_search", &QueryOptions::word_search)
      .def_readwrite("tree_checks", &QueryOptions::tree_checks, "words examined per search (VOCABULARY_TREE)")
      .def_readwrite("flann_checks", &QueryOptions::flann_checks, "leaves checked per search (FLANN)")
      .def_readwrite("max_rerank", &QueryOptions::max_rerank)
      .def_readwrite("exclude_frame", &QueryOptions::exclude_frame)
      .def_readwrite("exclusion", &QueryOptions::exclusion)
      .def("check", &QueryOptions::check);

  py::class_<QueryResult>(m, "QueryResult")
      .def_readonly("frame", &QueryResult::frame)
      .def_readonly("distance", &QueryResult::distance)
      .def("__repr__", [](const QueryResult& r) {
        return "QueryResult(frame=" + std::to_string(r.frame) + ", distance=" + std::to_string(r.distance) + ")";
      });

  py::class_<QueryStats>(m, "QueryStats")
      .def_readonly("exact", &QueryStats::exact)
      .def_readonly("bound_stop", &QueryStats::bound_stop)
      .def_readonly("searched", &QueryStats::searched)
      .def_readonly("reranked", &QueryStats::reranked)
      .def_readonly("ms", &QueryStats::ms);

  py::class_<BolcfIndex, std::shared_ptr<BolcfIndex>>(m, "BolcfIndex",
                                                      "Map images as word codes; NBNN queries (fast or exact).")
      .def(py::init([](const std::shared_ptr<Vocabulary>& v) { return std::make_shared<BolcfIndex>(v); }),
           py::arg("vocabulary"))
      .def(
          "add", [](BolcfIndex& i, int frame, const py::object& codes) { i.add(frame, codes_from_python(codes)); },
          py::arg("frame"), py::arg("codes"), "Adds a map image by its word codes.")
      .def(
          "add_descriptors",
          [](BolcfIndex& i, int frame, const py::array& d) {
            const cv::Mat x = descriptors_from_numpy(d, "descriptors");
            py::gil_scoped_release release;
            i.add_descriptors(frame, x);
          },
          py::arg("frame"), py::arg("descriptors"), "Encodes (N, D) float32 descriptors and adds them.")
      .def(
          "query",
          [](const BolcfIndex& i, const py::array& d, int top_r, bool exact, int exclude_frame, int exclusion,
             const std::optional<std::vector<int>>& allowed_frames, const std::optional<QueryOptions>& options,
             bool with_stats) -> py::object {
            const cv::Mat x = descriptors_from_numpy(d, "descriptors");
            const QueryOptions o = make_query_options(options, top_r, exact, exclude_frame, exclusion, allowed_frames);
            QueryStats st;
            std::vector<QueryResult> r;
            {
              py::gil_scoped_release release;
              r = i.query(x, o, &st);
            }
            if (with_stats) return py::make_tuple(r, st);
            return py::cast(r);
          },
          py::arg("descriptors"), py::arg("top_r") = 10, py::arg("exact") = false, py::arg("exclude_frame") = -1,
          py::arg("exclusion") = 0, py::arg("allowed_frames") = py::none(), py::arg("options") = py::none(),
          py::arg("with_stats") = false,
          "Top-R map images (best first) for (N, D) float32 query descriptors. Frames within `exclusion` of "
          "`exclude_frame` are left out; `allowed_frames` restricts the search to those frames; `options` "
          "(QueryOptions) replaces top_r/exact/exclude_frame/exclusion.")
      .def(
          "distance",
          [](const BolcfIndex& i, const py::array& d, int frame) {
            return i.distance(descriptors_from_numpy(d, "descriptors"), frame);
          },
          py::arg("descriptors"), py::arg("frame"), "Exact NBNN distance to one map frame.")
      .def("__len__", &BolcfIndex::size)
      .def_property_readonly("frames", &BolcfIndex::frames)
      .def("codes", [](const BolcfIndex& i, std::size_t k) {
            if (k >= i.size()) throw py::index_error("codes: image " + std::to_string(k) + " of " + std::to_string(i.size()));
            return codes_to_numpy(i.codes(k));
          }, py::arg("i"))
      .def("bytes_per_image", &BolcfIndex::bytes_per_image)
      .def_property_readonly("vocabulary", [](const BolcfIndex& i) {
        return std::const_pointer_cast<Vocabulary>(i.vocabulary_ptr());
      })
      .def(
          "save",
          [](const BolcfIndex& i, const std::string& path) {
            MapFileWriter w;
            i.vocabulary().save(w);
            i.save(w);
            w.write(path);
          },
          py::arg("path"), "Writes a map file with sections bolcf.vocabulary and bolcf.index.")
      .def_static(
          "load",
          [](const std::string& path, const std::string& vocabulary) {
            MapFileReader r(path);
            auto v = load_map_vocabulary(r, vocabulary);
            return std::make_shared<BolcfIndex>(BolcfIndex::load(r, v));
          },
          py::arg("path"), py::arg("vocabulary") = "",
          "Reads bolcf.index and the map's vocabulary (its bolcf.vocabulary, or the file its bolcf.vocabulary_ref "
          "names: `vocabulary`, else beside the map) from a map file.")
      .def_static("recall", &BolcfIndex::recall, py::arg("reference"), py::arg("result"),
                  "Share of the reference top-R found in result.");

  py::class_<BolcfOptions>(m, "BolcfOptions")
      .def(py::init<>())
      .def_readwrite("features", &BolcfOptions::features)
      .def_readwrite("vocabulary", &BolcfOptions::vocabulary)
      .def_static("from_config_file", &BolcfOptions::from_config_file, py::arg("path"));

  py::class_<BolcfBuildStats>(m, "BolcfBuildStats")
      .def_readonly("frames", &BolcfBuildStats::frames)
      .def_readonly("words", &BolcfBuildStats::words)
      .def_readonly("trained_on_map", &BolcfBuildStats::trained_on_map)
      .def_readonly("vocabulary", &BolcfBuildStats::vocabulary)
      .def_readonly("bytes_per_image", &BolcfBuildStats::bytes_per_image)
      .def_readonly("extract_ms", &BolcfBuildStats::extract_ms)
      .def_readonly("note", &BolcfBuildStats::note);

  py::class_<BolcfLocalizer, std::shared_ptr<BolcfLocalizer>>(m, "BolcfLocalizer",
                                                              "Extractor + vocabulary + index (map sections bolcf.*).")
      .def(py::init([](const LocalFeatureOptions& o, const std::shared_ptr<Vocabulary>& v) {
             return std::make_shared<BolcfLocalizer>(LocalFeatureExtractor::Create(o), v);
           }),
           py::arg("features"), py::arg("vocabulary"))
      .def_static(
          "build",
          [](const std::shared_ptr<Sequence>& s, const BolcfOptions& o, const std::shared_ptr<Vocabulary>& v) {
            BolcfBuildStats st;
            std::shared_ptr<BolcfLocalizer> l;
            {
              py::gil_scoped_release release;
              l = std::make_shared<BolcfLocalizer>(BolcfLocalizer::build(*s, o, v, &st));
            }
            return std::make_pair(l, st);
          },
          py::arg("sequence"), py::arg("options") = BolcfOptions{}, py::arg("vocabulary") = nullptr,
          "Indexes every frame; trains a vocabulary on them when none is given. Returns (localizer, stats).")
      .def(
          "add_image",
          [](BolcfLocalizer& l, int frame, const py::array& image) {
            const cv::Mat img = python::image_from_numpy(image);
            py::gil_scoped_release release;
            l.add_image(frame, img);
          },
          py::arg("frame"), py::arg("image"))
      .def(
          "localize",
          [](const BolcfLocalizer& l, const py::array& image, int top_r, bool exact, int exclude_frame, int exclusion,
             const std::optional<std::vector<int>>& allowed_frames, const std::optional<QueryOptions>& options) {
            const cv::Mat img = python::image_from_numpy(image);
            const QueryOptions o = make_query_options(options, top_r, exact, exclude_frame, exclusion, allowed_frames);
            py::gil_scoped_release release;
            return l.localize(img, o);
          },
          py::arg("image"), py::arg("top_r") = 10, py::arg("exact") = false, py::arg("exclude_frame") = -1,
          py::arg("exclusion") = 0, py::arg("allowed_frames") = py::none(), py::arg("options") = py::none())
      .def_property_readonly("index", [](const BolcfLocalizer& l) { return std::make_shared<BolcfIndex>(l.index()); },
                             "A copy of the index.")
      .def_property_readonly("dimension", [](const BolcfLocalizer& l) { return l.extractor().dimension(); })
      .def(
          "save",
          [](const BolcfLocalizer& l, const std::string& path) {
            MapFileWriter w;
            l.save(w);
            w.write(path);
          },
          py::arg("path"))
      .def_static(
          "load",
          [](const std::string& path, const std::string& vocabulary) {
            MapFileReader r(path);
            return std::make_shared<BolcfLocalizer>(BolcfLocalizer::load(r, vocabulary));
          },
          py::arg("path"), py::arg("vocabulary") = "");
}
