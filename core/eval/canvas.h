// One drawing path for the plots: draw once on a Canvas (cairo, recorded), then Write renders the
// same drawing to PNG and to SVG, so the two files always show the same thing.
#pragma once

#include <memory>
#include <string>
#include <vector>

namespace rigloc {

struct Rgb {
  double r = 0, g = 0, b = 0;  // 0..1
  static Rgb Hex(unsigned rgb) {
    return {((rgb >> 16) & 0xFF) / 255.0, ((rgb >> 8) & 0xFF) / 255.0, (rgb & 0xFF) / 255.0};
  }
};

struct Point2 {
  double x = 0, y = 0;  // pixels, y down
};

class Canvas {
 public:
  // A white canvas of width x height pixels.
  Canvas(int width, int height);
  ~Canvas();
  Canvas(const Canvas&) = delete;
  Canvas& operator=(const Canvas&) = delete;

  void Line(Point2 a, Point2 b, Rgb color, double width);
  void Polyline(const std::vector<Point2>& points, Rgb color, double width);
  void Dot(Point2 center, double radius, Rgb color);
  void Rectangle(Point2 top_left, Point2 bottom_right, Rgb color, double width);
  // Text with its baseline starting at `at`, sans-serif of `size` pixels.
  void Text(const std::string& text, Point2 at, double size, Rgb color = {});

  // Writes PATH.png and PATH.svg (each through a temporary file renamed into place); throws
  // InputError naming the file that cannot be written.
  void Write(const std::string& path_without_extension) const;

 private:
  struct Cairo;
  int width_, height_;
  std::unique_ptr<Cairo> cairo_;
};

}  // namespace rigloc
