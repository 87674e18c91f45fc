// The plots' one drawing path (core/eval/canvas.h): the same drawing as PNG and SVG.
#include <gtest/gtest.h>

#include <cairo.h>

#include <cmath>
#include <fstream>
#include <sstream>

#include "core/eval/canvas.h"
#include "core/eval/chart.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {

std::string ReadAll(const std::string& path) {
  std::ifstream in(path);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

TEST(CanvasTest, PngAndSvgShowTheSameDrawing) {
  const std::string dir = test::MakeTempDir("canvas");
  Canvas canvas(200, 100);
  canvas.Dot({50, 50}, 10, Rgb::Hex(0xdc0000));
  canvas.Line({100, 10}, {190, 10}, Rgb::Hex(0x0050c8), 3);
  canvas.Text("a <label> & 'quotes'", {10, 95}, 12);
  canvas.Write(dir + "/plot");
  // The PNG: its size, and the dot's red at its centre, white far from everything.
  cairo_surface_t* png = cairo_image_surface_create_from_png((dir + "/plot.png").c_str());
  ASSERT_EQ(cairo_surface_status(png), CAIRO_STATUS_SUCCESS);
  EXPECT_EQ(cairo_image_surface_get_width(png), 200);
  EXPECT_EQ(cairo_image_surface_get_height(png), 100);
  const unsigned char* data = cairo_image_surface_get_data(png);
  const int stride = cairo_image_surface_get_stride(png);
  auto pixel = [&](int x, int y) { return *reinterpret_cast<const uint32_t*>(data + y * stride + 4 * x) & 0xFFFFFF; };
  EXPECT_EQ(pixel(50, 50), 0xdc0000u);
  EXPECT_EQ(pixel(150, 60), 0xffffffu);
  EXPECT_EQ(pixel(150, 10), 0x0050c8u);
  cairo_surface_destroy(png);
  // The SVG: a document of the same size, drawing the same colours.
  const std::string svg = ReadAll(dir + "/plot.svg");
  EXPECT_NE(svg.find("<svg"), std::string::npos);
  EXPECT_NE(svg.find("viewBox=\"0 0 200 100\""), std::string::npos) << svg.substr(0, 300);
  EXPECT_NE(svg.find("rgb(86.27451%,0%,0%)"), std::string::npos);  // the dot's 0xdc0000
  EXPECT_NE(svg.find("</svg>"), std::string::npos);
}

TEST(CanvasTest, UnwritablePathsAreNamed) {
  Canvas canvas(10, 10);
  test::ExpectInputError([&] { canvas.Write("/nonexistent-dir/plot"); }, {"cannot write /nonexistent-dir/plot.png"});
}

TEST(CanvasTest, ChartsWriteBothFiles) {
  const std::string dir = test::MakeTempDir("chart");
  ChartPanel panel;
  panel.y_label = "latency <ms>";
  panel.y_max = 10;
  panel.series = {{"p50", {{1, 2}, {4, 3}, {16, 8}}}, {"p99 & more", {{1, 5}, {4, std::nan("")}, {16, 9}}}};
  PlotChart(dir + "/chart", "load: 'title' <with> & marks", "vehicles", true, {panel});
  EXPECT_GT(ReadAll(dir + "/chart.png").size(), 1000u);
  EXPECT_NE(ReadAll(dir + "/chart.svg").find("</svg>"), std::string::npos);
}

}  // namespace
}  // namespace rigloc
