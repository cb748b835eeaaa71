// sim_shadows_figure OUT.png|OUT.jpg [WIDTH=480] [FRAME...]
//
// Side by side, frames of the simulator's first lap rendered without and with cast sun
// shadows (the default clear-day lighting: sun at azimuth 35, elevation 40), one row per
// frame, and a third column with the noon sun (azimuth 120, elevation 60) for comparison.
#include <cstdio>
#include <iostream>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "changedet/sim.hpp"

using namespace changedet;

int main(int argc, char** argv) {
  if (argc < 2) {
    std::cerr << "usage: sim_shadows_figure OUT.png [WIDTH=480] [FRAME...]\n";
    return 2;
  }
  try {
    const std::string out = argv[1];
    const int w = argc > 2 ? std::stoi(argv[2]) : 480;
    CHANGEDET_CHECK(w >= 64 && w <= 2048, "WIDTH must be in 64..2048, got " << w);
    std::vector<int> frames;
    for (int i = 3; i < argc; ++i) frames.push_back(std::stoi(argv[i]));
    if (frames.empty()) frames = {100, 330};
    int last = 0;
    for (int f : frames) {
      CHANGEDET_CHECK(f >= 0 && f < 1500, "FRAME must be in the first lap (0..1499), got " << f);
      last = std::max(last, f);
    }
    sim::Options o;
    o.width = w;
    o.height = w * 3 / 4;
    o.fx = o.fy = 795.0 * w / 1024.0;
    o.frames = last + 1;
    o.noise_sigma = 0;
    const sim::Lighting day = sim::default_lighting()[0];
    sim::Lighting noon = sim::default_lighting()[2];
    std::vector<std::pair<std::string, sim::Lighting>> columns = {{"no shadows", day}, {"clear day: shadows", day}, {"noon: shadows", noon}};
    columns[0].second.shadows = false;
    const int label = 24;
    cv::Mat sheet(static_cast<int>(frames.size()) * (o.height + label), static_cast<int>(columns.size()) * o.width, CV_8UC3,
                  cv::Scalar(255, 255, 255));
    for (std::size_t c = 0; c < columns.size(); ++c) {
      o.lighting = {columns[c].second};
      const sim::Simulator s(o);
      for (std::size_t r = 0; r < frames.size(); ++r) {
        const sim::RenderedFrame f = s.render(0, frames[r]);
        const int y0 = static_cast<int>(r) * (o.height + label);
        f.image.copyTo(sheet(cv::Rect(static_cast<int>(c) * o.width, y0 + label, o.width, o.height)));
        char text[96];
        std::snprintf(text, sizeof text, "frame %d, %s", frames[r], columns[c].first.c_str());
        cv::putText(sheet, text, cv::Point(static_cast<int>(c) * o.width + 6, y0 + 17), cv::FONT_HERSHEY_SIMPLEX, 0.5,
                    cv::Scalar(0, 0, 0), 1, cv::LINE_AA);
      }
    }
    const bool jpg = out.size() > 4 && (out.substr(out.size() - 4) == ".jpg" || out.substr(out.size() - 5) == ".jpeg");
    const std::vector<int> params = jpg ? std::vector<int>{cv::IMWRITE_JPEG_QUALITY, 88} : std::vector<int>{cv::IMWRITE_PNG_COMPRESSION, 9};
    CHANGEDET_IO_CHECK(cv::imwrite(out, sheet, params), out << ": cannot write");
    std::cout << out << ": " << frames.size() << " frames x " << columns.size() << " lightings, " << sheet.cols << "x" << sheet.rows << "\n";
    return 0;
  } catch (const std::exception& e) {
    std::cerr << "sim_shadows_figure: " << e.what() << "\n";
    return 1;
  }
}
