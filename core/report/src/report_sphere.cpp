// Fig. 1b (SPEC §6, the paper's Fig. 1b): the increments' axes in VF on two orthographic views of the unit
// sphere, equal in scale and aspect, so that every axis shows in both and none is clipped.
#include <fmt/format.h>

#include <cmath>
#include <limits>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "astrocal/report/ticks.h"
#include "report_svg.h"

namespace astrocal::report {

namespace {

Axis3 Scaled(const Axis3& a, double s) {
  return {a[0] * s, a[1] * s, a[2] * s};
}

constexpr double kRimTolerance = 0.02;  // |depth| below this counts as on the rim (drawn as facing)

struct View {
  Axis3 right, up, toward;
  const char *right_name, *up_name, *toward_name;
  double cx, cy, r;
  double X(const Axis3& e) const { return cx + r * Dot(e, right); }
  double Y(const Axis3& e) const { return cy - r * Dot(e, up); }
  // An axis is a line: the end that faces the viewer (or either on the rim: this one).
  Axis3 Facing(const Axis3& e) const { return Dot(e, toward) < -kRimTolerance ? Scaled(e, -1) : e; }
};

// A box on the figure (SVG pixels): a marker's or a label's.
struct Box {
  double x0, y0, x1, y1;
};
Box Around(double x, double y, double half) {
  return {x - half, y - half, x + half, y + half};
}
double Overlap(const Box& a, const Box& b) {
  const double w = std::min(a.x1, b.x1) - std::max(a.x0, b.x0),
               h = std::min(a.y1, b.y1) - std::max(a.y0, b.y0);
  return w > 0 && h > 0 ? w * h : 0;
}

// The labels of Fig. 1b (a bundle's "#k", the ✕'s name) beside their marker where they cover the least of any
// marker or label already placed, inside the view's frame: of sixteen places around the marker, at four
// distances, the nearest (then the first clockwise from upper right) that covers least. A label's box is
// estimated from its characters (bold 14 px: at most 9.5 px each; the font's line, 14 px above the baseline
// and 4 below).
class LabelPlacer {
 public:
  LabelPlacer(Box frame, std::vector<Box> markers) : frame_(frame), taken_(std::move(markers)) {}
  // An SVG <text> for `text` beside the marker at (x, y) of radius `clear`.
  std::string Place(double x, double y, double clear, const std::string& text, const std::string& cls,
                    const std::string& fill_attr) {
    const double w = 9.5 * static_cast<double>(CharCount(text)) + 2, h = 18;
    static constexpr double kDirections[16][2] = {
        {1, -1}, {1, -0.5}, {1, 0},  {1, 0.5},   {1, 1},   {0.5, 1},   {0, 1},  {-0.5, 1},
        {-1, 1}, {-1, 0.5}, {-1, 0}, {-1, -0.5}, {-1, -1}, {-0.5, -1}, {0, -1}, {0.5, -1}};
    Box best{x, y, x, y};  // a marker off the figure (not finite) keeps its label there too
    double best_cost = std::numeric_limits<double>::infinity();
    for (double gap : {2.0, 9.0, 18.0, 30.0}) {
      for (const auto& d : kDirections) {
        // The box's centre beside the marker, its nearest side `gap` beyond the marker's radius.
        const double cx = x + d[0] * (clear + gap + w / 2), cy = y + d[1] * (clear + gap + h / 2);
        const Box b{cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2};
        // Covering less wins first (any overlap costs more than the farthest place), then the nearer place.
        double cost = gap;
        for (const Box& t : taken_) cost += 1000 * Overlap(b, t);
        if (b.x0 < frame_.x0 || b.y0 < frame_.y0 || b.x1 > frame_.x1 || b.y1 > frame_.y1) cost += 1e6;
        if (cost < best_cost) best_cost = cost, best = b;
      }
    }
    taken_.push_back(best);
    return fmt::format("<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"{}\"{} text-anchor=\"middle\">{}</text>",
                       (best.x0 + best.x1) / 2, best.y0 + 14, cls, fill_attr, text);
  }

