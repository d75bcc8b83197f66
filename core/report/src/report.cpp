#include "astrocal/report/report.h"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <ctime>
#include <vector>

#include "astrocal/core/version.h"
#include "report_figures.h"
#include "report_svg.h"

namespace astrocal::report {

namespace {

using nlohmann::json;

constexpr double kRad2ToArcsec2 =
    (180.0 * 3600.0 / 3.14159265358979323846) * (180.0 * 3600.0 / 3.14159265358979323846);

}  // namespace

const char* const kReportStyle =
    "body{font-family:system-ui,sans-serif;margin:20px 28px;color:#222;line-height:1.4}"
    "h1{font-size:24px;margin:0 0 6px}h2{font-size:18px;margin:26px 0 8px;border-bottom:1px solid #ddd}"
    "table{border-collapse:collapse;margin:6px 0}td,th{border:1px solid #ccc;padding:3px "
    "8px;text-align:right}"
    "th{background:#f4f4f4}table.m td{font-family:monospace}table.head td,table.head th{text-align:left}"
    "table.head th{width:15em;font-weight:600}.status{display:inline-block;padding:4px "
    "10px;border-radius:4px;"
    "font-weight:bold}.ok{background:#e3f4e1;color:#185c13}.fail{background:#fbe3e1;color:#8a1b12}"
    ".warn{background:#fbefd2;color:#7a5200}.blank{display:inline-block;min-width:22em;border-bottom:1px "
    "solid #333;height:1.6em}"
    ".advice{font-size:16px;padding:8px 12px;border-left:4px solid #8a1b12;background:#fdf3f2}"
    "figure{margin:14px 0 22px}figcaption{font-size:13px;color:#555;max-width:70em}"
    "svg.figure{display:block;width:100%;height:auto;font-family:system-ui,sans-serif}"
    ".title{font-size:17px;font-weight:600}.tick{font-size:13px;fill:#333}.axis-label{font-size:15px}"
    ".legend text{font-size:13px}.grid{stroke:#e6e6e6;fill:none}.zero{stroke:#777}.frame{fill:none;"
    "stroke:#999}.band{fill-opacity:0.18;stroke:none}.sphere{fill:#fafafa;stroke:#777}.grat{font-size:12px;"
    "fill:#777}.tickmark{stroke:#999}.bundle{fill:none;stroke-width:2.5}.bundle-name{font-size:14px;"
    "font-weight:bold}.worst{stroke:#000;stroke-width:3;fill:none}.worst-name{font-size:14px;font-weight:"
    "bold}"
    ".perp{fill:none;stroke:#000;stroke-width:1.3;stroke-dasharray:7 "
    "4}.note{color:#555}ul.reasons{margin:4px 0;font-size:14px}"
    "@media print{body{margin:0}figure{break-inside:avoid}}";

namespace {

const json& Get(const json& c, const char* key) {
  static const json null;
  return c.is_object() && c.contains(key) ? c[key] : null;
}

std::string Vec(const json& v, const char* spec, const char* unit = "") {
  if (!v.is_array() || v.size() != 3) return "—";
  return fmt::format("{}, {}, {}{}", fmt::format(fmt::runtime(spec), v[0].get<double>()),
                     fmt::format(fmt::runtime(spec), v[1].get<double>()),
                     fmt::format(fmt::runtime(spec), v[2].get<double>()), unit);
}

std::string Matrix(const json& m, double scale) {
  std::string out = "<table class=\"m\">";
  for (const auto& row : m) {
    out += "<tr>";
    for (const auto& v : row) out += fmt::format("<td>{:.4f}</td>", v.get<double>() * scale);
    out += "</tr>";
  }
  return out + "</table>";
}

std::string Row(const std::string& what, const std::string& value) {
  return "<tr><th>" + what + "</th><td>" + value + "</td></tr>";
}

// The session's size from the document when the caller does not know it: usable epochs and their span from
// the artefacts, dropped epochs from the increments' list, IMU samples as the span of the increments.
struct SessionFigures {
  std::string epochs = "—", samples = "—", duration = "—";
};

SessionFigures FiguresOf(const json& c, const ReportContext& ctx) {
  SessionFigures f;
  const json& epochs = Get(Get(c, "artefacts"), "epochs");
  const size_t dropped =
      Get(Get(c, "increments"), "dropped_epochs").is_array() ? c["increments"]["dropped_epochs"].size() : 0;
  if (ctx.epochs)
    f.epochs = fmt::format("{} ({} dropped)", *ctx.epochs, dropped);
  else if (epochs.is_array())
    f.epochs = fmt::format("{} usable, {} dropped", epochs.size(), dropped);
  double duration = -1;
  if (ctx.duration_s)
    duration = *ctx.duration_s;
  else if (epochs.is_array() && !epochs.empty())
    duration = epochs.back()["t_s"].get<double>() - epochs.front()["t_s"].get<double>();
  if (duration >= 0) f.duration = fmt::format("{:.1f} min ({:.0f} s)", duration / 60.0, duration);
  const json& inc = Get(Get(c, "artefacts"), "increments");
  if (const json& n = Get(c, "imu_samples");
      n.is_number()) {  // the core's count: the same offline and served
    f.samples = fmt::format("{}", n.get<int64_t>());
  } else if (ctx.samples) {
    f.samples = fmt::format("{}", *ctx.samples);
  } else if (inc.is_array() && !inc.empty() && inc.front().contains("first_sample")) {
    int64_t a = INT64_MAX, b = INT64_MIN;
    for (const json& i : inc)
      a = std::min(a, i["first_sample"].get<int64_t>()), b = std::max(b, i["last_sample"].get<int64_t>());
    f.samples = fmt::format("{} (k = {} … {}, spanned by the increments)", b - a + 1, a, b);
  }
  return f;
}

// SPEC §17: the verdict in words and colour, and the limits it was judged against.
std::string VerdictHtml(const std::string& verdict, const std::string& reason) {
  const char* cls = verdict == "ACCEPTED" ? "ok" : verdict == "ACCEPTED_WIDENED" ? "warn" : "fail";
  return fmt::format("<span class=\"status {}\" data-verdict=\"{}\">{}</span> {}", cls, Escape(verdict),
                     Escape(verdict), Escape(reason));
}

std::string AcceptanceHtml(const json& a) {
  std::string out;
  const char* names[3] = {"ψ", "ϑ", "γ"};
  const json& s = Get(a, "sigma_total_arcsec");
  for (size_t i = 0; s.is_array() && i < s.size() && i < 3; ++i)
    if (s[i].is_number() && s[i].get<double>() > 0)
      out += fmt::format("{}σ total {} ≤ {:g}″", out.empty() ? "" : ", ", names[i], s[i].get<double>());
  if (out.empty()) out = "no σ limit";
  return out + (a.value("allow_widened", true) ? "; a σ widened by the model check may pass"
                                               : "; a σ widened by the model check does not pass");
}

// What the engineer who accepts the unit signs: the verdict and the limits again, and room for a name, a
// signature and a date (blank lines on paper).
std::string SignOff(const json& c) {
  std::string h = "<h2>Sign-off</h2><table class=\"head signoff\">";
  const json& v = Get(c, "verdict");
  h += Row("verdict", v.is_string() ? VerdictHtml(v.get<std::string>(), c.value("verdict_reason", ""))
                      : c.contains("beta_deg")
                          ? std::string("none: stored before verdicts were kept (SPEC §17)")
                          : std::string("<span class=\"status fail\">NO CALIBRATION</span>"));
  if (const json& a = Get(c, "acceptance"); a.is_object()) h += Row("acceptance limits", AcceptanceHtml(a));
  h += Row("unit serial", Escape(c.value("serial", "")));
  h += Row("accepted by (name)", "<span class=\"blank\"></span>");
  h += Row("signature", "<span class=\"blank\"></span>");
  h += Row("date", "<span class=\"blank\"></span>");
  return h + "</table>";
}

std::string Header(const json& c, const ReportContext& ctx, const SessionFigures& s) {
  const bool calibrated = c.contains("beta_deg");
  const json& inc = Get(c, "increments");
  const json& v = Get(c, "validation");
  std::string h = "<table class=\"head\">";
  std::string made = fmt::format("astrocal {} (this report)", kVersion);
  // A stored calibration's header keys; a calibration solved offline has them empty (version 0).
  const auto text = [&](const char* key) {
    const json& j = Get(c, key);
    return j.is_string() ? j.get<std::string>() : std::string();
  };
  if (const std::string ev = text("estimator_version"); !ev.empty())
    made += "; the calibration was stored by " + Escape(ev);
  h += Row("made by", made);
  h += Row("written (UTC)", Escape(ctx.generated_utc));
  std::string source = Escape(ctx.source);
  if (const json& ver = Get(c, "version"); ver.is_number_integer() && ver.get<int64_t>() > 0)
    source += fmt::format(" · serial {} · version {}", Escape(c.value("serial", "")), ver.get<int64_t>());
  if (const std::string at = text("created_utc"); !at.empty()) source += " · stored " + Escape(at);
  if (const std::string id = text("session_id"); !id.empty()) source += " · session " + Escape(id);
  h += Row("source", source);
  h += Row("unit serial", Escape(c.value("serial", "")));
  if (const json& t0 = Get(c, "session_start_utc"); t0.is_string())
    h += Row("session start (UTC)", Escape(t0.get<std::string>()));
  else if (!ctx.session_start_utc.empty())
    h += Row("session start (UTC)", Escape(ctx.session_start_utc));
  h += Row("duration", s.duration) + Row("epochs", s.epochs) + Row("IMU samples", s.samples);
  if (inc.is_object()) {
    std::string used =
        fmt::format("{} used, {} rejected", inc["used"].get<int>(), inc["rejected"].get<int>());
    if (const json& o = Get(c, "outliers"); o.is_array() && !o.empty())
      used += fmt::format(", {} left out as outliers by the estimator", o.size());
    h += Row("increments", used + (inc["rejected"].get<int>() > 0 ? " (reasons below)" : ""));
  }
  std::string est = Escape(c.value("estimator", ""));
  if (const json& sum = Get(c, "summary"); sum.is_object())
    est +=
        fmt::format(": {}, {} iterations", Escape(sum.value("termination", "")), sum.value("iterations", 0));
  if (const json& p = Get(c, "paper"); p.is_object() && c.value("estimator", "") != "paper")
    est += p.contains("error") ? " · the paper's: " + Escape(p["error"].get<std::string>())
                               : std::string(" · the paper's Gauss–Newton beside it");
  h += Row("estimator", est);
  if (const json& verdict = Get(c, "verdict"); verdict.is_string())
    h += Row("verdict (§17)", VerdictHtml(verdict.get<std::string>(), c.value("verdict_reason", "")));
  if (const json& a = Get(c, "acceptance"); a.is_object()) h += Row("acceptance limits", AcceptanceHtml(a));
  if (const json& change = Get(c, "version_change"); change.is_object())  // SPEC §18
    h += Row("since the unit's last (§18)",
             (change.value("shifted", false) ? "<span class=\"status fail\">SHIFTED</span> "
                                             : "<span class=\"status ok\">within σ</span> ") +
                 Escape(change.value("advice", "")));
  if (const json& type = Get(c, "type_check"); type.is_object())  // SPEC §19
    h += Row("against its type (§19)",
             (type.value("outside", false)         ? "<span class=\"status fail\">OUTSIDE ITS TYPE</span> "
              : type["distance_sigma"].is_number() ? "<span class=\"status ok\">within its type</span> "
                                                   : "<span class=\"status\">not judged</span> ") +
                 Escape(type.value("advice", "")));
  if (const json& m = Get(c, "model_check"); m.is_object())
    h += Row("model check (§15)",
             m.value("consistent", true)
                 ? "<span class=\"status ok\">consistent</span>"
                 : "<span class=\"status fail\">NOT CONSISTENT</span> " + Escape(m.value("advice", "")));
  const json& cond = Get(c, "condition");
  h += Row("two-distinct-axes condition (§6)", cond.is_object() && cond["holds"].get<bool>()
                                                   ? "<span class=\"status ok\">holds</span>"
                                                   : "<span class=\"status fail\">FAILS</span>");
  if (v.is_object()) {
    const size_t n = Get(v, "before_calibration").is_array() ? v["before_calibration"].size() : 0;
    h += Row(
        "§9 before calibration (Fig. 2a)",
        fmt::format("{} of {} increments beyond ±3σ_Σ", v.value("increments_beyond_3sigma_before", 0), n));
    if (calibrated) {
      h += Row("§9 residuals (Fig. 2b)",
               fmt::format("RMS {} · mean {} per MF axis", Vec(v["residual_rms_arcsec"], "{:.2f}", "″"),
                           Vec(v["residual_mean_arcsec"], "{:+.2f}", "″")));
      const json& f = v["dead_reckoning_fraction_inside_3sigma"];
      h += Row("§9 dead reckoning (Fig. 3)",
               fmt::format("{:.1f} % inside ±3σ (x {:.1f}, y {:.1f}, z {:.1f} %)",
                           100 * v.value("dead_reckoning_fraction_inside_3sigma_all", 0.0),
                           100 * f[0].get<double>(), 100 * f[1].get<double>(), 100 * f[2].get<double>()));
    }
  }
  return h + "</table>";
}

std::string BetaTables(const json& c) {
  std::string html =
      "<h2>β of VF relative to MF (C_vf_to_mf = Rz(ψ)·Rx(ϑ)·Ry(γ))</h2><table><tr><th>angle</th><th>β, "
      "deg</th><th>σ (estimator's P_β), arcsec</th><th>σ total (SPEC §13), arcsec</th><th>paper's β, "
      "deg</th><th>paper's σ total, arcsec</th><th>Cramér–Rao σ, arcsec</th></tr>";
  const char* names[3] = {"ψ (yaw)", "ϑ (pitch)", "γ (roll)"};
  // Keys added by issue 6 may be missing from documents stored before it.
  const auto at = [](const json& obj, const char* key, size_t i, const char* spec) -> std::string {
    const json& a = Get(obj, key);
    if (!a.is_array() || a.size() <= i) return "—";
    return fmt::format(fmt::runtime(spec), a[i].get<double>());
  };
  const json& paper = Get(c, "paper");
  const json& crb = Get(c, "cramer_rao");
  for (size_t i = 0; i < 3; ++i)
    html +=
        fmt::format("<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                    names[i], at(c, "beta_deg", i, "{:+.9f}"), at(c, "sigma_beta_arcsec", i, "{:.3f}"),
                    at(c, "sigma_beta_total_arcsec", i, "{:.3f}"), at(paper, "beta_deg", i, "{:+.6f}"),
                    at(paper, "sigma_beta_total_arcsec", i, "{:.3f}"),
                    at(crb, "sigma_unknown_systematics_arcsec", i, "{:.3f}"));
  html += "</table>";
  html += "<h2>P_β (arcsec²)</h2>" + Matrix(c["P_beta_rad2"], kRad2ToArcsec2);
  html += "<h2>P_clb (arcsec², MF)</h2>" + Matrix(c["P_clb_rad2"], kRad2ToArcsec2);
  return html;
}

// SPEC §15 (issue 17): whether the header's error model fits the data, test by test.
std::string ModelCheckSection(const json& c) {
  const json& m = Get(c, "model_check");
  if (!m.is_object()) return {};
  const bool consistent = m.value("consistent", true);
  std::string html =
      fmt::format("<h2>Model check (SPEC §15)</h2><p><span class=\"status {}\">{}</span>{} {}</p>",
                  consistent ? "ok" : "fail", consistent ? "consistent" : "NOT CONSISTENT",
                  m.value("widened", false) ? " σ widened." : "", Escape(m.value("advice", "")));
  const auto rows = [](const json& tests, const std::string& prefix) {
    std::string out;
    if (!tests.is_array()) return out;
    for (const json& t : tests)
      out += fmt::format(
          "<tr{}><td>{}{}</td><td>{:.2f}</td><td>{:.2f}</td><td>{:.3g}</td><td>{:.2f}</td><td>{:.2f}</"
          "td><td>{:.2f}"
          "</td></tr>",
          t.value("failed", false) ? " class=\"fail\"" : "", prefix, Escape(t.value("group", "")),
          t.value("chi2", 0.0), t.value("dof", 0.0), t.value("p_value", 1.0), t.value("scale", 1.0),
          t.value("scale_upper", 1.0), t.value("applied_scale", 1.0));
    return out;
  };
  // Units of one IMU type: this session's gyro constants pooled with the earlier units'.
  const json& type = Get(m, "imu_type");
  const int earlier = type.is_object() ? type.value("sessions", 0) : 0;
  const std::string type_rows =
      earlier > 0 ? rows(Get(type, "tests"), fmt::format("IMU type, with {} earlier unit(s): ", earlier))
                  : "";
  if (const std::string own = rows(Get(m, "tests"), ""); !own.empty() || !type_rows.empty()) {
    html +=
        "<table><tr><th>group</th><th>χ²</th><th>dof</th><th>p-value</th><th>variance scale the data "
        "support</th><th>its upper bound</th><th>applied</th></tr>" +
        own + type_rows + "</table>";
  }
  return html;
}

std::string ConditionSection(const json& c) {
  const json& cond = c["condition"];
  const bool holds = cond["holds"].get<bool>();
  std::string html = fmt::format(
      "<h2>Two-distinct-axes condition (§6)</h2><p><span class=\"status {}\">{}</span> Eigenvalues of Σ "
      "HₙᵀHₙ {}; worst-determined axis MF [{}], VF [{}]; {} of {} increments of at least φ_min in {} axis "
      "bundle(s).</p>",
      holds ? "ok" : "fail", holds ? "holds" : "FAILS", Vec(cond["eigenvalues"], "{:.5f}"),
      Vec(cond["worst_axis_mf"], "{:+.3f}"), Vec(cond["worst_axis_vf"], "{:+.3f}"),
      cond.value("significant_increments", 0), cond.value("increments", 0), Get(cond, "bundles").size());
  html += fmt::format("<p class=\"{}\">{}</p>", holds ? "" : "advice", Escape(cond.value("advice", "")));
  if (const json& b = Get(cond, "bundles"); b.is_array() && !b.empty()) {
    html +=
        "<table><tr><th>bundle</th><th>axis in VF</th><th>axis in MF</th><th>increments</th><th>total "
        "angle, deg</th><th>largest, deg</th></tr>";
    for (size_t i = 0; i < b.size(); ++i)
      html += fmt::format(
          "<tr><td "
          "style=\"color:{}\"><b>#{}</b></td><td>{}</td><td>{}</td><td>{}</td><td>{:.1f}</td><td>{:.1f}"
          "</td></tr>",
          kBundleColours[i % 6], i + 1, Vec(b[i]["axis_vf"], "{:+.3f}"), Vec(b[i]["axis_mf"], "{:+.3f}"),
          b[i]["increments"].get<int>(), b[i]["total_angle_deg"].get<double>(),
          b[i]["largest_angle_deg"].get<double>());
    html += "</table>";
  }
  return html;
}

std::string Reasons(const json& c) {
  std::string html;
  const json& inc = Get(c, "increments");
  if (const json& r = Get(inc, "rejected_list"); r.is_array() && !r.empty()) {
    html += "<p>Rejected increments:</p><ul class=\"reasons\">";
    for (const json& x : r)
      html += fmt::format("<li>{}→{}: {}</li>", x["from_epoch"].get<int64_t>(), x["to_epoch"].get<int64_t>(),
                          Escape(x["reason"].get<std::string>()));
    html += "</ul>";
  }
  if (const json& d = Get(inc, "dropped_epochs"); d.is_array() && !d.empty()) {
    html += "<p>Dropped epochs:</p><ul class=\"reasons\">";
    for (const json& x : d)
      html += fmt::format("<li>epoch {} (t = {:.3f} s): {}</li>", x["epoch"].get<int64_t>(),
                          x["t_s"].get<double>(), Escape(x["reason"].get<std::string>()));
    html += "</ul>";
  }
  if (const json& o = Get(c, "outliers"); o.is_array() && !o.empty()) {
    html += "<p>Outlying increments (left out by the estimator):</p><ul class=\"reasons\">";
    for (const json& x : o)
      html += fmt::format("<li>{}→{}: fₙ {}</li>", x["from_epoch"].get<int64_t>(),
                          x["to_epoch"].get<int64_t>(), Vec(x["f_arcsec"], "{:+.2f}", "″"));
    html += "</ul>";
  }
  return html.empty() ? html : "<h2>Increments left out, and why</h2>" + html;
}

}  // namespace

std::string UtcNow() {
  const std::time_t now = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&now, &tm);
  char text[32];
  std::strftime(text, sizeof text, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return text;
}

std::string RenderReportHtml(const json& c) {
  return RenderReportHtml(c, {});
}

std::string RenderReportHtml(const json& c, const ReportContext& context) {
  ReportContext ctx = context;
  if (ctx.generated_utc.empty()) ctx.generated_utc = UtcNow();
  if (ctx.source.empty()) ctx.source = "stored calibration";
  const std::string serial = Escape(c.value("serial", ""));
  const bool calibrated = c.contains("beta_deg");
  std::string html =
      "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">"
      "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
      "<title>astrocal calibration report " +
      serial + "</title><style>" + kReportStyle + "</style></head><body>";
  html += fmt::format("<h1>Calibration report — unit {}</h1>", serial);
  if (calibrated) {
    html += "<p><span class=\"status ok\">calibrated</span></p>";
  } else {
    const json& err = Get(c, "error");
    html += fmt::format("<p><span class=\"status fail\">NO CALIBRATION</span> {}</p>",
                        err.is_object() ? Escape(err.value("message", "")) : std::string());
  }
  html += Header(c, ctx, FiguresOf(c, ctx));
  if (calibrated) html += BetaTables(c) + ModelCheckSection(c);
  html += ConditionSection(c) + Reasons(c);
  html += "<h2>Figures</h2>" + FiguresHtml(c);
  html += SignOff(c);
  html +=
      "<p class=\"note\">astrocal " + std::string(kVersion) +
      " — SPEC §6 and §9; the method of <i>Astronomic Calibration of a Strapdown Astroinertial Navigation "
      "System, Part 2</i>, Giroskopiya i Navigatsiya 2024, 32(3), 66–85.</p></body></html>\n";
  return html;
}

}  // namespace astrocal::report
