// sim_contact_sheet DATASET OUT.png [N] [THUMB_WIDTH]
//
// A contact sheet of a `changedet simulate` dataset: for N tasks, the map frame that shows
// the query's place (top row) and the query (bottom row), with every object's visible box
// (thin: green parked cars, blue cars, yellow pedestrians) and the task's change boxes
// (thick red). Works for loop and pair datasets.
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <string>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/core.hpp"

using namespace changedet;

namespace {

cv::Scalar class_colour(const std::string& c) {
  if (c == "parked_car") return {60, 200, 60};
  if (c == "car") return {255, 120, 40};
  return {40, 220, 255};
}

void draw_objects(cv::Mat& img, const Json& list, double scale) {
  for (const Json& o : list.as_array()) {
    const auto& b = o.at("box").as_array();
    const cv::Point p0(static_cast<int>(b[0].as_number() * scale), static_cast<int>(b[1].as_number() * scale));
    const cv::Point p1(static_cast<int>(b[2].as_number() * scale) - 1, static_cast<int>(b[3].as_number() * scale) - 1);
    if ((p1.x - p0.x) * (p1.y - p0.y) < 9) continue;
    cv::rectangle(img, p0, p1, class_colour(o.at("class").as_string()), 1, cv::LINE_AA);
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::cerr << "usage: sim_contact_sheet DATASET OUT.png [N=4] [THUMB_WIDTH=320]\n";
    return 2;
  }
  try {
    const std::string dir = argv[1], out = argv[2];
    const int n = argc > 3 ? std::stoi(argv[3]) : 4;
    const int tw = argc > 4 ? std::stoi(argv[4]) : 320;
    CHANGEDET_CHECK(n >= 1 && n <= 16, "N must be in 1..16, got " << n);
    const Json tasks = Json::parse_file(dir + "/tasks.json");
    const Json objects = Json::parse_file(dir + "/objects.json");
    const auto& ts = tasks.at("tasks").as_array();
    CHANGEDET_RUNTIME(!ts.empty(), dir << "/tasks.json: no tasks");
    const bool pair = tasks.contains("mode") && tasks.at("mode").as_string() == "pair";
    const Json& map_frames = objects.at("frames");
    const Json* query_frames = pair ? &objects.at("query_frames") : &map_frames;
    const double W = static_cast<double>(objects.at("width").as_number());
    const double scale = tw / W;
    const int th = static_cast<int>(objects.at("height").as_number() * scale);
    const std::string ext = std::filesystem::path(ts[0].at("query").as_string()).extension().string();
    cv::Mat sheet(2 * th + 30, n * tw, CV_8UC3, cv::Scalar(255, 255, 255));
    for (int k = 0; k < n; ++k) {
      const Json& t = ts[static_cast<std::size_t>(k) * ts.size() / n];
      const std::string q = t.at("query").as_string();
      const int qi = std::stoi(std::filesystem::path(q).stem().string());
      const auto& refs = t.at("reference_frames").as_array();
      const int ri = static_cast<int>(refs.empty() ? t.at("query_frame").as_int() : refs[0].as_int());
      char name[32];
      std::snprintf(name, sizeof name, "%06d%s", ri, ext.c_str());
      cv::Mat a = cv::imread(dir + "/images/" + name), b = cv::imread(dir + "/" + q);
      CHANGEDET_IO_CHECK(!a.empty() && !b.empty(), dir << ": cannot read frame " << ri << " or " << q);
      cv::resize(a, a, cv::Size(tw, th), 0, 0, cv::INTER_AREA);
      cv::resize(b, b, cv::Size(tw, th), 0, 0, cv::INTER_AREA);
      // smooth the sensor noise so the PNG stays small (docs images <= 300 KB)
      cv::bilateralFilter(a.clone(), a, 5, 30, 3);
      cv::bilateralFilter(b.clone(), b, 5, 30, 3);
      draw_objects(a, map_frames.at(static_cast<std::size_t>(ri)), scale);
      draw_objects(b, query_frames->at(static_cast<std::size_t>(qi)), scale);
      for (const Json& c : t.at("changes").as_array()) {
        const auto& v = c.as_array();
        cv::rectangle(b, cv::Point(static_cast<int>(v[0].as_number() * scale), static_cast<int>(v[1].as_number() * scale)),
                      cv::Point(static_cast<int>(v[2].as_number() * scale) - 1, static_cast<int>(v[3].as_number() * scale) - 1),
                      cv::Scalar(0, 0, 255), 2, cv::LINE_AA);
      }
      a.copyTo(sheet(cv::Rect(k * tw, 0, tw, th)));
      b.copyTo(sheet(cv::Rect(k * tw, th + 30, tw, th)));
      char label[96];
      std::snprintf(label, sizeof label, pair ? "map %d / query %d" : "frame %d / frame %d", ri, qi);
      cv::putText(sheet, label, cv::Point(k * tw + 6, th + 20), cv::FONT_HERSHEY_SIMPLEX, 0.45, cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
    }
    // Fewer grey levels compress better in PNG; the thumbnails stay legible.
    cv::Mat q8 = sheet / 16 * 16 + cv::Scalar(8, 8, 8);
    CHANGEDET_IO_CHECK(cv::imwrite(out, q8, {cv::IMWRITE_PNG_COMPRESSION, 9}), out << ": cannot write");
    std::cout << out << ": " << n << " tasks, " << (pair ? "pair" : "loop") << " dataset " << dir << "\n";
    return 0;
  } catch (const std::exception& e) {
    std::cerr << "sim_contact_sheet: " << e.what() << "\n";
    return 1;
  }
}
