#include "report_svg.h"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>

#include "astrocal/report/ticks.h"

namespace astrocal::report {

namespace {

constexpr double kWidth = 1000;

// Characters (code points) of UTF-8 text, for a legend's layout.
size_t Utf8Length(const std::string& s) {
  return static_cast<size_t>(std::count_if(
      s.begin(), s.end(), [](char c) { return (static_cast<unsigned char>(c) & 0xC0) != 0x80; }));
}

}  // namespace

std::string Escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    switch (c) {
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '&':
        out += "&amp;";
        break;
      case '"':
        out += "&quot;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

std::string Swatch(const std::string& colour) {
  return fmt::format("<rect x=\"1\" y=\"1\" width=\"12\" height=\"12\" fill=\"{}\"/>", colour);
}

Legend MakeLegend(double x0, double y0, double max_x, const std::vector<LegendEntry>& entries) {
  Legend legend;
  double x = x0, y = y0;
  for (const LegendEntry& e : entries) {
    const double w = 22 + 7.4 * static_cast<double>(Utf8Length(e.name)) + 18;
    if (x > x0 && x + w > max_x) x = x0, y += 20;
    legend.svg += fmt::format(
        "<g class=\"legend\" transform=\"translate({:.1f} {:.1f})\">{}<text x=\"20\" y=\"12\">{}</text></g>",
        x, y, e.swatch_svg, Escape(e.name));
    x += w;
  }
  legend.height = entries.empty() ? 0 : y - y0 + 20;
  return legend;
}

std::string Plot(const PlotOptions& o, const std::vector<Series>& series) {
  double x0 = 1e300, x1 = -1e300, y0 = 1e300, y1 = -1e300;
  for (const Series& s : series)
    for (size_t i = 0; i < s.x.size(); ++i) {
      const double b = i < s.band.size() ? s.band[i] : 0.0, y = i < s.y.size() ? s.y[i] : 0.0;
      x0 = std::min(x0, s.x[i]), x1 = std::max(x1, s.x[i]);
      y0 = std::min({y0, y, -b}), y1 = std::max({y1, y, b});
    }
  if (x0 > x1) x0 = 0, x1 = 1, y0 = 0, y1 = 1;
  const Ticks xt = NiceTicks(x0, x1, 10), yt = NiceTicks(y0, y1, 5);
  std::vector<LegendEntry> entries;
  for (const Series& s : series)
    entries.push_back(
        {s.name, s.y.empty() ? fmt::format("<g class=\"band\">{}</g>", Swatch(s.colour)) : Swatch(s.colour)});
  const double W = kWidth, L = 86, R = 24, B = 56;
  const Legend legend = MakeLegend(L, 30, W - R, entries);
  const double T = 36 + legend.height, H = std::max(o.height, T + B + 120);
  const auto X = [&](double x) { return L + (x - xt.lo) / (xt.hi - xt.lo) * (W - L - R); };
  const auto Y = [&](double y) { return H - B - (y - yt.lo) / (yt.hi - yt.lo) * (H - T - B); };
  std::string svg = fmt::format(
      "<svg id=\"{}\" class=\"figure\" xmlns=\"http://www.w3.org/2000/svg\" viewBox=\"0 0 {} {}\" "
      "role=\"img\" aria-label=\"{}\"><text x=\"{}\" y=\"20\" class=\"title\">{}</text>{}",
      o.id, W, H, Escape(o.title), L, Escape(o.title), legend.svg);
  for (double v : yt.values)
    svg += fmt::format(
        "<line x1=\"{:.1f}\" x2=\"{:.1f}\" y1=\"{:.1f}\" y2=\"{:.1f}\" class=\"grid\"/>"
        "<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"tick y\" text-anchor=\"end\">{}</text>",
        L, W - R, Y(v), Y(v), L - 8, Y(v) + 4.5, TickLabel(v, yt.decimals));
  for (double v : xt.values)
    svg += fmt::format(
        "<line x1=\"{:.1f}\" x2=\"{:.1f}\" y1=\"{:.1f}\" y2=\"{:.1f}\" class=\"grid\"/>"
        "<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"tick x\" text-anchor=\"middle\">{}</text>",
        X(v), X(v), T, H - B, X(v), H - B + 18, TickLabel(v, xt.decimals));
  if (yt.lo < 0 && yt.hi > 0)
    svg += fmt::format("<line x1=\"{:.1f}\" x2=\"{:.1f}\" y1=\"{:.1f}\" y2=\"{:.1f}\" class=\"zero\"/>", L,
                       W - R, Y(0), Y(0));
  for (const Series& s : series) {
    if (s.band.empty()) continue;  // the band about zero: upper edge forward, lower edge back
    std::string pts;
    for (size_t i = 0; i < s.x.size(); ++i) pts += fmt::format("{:.1f},{:.1f} ", X(s.x[i]), Y(s.band[i]));
    for (size_t i = s.x.size(); i-- > 0;) pts += fmt::format("{:.1f},{:.1f} ", X(s.x[i]), Y(-s.band[i]));
    svg += fmt::format("<polygon class=\"band\" points=\"{}\" fill=\"{}\"/>", pts, s.colour);
  }
  for (const Series& s : series) {
    if (s.y.empty()) continue;
    if (s.points) {
      for (size_t i = 0; i < s.x.size(); ++i)
        svg += fmt::format("<circle class=\"datum\" cx=\"{:.1f}\" cy=\"{:.1f}\" r=\"3.2\" fill=\"{}\"/>",
                           X(s.x[i]), Y(s.y[i]), s.colour);
    } else {
      std::string pts;
      for (size_t i = 0; i < s.x.size(); ++i) pts += fmt::format("{:.1f},{:.1f} ", X(s.x[i]), Y(s.y[i]));
      svg += fmt::format(
          "<polyline class=\"datum\" points=\"{}\" fill=\"none\" stroke=\"{}\" stroke-width=\"1.8\"/>", pts,
          s.colour);
    }
  }
  svg += fmt::format(
      "<rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" class=\"frame\"/>"
      "<text x=\"{:.1f}\" y=\"{:.1f}\" class=\"axis-label x\" text-anchor=\"middle\">{}</text>"
      "<text x=\"18\" y=\"{:.1f}\" class=\"axis-label y\" transform=\"rotate(-90 18 {:.1f})\" "
      "text-anchor=\"middle\">{}</text>",
      L, T, W - L - R, H - T - B, (L + W - R) / 2, H - 12, Escape(o.x_label), (T + H - B) / 2,
      (T + H - B) / 2, Escape(o.y_label));
  return svg + "</svg>\n";
}

}  // namespace astrocal::report
