// A unit type's report (SPEC §20, issue 28 item 4): `astrocal report --type UNIT_TYPE`.
#include <fmt/format.h>

#include <algorithm>

#include "astrocal/core/version.h"
#include "astrocal/report/report.h"
#include "report_svg.h"

namespace astrocal::report {

namespace {

using nlohmann::json;

double Number(const json& j, const char* key) {
  const auto it = j.find(key);
  return it != j.end() && it->is_number() ? it->get<double>() : 0.0;
}

const char* SeriesTitle(const std::string& series) {
  if (series == "beta_psi_arcsec") return "ψ less the type's mean";
  if (series == "beta_theta_arcsec") return "ϑ less the type's mean";
  if (series == "beta_gamma_arcsec") return "γ less the type's mean";
  if (series == "sigma_total_arcsec") return "σ_total (√trace P_β,total)";
  return "?";
}

// One chart: the units as points, the centre line and the ±3σ limits as lines across the units.
std::string ChartFigure(const json& chart, const std::vector<std::string>& serials, int index) {
  const std::string series = chart.value("series", "");
  std::vector<double> x, y;
  for (const json& v : chart.value("values", json::array())) {
    x.push_back(static_cast<double>(x.size() + 1));
    y.push_back(v.is_number() ? v.get<double>() : 0.0);
  }
  if (x.empty()) return "";
  const double first = 1.0, last = std::max(2.0, x.back());
  const auto across = [&](const std::string& name, const std::string& colour, double value) {
    return Series{name, colour, {first, last}, {value, value}, false, {}};
  };
  std::vector<Series> lines = {Series{"units", "#1f5fa8", x, y, true, {}},
                               across("centre", "#555555", Number(chart, "center")),
                               across("−3σ limit", "#c0392b", Number(chart, "lower")),
                               across("+3σ limit", "#c0392b", Number(chart, "upper"))};
  PlotOptions o;
  o.id = "type-chart-" + series;
  o.title = fmt::format("Chart {}: {} (″), limits from the first {} units", index, SeriesTitle(series),
                        static_cast<int>(Number(chart, "baseline")));
  o.x_label = "unit, in stored order";
  o.y_label = "″";
  o.height = 300;
  std::string rules;
  for (const json& f : chart.value("fired", json::array())) {
    const int at = static_cast<int>(Number(f, "first_index"));
    rules += fmt::format(
        "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>", Escape(f.value("rule", "")), at + 1,
        Escape(at >= 0 && at < static_cast<int>(serials.size()) ? serials[static_cast<size_t>(at)] : ""),
        static_cast<int>(Number(f, "count")));
  }
  return "<figure>" + Plot(o, lines) +
         fmt::format(
             "<figcaption>centre {:.2f}″, σ {:.2f}″ (moving range {:.2f}″ / 1.128), limits {:.2f} … {:.2f}″; "
             "moving range upper limit {:.2f}″.</figcaption></figure>",
             Number(chart, "center"), Number(chart, "sigma"), Number(chart, "mr_center"),
             Number(chart, "lower"), Number(chart, "upper"), Number(chart, "mr_upper")) +
         (rules.empty() ? "<p><span class=\"status ok\">in control</span> no Western Electric rule fired</p>"
                        : "<table data-chart=\"" + Escape(series) +
                              "\"><tr><th>rule that fired</th><th>first at unit</th><th>serial</th><th>units "
                              "completing it</th></tr>" +
                              rules + "</table>");
}

}  // namespace

std::string RenderTypeReportHtml(const json& t, const ReportContext& context) {
  const std::string name = Escape(t.value("unit_type", ""));
  std::vector<std::string> serials;
  for (const json& s : t.value("serials", json::array()))
    serials.push_back(s.is_string() ? s.get<std::string>() : "");
  const json mean = t.value("beta_mean_deg", json::array()),
             spread = t.value("beta_spread_arcsec", json::array());
  const auto triple = [](const json& v, const char* format) {
    return v.size() == 3
               ? fmt::format(fmt::runtime(format), v[0].get<double>(), v[1].get<double>(), v[2].get<double>())
               : std::string("—");
  };
  std::string html =
      "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">"
      "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
      "<title>astrocal unit type report " +
      name + "</title><style>" + kReportStyle + "</style></head><body>";
  html += "<h1>Unit type report — " + name + "</h1><table class=\"head\">";
  html += "<tr><th>made by</th><td>astrocal " + std::string(kVersion) + "</td></tr>";
  html += "<tr><th>written (UTC)</th><td>" +
          Escape(context.generated_utc.empty() ? UtcNow() : context.generated_utc) + "</td></tr>";
  html += "<tr><th>source</th><td>" + Escape(context.source) + "</td></tr>";
  html += fmt::format(
      "<tr><th>units</th><td>{} (the latest calibration of each, in stored order; {} in the robust "
      "estimate of SPEC §19)</td></tr>",
      static_cast<int>(Number(t, "units")), static_cast<int>(Number(t, "units_inlying")));
  html += "<tr><th>the type's β (ψ, ϑ, γ)</th><td>" + triple(mean, "{:.7f}, {:.7f}, {:.7f}°") + "</td></tr>";
  html += "<tr><th>its spread</th><td>" + triple(spread, "{:.1f}, {:.1f}, {:.1f}″") + "</td></tr></table>";
  const json charts = t.value("charts", json::array());
  if (charts.empty()) {
    html += "<p>One unit of the type only: no control chart yet.</p>";
  } else {
    html +=
        "<h2>Control charts (SPEC §20)</h2><p>Individuals charts: a point per unit; the centre line and the "
        "±3σ "
        "limits (σ from the mean moving range / 1.128) from the first units; the Western Electric rules: one "
        "point beyond 3σ, two of three beyond 2σ, four of five beyond 1σ, eight in a row on one side.</p>";
    int index = 0;
    for (const json& c : charts) html += ChartFigure(c, serials, ++index);
  }
  html += "<p class=\"note\">astrocal " + std::string(kVersion) + " — SPEC §19–§20.</p></body></html>\n";
  return html;
}

}  // namespace astrocal::report
