// A unit type's statistics (SPEC §19–§20, issue 28 item 4): GetTypeStatistics, on the request pool.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>

#include "astrocal/core/calibration.h"
#include "astrocal/core/type_check.h"
#include "calibration_document.h"
#include "session_manager.h"
#include "session_support.h"

namespace astrocal::server {

namespace {

constexpr int kDefaultBaseline = 50;  // SPEC §20.1: the limits from the first 50 units (all, if fewer)

void Fill(const std::string& series, const IndividualsChart& c, const std::vector<std::string>& serials,
          v1::ControlChart* out) {
  out->set_series(series);
  for (double v : c.values) out->add_values(v);
  for (size_t i = 1; i < c.moving_ranges.size(); ++i) out->add_moving_ranges(c.moving_ranges[i]);
  out->set_baseline(c.baseline);
  out->set_center(c.center);
  out->set_sigma(c.sigma);
  out->set_lower(c.lower);
  out->set_upper(c.upper);
  out->set_mr_center(c.mr_center);
  out->set_mr_upper(c.mr_upper);
  for (int i : c.baseline_excluded) out->add_baseline_excluded(i);
  for (const RuleFiring& r : c.fired) {
    v1::RuleFiring* f = out->add_fired();
    f->set_rule(ChartRuleName(r.rule));
    f->set_first_index(r.first);
    f->set_first_serial(serials[static_cast<size_t>(r.first)]);
    f->set_count(r.count);
  }
}

}  // namespace

void SessionManager::TypeStatisticsAsync(const Caller& caller, const v1::GetTypeStatisticsRequest& req,
                                         Reply<v1::TypeStatistics> reply) {
  const std::string& name = req.unit_type();
  if (Status st =
          Check(caller, Action::kReadCalibrations, nullptr, "statistics of unit type " + Quoted(name));
      !st.ok())
    return reply(st);
  if (name.empty())
    return reply(InvalidArgument("unit_type is empty: name the type as session headers name it"));
  if (Status st = ValidateUnitType(name, "unit_type"); !st.ok()) return reply(st);
  if (req.baseline() < 0 || req.baseline() == 1)
    return reply(InvalidArgument(fmt::format(
        "baseline = {}: the control limits need at least 2 units (0: the first {}, or all if fewer)",
        req.baseline(), kDefaultBaseline)));
  ++in_flight_;
  // The read on the request pool; the statistics (a robust fit of every unit charted, and one of the
  // baseline's: ≈ 70 ms at 500 units) on the solve pool, as a finish's type check, so that reads never wait
  // behind them.
  requests_.Post([this, name, baseline = req.baseline(), reply = std::move(reply)]() mutable {
    // Each unit's latest calibration, newest first (the pool of SPEC §15 and §19), then in stored order.
    auto latest = storage_.LatestCalibrationsOfImuType("unit_type " + name, "", config_.line_chart_units);
    if (!latest.ok()) {
      reply(StorageFailure(latest.status(), "the calibrations of unit type " + Quoted(name), ""));
      --in_flight_;
      return;
    }
    std::reverse(latest->begin(), latest->end());
    auto out = std::make_shared<v1::TypeStatistics>();
    out->set_unit_type(name);
    std::vector<TypeUnit> units;
    std::vector<std::string> serials;
    for (const CalibrationRecord& r : *latest) {
      auto unit = ReadTypeUnit(r.calibration);
      if (!unit.ok()) {
        spdlog::warn("unit type {}: unit {} version {} is left out of its statistics ({})", name, r.serial,
                     r.version, unit.status().message());
        continue;
      }
      units.push_back(*unit);
      serials.push_back(r.serial);
      out->add_serials(r.serial);
      out->add_versions(r.version);
      out->add_created_utc(r.created_utc);
    }
    latest->clear();  // (the stored messages: up to 33 MB at 500 units, not kept while the statistics run)
    if (units.empty()) {
      reply(Status(StatusCode::kNotFound,
                   fmt::format("no calibration of unit type {} is stored (a type is the unit_type session "
                               "headers name)",
                               Quoted(name))));
      --in_flight_;
      return;
    }
    solves_.Post([this, name, baseline, out, units = std::move(units), serials = std::move(serials),
                  reply = std::move(reply)] {
      const TypeStatistics type = EstimateType(name, units);
      out->set_units(type.units);
      out->set_units_inlying(type.scatter.inliers);
      const Vector3d mean_deg = TypeMeanRad(type) * so3::kRadToDeg;
      const Vector3d spread_arcsec = SigmaOf(type.scatter.covariance) * so3::kRadToArcsec;
      for (int i = 0; i < 3; ++i) {
        out->add_beta_mean_deg(mean_deg[i]);
        out->add_beta_spread_arcsec(spread_arcsec[i]);
      }
      TypeCheckOptions check;
      check.min_units = config_.line_type_min_units;
      check.false_alarm = config_.line_type_false_alarm;
      for (const TypeChart& c :
           MakeTypeCharts(type, units, baseline > 0 ? baseline : kDefaultBaseline, check))
        Fill(c.series, c.chart, serials, out->add_charts());
      reply(std::move(*out));
      --in_flight_;
    });
  });
}

}  // namespace astrocal::server
