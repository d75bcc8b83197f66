// The report's figures as inline SVG (issue 14): a plot of series against round ticks, and Fig. 1b, the
// increments' axes on two orthographic views of the unit sphere. Every figure scales to the page's width
// (a viewBox, CSS width 100 %), names both axes with their units, and marks its data with class="datum" so
// that tests can find it.
#pragma once

#include <array>
#include <optional>
#include <string>
#include <vector>

namespace astrocal::report {

// Text for HTML and SVG (element content and attribute values).
std::string Escape(const std::string& s);

struct Series {
  std::string name, colour;
  std::vector<double> x, y;  // y empty: the band alone
  bool points = true;        // markers, else a line
  std::vector<double> band;  // optional: a band from −band[i] to +band[i] about zero at x[i] (shaded)
};

struct PlotOptions {
  std::string id{}, title{};
  std::string x_label{}, y_label{};  // with their units, e.g. "time, min"
  double height = 330;               // in viewBox units; the width is 1000
};

std::string Plot(const PlotOptions& options, const std::vector<Series>& series);

// Fig. 1b. Axes are lines (e ≡ −e): each view draws the end that faces it, a bundle as a whole.
using Axis3 = std::array<double, 3>;
inline double Dot(const Axis3& a, const Axis3& b) {
  return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}
struct SphereBundle {
  Axis3 axis{0, 0, 1};  // the bundle's mean axis (VF)
  std::string colour, name;
};
struct SphereAxis {
  Axis3 e{0, 0, 1};  // an increment's axis (VF), sign-aligned with its bundle
  int bundle = -1;   // index into bundles, or −1 (below φ_min)
};
struct SphereOptions {
  std::string id{}, title{};
  std::vector<SphereBundle> bundles{};
  std::vector<SphereAxis> axes{};
  std::optional<Axis3> worst_axis{};  // the §6 worst-determined axis (VF)
  bool condition_holds = false;       // names it the "worst" axis, else the "missing axis"
};

std::string SpherePlot(const SphereOptions& options);

// Legend entries (a swatch and a name each) in rows from (x, y), wrapped before max_x.
struct LegendEntry {
  std::string name, swatch_svg;  // swatch_svg: SVG elements in a 14 × 14 box at the origin
};
struct Legend {
  std::string svg;
  double height = 0;  // of its rows
};
Legend MakeLegend(double x, double y, double max_x, const std::vector<LegendEntry>& entries);
std::string Swatch(const std::string& colour);  // a filled square

}  // namespace astrocal::report