 private:
  static size_t CharCount(const std::string& utf8) {
    size_t n = 0;
    for (unsigned char c : utf8) n += (c & 0xC0) != 0x80;
    return n;
  }
  Box frame_;
  std::vector<Box> taken_;
};

std::string Cross(double x, double y, double s, const char* cls) {
  return fmt::format("<path class=\"{}\" d=\"M{:.1f} {:.1f}L{:.1f} {:.1f}M{:.1f} {:.1f}L{:.1f} {:.1f}\"/>",
                     cls, x - s, y - s, x + s, y + s, x - s, y + s, x + s, y - s);
}

// The great circle of axes perpendicular to w, its half that faces the viewer (as lines, the far half holds
// the same axes): one polyline per run of facing points.
std::string PerpendicularCircle(const View& v, const Axis3& w) {
  Axis3 a = std::abs(w[0]) < 0.9 ? Axis3{1, 0, 0} : Axis3{0, 1, 0};
  const double d = Dot(a, w);
  a = {a[0] - d * w[0], a[1] - d * w[1], a[2] - d * w[2]};
  a = Scaled(a, 1.0 / std::sqrt(Dot(a, a)));
  const Axis3 b{w[1] * a[2] - w[2] * a[1], w[2] * a[0] - w[0] * a[2], w[0] * a[1] - w[1] * a[0]};
  std::string out, run;
  const auto flush = [&] {
    if (!run.empty()) out += "<polyline class=\"perp\" points=\"" + run + "\"/>";
    run.clear();
  };
  for (int i = 0; i <= 360; ++i) {
    const double t = 2.0 * 3.14159265358979323846 * i / 360;
    const Axis3 p{std::cos(t) * a[0] + std::sin(t) * b[0], std::cos(t) * a[1] + std::sin(t) * b[1],
                  std::cos(t) * a[2] + std::sin(t) * b[2]};
    if (Dot(p, v.toward) < -kRimTolerance) {
      flush();
      continue;
    }
    run += fmt::format("{:.1f},{:.1f} ", v.X(p), v.Y(p));
  }
  flush();
  return out;
}

std::string DrawView(const View& v, const SphereOptions& o, const Ticks& ticks) {
  const double l = v.cx - v.r, t = v.cy - v.r, s = 2 * v.r;
  std::string svg = fmt::format(
      "<rect x=\"{:.1f}\" y=\"{:.1f}\" width=\"{:.1f}\" height=\"{:.1f}\" class=\"frame\"/>"
      "<circle cx=\"{:.1f}\" cy=\"{:.1f}\" r=\"{:.1f}\" class=\"sphere\"/>",
      l, t, s, s, v.cx, v.cy, v.r);
  for (double deg : {30.0, 60.0}) {  // circles at 30° and 60° from the view's axis
    const double rr = v.r * std::sin(deg * 3.14159265358979323846 / 180);
    svg += fmt::format(
        "<circle cx=\"{:.1f}\" cy=\"{:.1f}\" r=\"{:.1f}\" class=\"grid\"/>"
        "<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"grat\">{:.0f}°</text>",
        v.cx, v.cy, rr, v.cx + 0.7071 * rr + 3, v.cy - 0.7071 * rr - 3, deg);
  }
  svg += fmt::format(
      "<line x1=\"{:.1f}\" x2=\"{:.1f}\" y1=\"{:.1f}\" y2=\"{:.1f}\" class=\"grid\"/>"
      "<line x1=\"{:.1f}\" x2=\"{:.1f}\" y1=\"{:.1f}\" y2=\"{:.1f}\" class=\"grid\"/>"
      "<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"grat\" text-anchor=\"end\">+{}</text>"
      "<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"grat\" text-anchor=\"end\">+{}</text>"
      "<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"grat\">+{} points at you</text>",
      l, l + s, v.cy, v.cy, v.cx, v.cx, t, t + s, v.cx + v.r - 4, v.cy + 16, v.right_name, v.cx - 5, t + 14,
      v.up_name, l + 6, t + s - 8, v.toward_name);
  for (double u : ticks.values) {
    const std::string label = TickLabel(u, ticks.decimals);
    svg += fmt::format(
        "<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"tick x\" text-anchor=\"middle\">{}</text>"
        "<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"tick y\" text-anchor=\"end\">{}</text>"
        "<line x1=\"{:.1f}\" x2=\"{:.1f}\" y1=\"{:.1f}\" y2=\"{:.1f}\" class=\"tickmark\"/>"
        "<line x1=\"{:.1f}\" x2=\"{:.1f}\" y1=\"{:.1f}\" y2=\"{:.1f}\" class=\"tickmark\"/>",
        v.cx + v.r * u, t + s + 18, label, l - 8, v.cy - v.r * u + 4.5, label, v.cx + v.r * u, v.cx + v.r * u,
        t + s, t + s + 5, l - 5, l, v.cy - v.r * u, v.cy - v.r * u);
  }
  svg += fmt::format(
      "<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"axis-label x\" text-anchor=\"middle\">{} component of the "
      "unit axis</text><text x=\"{:.1f}\" y=\"{:.1f}\" class=\"axis-label y\" text-anchor=\"middle\" "
      "transform=\"rotate(-90 {:.1f} {:.1f})\">{} component of the unit axis</text>",
      v.cx, t + s + 42, v.right_name, l - 48, v.cy, l - 48, v.cy, v.up_name);
  if (o.worst_axis) svg += PerpendicularCircle(v, *o.worst_axis);
  // The view's own words are markers too (12 px: at most 7.5 px a character, 12 above the baseline, 4 below).
  std::vector<Box> markers;
  const auto words = [&markers](double x, double y, size_t chars, bool anchor_end) {
    const double w = 7.5 * static_cast<double>(chars);
    markers.push_back({anchor_end ? x - w : x, y - 12, anchor_end ? x : x + w, y + 4});
  };
  for (double deg : {30.0, 60.0}) {
    const double rr = v.r * std::sin(deg * 3.14159265358979323846 / 180);
    words(v.cx + 0.7071 * rr + 3, v.cy - 0.7071 * rr - 3, 3, false);
  }
  words(v.cx + v.r - 4, v.cy + 16, 1 + std::string_view(v.right_name).size(), true);
  words(v.cx - 5, t + 14, 1 + std::string_view(v.up_name).size(), true);
  words(l + 6, t + s - 8, 16 + std::string_view(v.toward_name).size(), false);
  for (const SphereAxis& a : o.axes) {  // a bundle turns as a whole, so that it stays together
    const Axis3 ref = a.bundle >= 0 ? o.bundles[static_cast<size_t>(a.bundle)].axis : a.e;
    const Axis3 e = Dot(ref, v.toward) < -kRimTolerance ? Scaled(a.e, -1) : a.e;
    const bool far = Dot(e, v.toward) < -kRimTolerance;
    const std::string colour = a.bundle >= 0 ? o.bundles[static_cast<size_t>(a.bundle)].colour : "#999";
    svg += fmt::format(
        "<circle class=\"datum\" cx=\"{:.1f}\" cy=\"{:.1f}\" r=\"3.5\" fill=\"{}\" stroke=\"{}\" "
        "fill-opacity=\"{}\"/>",
        v.X(e), v.Y(e), colour, colour, far ? "0" : "0.8");
    markers.push_back(Around(v.X(e), v.Y(e), 4));
  }
  constexpr double kRing = 11.5, kCross = 9.5;  // a bundle's ring and the ✕, with their strokes
  for (const SphereBundle& b : o.bundles) {
    const Axis3 e = v.Facing(b.axis);
    svg += fmt::format("<circle class=\"bundle\" cx=\"{:.1f}\" cy=\"{:.1f}\" r=\"10\" stroke=\"{}\"/>",
                       v.X(e), v.Y(e), b.colour);
    markers.push_back(Around(v.X(e), v.Y(e), kRing));
  }
  std::optional<Axis3> worst;
  if (o.worst_axis) {
    worst = v.Facing(*o.worst_axis);
    svg += Cross(v.X(*worst), v.Y(*worst), 8, "worst");
    markers.push_back(Around(v.X(*worst), v.Y(*worst), kCross));
  }
  // The labels last, on top, each where it covers no marker (the ✕'s name first: it is the longest).
  LabelPlacer labels({l + 2, t + 2, l + s - 2, t + s - 2}, std::move(markers));
  if (worst)
    svg += labels.Place(v.X(*worst), v.Y(*worst), kCross, o.condition_holds ? "worst" : "missing axis",
                        "worst-name", "");
  for (size_t b = 0; b < o.bundles.size(); ++b) {
    const Axis3 e = v.Facing(o.bundles[b].axis);
    svg += labels.Place(v.X(e), v.Y(e), kRing, fmt::format("#{}", b + 1), "bundle-name",
                        fmt::format(" fill=\"{}\"", o.bundles[b].colour));
  }
  return svg;
}

}  // namespace

std::string SpherePlot(const SphereOptions& o) {
  const double W = 1000, r = 200;
  std::vector<LegendEntry> entries;
  for (const SphereBundle& b : o.bundles)
    entries.push_back(
        {b.name,
         fmt::format("<circle cx=\"7\" cy=\"7\" r=\"5.5\" class=\"bundle\" stroke=\"{}\"/>", b.colour)});
  bool small = false;
  for (const SphereAxis& a : o.axes) small = small || a.bundle < 0;
  if (small) entries.push_back({"increment below φ_min", Swatch("#999")});
  if (o.worst_axis) {
    entries.push_back({o.condition_holds ? "worst-determined axis (§6)"
                                         : "missing axis (§6): the rotation about it is not determined",
                       Cross(7, 7, 5, "worst")});
    entries.push_back({o.condition_holds ? "axes ⊥ to it" : "axes ⊥ to it: turn the unit about one of these",
                       "<line x1=\"0\" x2=\"14\" y1=\"7\" y2=\"7\" class=\"perp\"/>"});
  }
  const Legend legend = MakeLegend(90, 30, W - 10, entries);
  const double cy = 36 + legend.height + 12 + r, H = cy + r + 62;
  const View a{{1, 0, 0}, {0, 1, 0}, {0, 0, 1}, "x_VF", "y_VF", "z_VF (boresight)", 290, cy, r};
  const View b{{0, 1, 0}, {0, 0, 1}, {1, 0, 0}, "y_VF", "z_VF", "x_VF", 790, cy, r};
  const Ticks ticks = NiceTicks(-1, 1, 4);
  return fmt::format(
             "<svg id=\"{}\" class=\"figure\" xmlns=\"http://www.w3.org/2000/svg\" viewBox=\"0 0 {} {:.0f}\" "
             "role=\"img\" aria-label=\"{}\"><text x=\"90\" y=\"20\" class=\"title\">{}</text>{}",
             o.id, W, H, Escape(o.title), Escape(o.title), legend.svg) +
         DrawView(a, o, ticks) + DrawView(b, o, ticks) + "</svg>\n";
}

}  // namespace astrocal::report
