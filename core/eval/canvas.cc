#include "core/eval/canvas.h"

#include <cairo-svg.h>
#include <cairo.h>

#include <cstdio>

#include "core/util/error.h"

namespace rigloc {

struct Canvas::Cairo {
  cairo_surface_t* recording = nullptr;
  cairo_t* cr = nullptr;
  ~Cairo() {
    if (cr) cairo_destroy(cr);
    if (recording) cairo_surface_destroy(recording);
  }
};

Canvas::Canvas(int width, int height) : width_(width), height_(height), cairo_(std::make_unique<Cairo>()) {
  RIGLOC_ASSERT(width > 0 && height > 0);
  const cairo_rectangle_t extents{0, 0, static_cast<double>(width), static_cast<double>(height)};
  cairo_->recording = cairo_recording_surface_create(CAIRO_CONTENT_COLOR_ALPHA, &extents);
  cairo_->cr = cairo_create(cairo_->recording);
  cairo_set_source_rgb(cairo_->cr, 1, 1, 1);
  cairo_paint(cairo_->cr);
  cairo_set_line_join(cairo_->cr, CAIRO_LINE_JOIN_ROUND);
  cairo_set_line_cap(cairo_->cr, CAIRO_LINE_CAP_ROUND);
  cairo_select_font_face(cairo_->cr, "sans-serif", CAIRO_FONT_SLANT_NORMAL, CAIRO_FONT_WEIGHT_NORMAL);
}

Canvas::~Canvas() = default;

void Canvas::Line(Point2 a, Point2 b, Rgb color, double width) { Polyline({a, b}, color, width); }

void Canvas::Polyline(const std::vector<Point2>& points, Rgb color, double width) {
  if (points.size() < 2) return;
  cairo_t* cr = cairo_->cr;
  cairo_move_to(cr, points[0].x, points[0].y);
  for (size_t i = 1; i < points.size(); ++i) cairo_line_to(cr, points[i].x, points[i].y);
  cairo_set_source_rgb(cr, color.r, color.g, color.b);
  cairo_set_line_width(cr, width);
  cairo_stroke(cr);
}

void Canvas::Dot(Point2 center, double radius, Rgb color) {
  cairo_t* cr = cairo_->cr;
  cairo_new_sub_path(cr);
  cairo_arc(cr, center.x, center.y, radius, 0, 2 * 3.14159265358979323846);
  cairo_set_source_rgb(cr, color.r, color.g, color.b);
  cairo_fill(cr);
}

void Canvas::Rectangle(Point2 top_left, Point2 bottom_right, Rgb color, double width) {
  cairo_t* cr = cairo_->cr;
  cairo_rectangle(cr, top_left.x, top_left.y, bottom_right.x - top_left.x, bottom_right.y - top_left.y);
  cairo_set_source_rgb(cr, color.r, color.g, color.b);
  cairo_set_line_width(cr, width);
  cairo_stroke(cr);
}

void Canvas::Text(const std::string& text, Point2 at, double size, Rgb color) {
  cairo_t* cr = cairo_->cr;
  cairo_set_font_size(cr, size);
  cairo_set_source_rgb(cr, color.r, color.g, color.b);
  cairo_move_to(cr, at.x, at.y);
  cairo_show_text(cr, text.c_str());  // cairo escapes it in the SVG
  cairo_new_path(cr);
}

namespace {

// Paints the recording onto `target` and finishes it; the status of both.
cairo_status_t Render(cairo_surface_t* recording, cairo_surface_t* target) {
  cairo_t* cr = cairo_create(target);
  cairo_set_source_surface(cr, recording, 0, 0);
  cairo_paint(cr);
  const cairo_status_t status = cairo_status(cr);
  cairo_destroy(cr);
  return status;
}

void Commit(const std::string& temporary, const std::string& path, cairo_status_t status) {
  if (status != CAIRO_STATUS_SUCCESS) {
    std::remove(temporary.c_str());
    ThrowInputError("cannot write ", path, ": ", cairo_status_to_string(status));
  }
  RIGLOC_CHECK_INPUT(std::rename(temporary.c_str(), path.c_str()) == 0, "cannot write ", path);
}

}  // namespace

void Canvas::Write(const std::string& path_without_extension) const {
  cairo_surface_flush(cairo_->recording);
  {
    const std::string path = path_without_extension + ".png", temporary = path + ".tmp";
    cairo_surface_t* image = cairo_image_surface_create(CAIRO_FORMAT_RGB24, width_, height_);
    cairo_status_t status = Render(cairo_->recording, image);
    if (status == CAIRO_STATUS_SUCCESS) status = cairo_surface_write_to_png(image, temporary.c_str());
    cairo_surface_destroy(image);
    Commit(temporary, path, status);
  }
  {
    const std::string path = path_without_extension + ".svg", temporary = path + ".tmp";
    cairo_surface_t* svg = cairo_svg_surface_create(temporary.c_str(), width_, height_);
    cairo_status_t status = cairo_surface_status(svg);
    if (status == CAIRO_STATUS_SUCCESS) status = Render(cairo_->recording, svg);
    cairo_surface_finish(svg);
    if (status == CAIRO_STATUS_SUCCESS) status = cairo_surface_status(svg);
    cairo_surface_destroy(svg);
    Commit(temporary, path, status);
  }
}

}  // namespace rigloc
