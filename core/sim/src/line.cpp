// See line.h.
#include "astrocal/sim/line.h"

#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <random>
#include <set>

#include "astrocal/sim/monte_carlo.h"
#include "internal.h"

namespace astrocal::sim {

namespace {

// A unit's own draws (its mount, the direction it is off or slipped in), the same whatever the thread order.
std::mt19937_64 UnitRng(uint64_t seed, int unit, uint64_t stream) {
  std::seed_seq seq{static_cast<uint32_t>(seed), static_cast<uint32_t>(seed >> 32),
                    static_cast<uint32_t>(unit), static_cast<uint32_t>(stream)};
  return std::mt19937_64(seq);
}

Vector3d RandomDirection(std::mt19937_64& rng) {
  std::normal_distribution<double> n01(0.0, 1.0);
  Vector3d d;
  do d = Vector3d(n01(rng), n01(rng), n01(rng));
  while (d.norm() < 1e-6);
  return d.normalized();
}

// The first firing of `fired` from `from` on at a point whose unit is not mounted wrong; the count before.
void ReadAgainstShift(const RuleFiring& fired, const std::vector<int>& chart_units,
                      const std::vector<LineUnit>& units, int shift_from, LineRuleFigures& out) {
  for (int p : fired.points) {
    const int unit = chart_units[static_cast<size_t>(p)];
    if (units[static_cast<size_t>(unit)].wrong) continue;
    if (shift_from < 0 || unit < shift_from) {
      ++out.false_signals_before;
      continue;
    }
    ++out.signals_after;
    if (out.first_unit_seeing_shift < 0) {
      out.first_unit_seeing_shift = unit;
      out.units_to_see_shift = unit - shift_from + 1;
    }
  }
}

}  // namespace

std::vector<int> SpreadIndices(int count, int first, int end) {
  std::vector<int> out;
  for (int k = 0; k < count && end > first; ++k)
    out.push_back(first + static_cast<int>((static_cast<int64_t>(k) + 1) * (end - first) / (count + 1)));
  return out;
}

LineReport RunLine(const LineOptions& options, const SkyIndex& sky) {
  const auto start = std::chrono::steady_clock::now();
  LineReport report;
  const int n = std::max(options.units, 0);
  const bool shift = options.shift_from >= 0 && options.shift_from < n;
  const std::set<int> wrong(options.wrong_units.begin(), options.wrong_units.end());
  report.units.resize(static_cast<size_t>(n));
  for (int i = 0; i < n; ++i) {
    LineUnit& u = report.units[static_cast<size_t>(i)];
    u.serial = fmt::format("LINE-{:04d}", i + 1);
    std::mt19937_64 rng = UnitRng(options.base.seed, i, 1);
    std::normal_distribution<double> mount(0.0, 1.0);
    u.true_beta_rad = options.base.beta_rad;
    for (int a = 0; a < 3; ++a) u.true_beta_rad[a] += options.mounting_sigma_rad * mount(rng);
    u.wrong = wrong.count(i) > 0;
    if (u.wrong) u.true_beta_rad += options.wrong_rad * RandomDirection(rng);
    u.shifted = shift && i >= options.shift_from;
    if (u.shifted) u.true_beta_rad += options.shift_rad;
  }
  const std::set<int> slipped(options.slipped.begin(), options.slipped.end());
  for (size_t j = 0; j < options.recalibrated.size(); ++j) {
    LineRecalibration r;
    r.unit = options.recalibrated[j];
    r.slipped = slipped.count(static_cast<int>(j)) > 0;
    if (r.slipped) {
      std::mt19937_64 rng = UnitRng(options.base.seed, r.unit, 2);
      r.true_slip_rad = options.slip_rad * RandomDirection(rng);
    }
    if (r.unit >= 0 && r.unit < n) report.recalibrations.push_back(r);
  }

  // Every session, first and again, simulated and solved as the service solves it at its finish.
  const int sessions = n + static_cast<int>(report.recalibrations.size());
  std::atomic<int> done{0};
  ForEachIndex(sessions, options.threads, [&](int s) {
    SimulationOptions o = options.base;
    o.seed = options.base.seed + static_cast<uint64_t>(s);
    LineUnit* unit = nullptr;
    LineRecalibration* again = nullptr;
    if (s < n) {
      unit = &report.units[static_cast<size_t>(s)];
      o.beta_rad = unit->true_beta_rad;
    } else {
      again = &report.recalibrations[static_cast<size_t>(s - n)];
      unit = &report.units[static_cast<size_t>(again->unit)];
      o.beta_rad = unit->true_beta_rad + again->true_slip_rad;
    }
    o.serial = unit->serial;
    Result<Calibration> cal = SimulateAndSolve(o, sky, options.calibration);
    bool& solved = again != nullptr ? again->solved : unit->solved;
    std::string& error = again != nullptr ? again->error : unit->error;
    Vector3d& beta = again != nullptr ? again->beta_rad : unit->beta_rad;
    Matrix3d& P = again != nullptr ? again->P_total_rad2 : unit->P_total_rad2;
    solved = cal.ok();
    if (cal.ok()) {
      beta = cal->estimate.beta_rad;
      P = cal->estimate.P_beta_total_rad2;
    } else {
      error = cal.status().message();
    }
    const int finished = ++done;
    if (options.progress) options.progress(finished, sessions);
  });

  // SPEC §19.2 at each finish: against the latest calibrations of up to type_history other units, which on
  // a line are the units solved before it (the service reads them newest first; their order does not matter).
  std::vector<int> solved_units;
  for (int i = 0; i < n; ++i)
    if (report.units[static_cast<size_t>(i)].solved) solved_units.push_back(i);
  ForEachIndex(static_cast<int>(solved_units.size()), options.threads, [&](int k) {
    LineUnit& u = report.units[static_cast<size_t>(solved_units[static_cast<size_t>(k)])];
    std::vector<TypeUnit> others;
    for (int q = std::max(0, k - std::max(options.type_history, 0)); q < k; ++q) {
      const LineUnit& o = report.units[static_cast<size_t>(solved_units[static_cast<size_t>(q)])];
      others.push_back({o.beta_rad, o.P_total_rad2});
    }
    u.check = CheckAgainstType("LINE", others, u.beta_rad, u.P_total_rad2, options.type);
  });
  for (int i : solved_units) {
    const LineUnit& u = report.units[static_cast<size_t>(i)];
    if (!std::isfinite(u.check.distance_sigma)) continue;
    ++report.counts.judged;
    const bool flagged = u.check.outside;
    if (u.wrong) {
      ++report.counts.wrong;
      report.counts.wrong_flagged += flagged;
    } else {
      ++report.counts.good;
      report.counts.good_flagged += flagged;
      (u.shifted ? report.counts.good_after_shift : report.counts.good_before_shift)++;
      (u.shifted ? report.counts.good_flagged_after_shift : report.counts.good_flagged_before_shift) +=
          flagged;
    }
  }

  // SPEC §20: the type's charts over every solved unit in order, each rule read against the fixture change.
  std::vector<TypeUnit> all;
  for (int i : solved_units) {
    const LineUnit& u = report.units[static_cast<size_t>(i)];
    all.push_back({u.beta_rad, u.P_total_rad2});
  }
  report.chart_units = solved_units;
  report.type = EstimateType("LINE", all);
  report.charts = MakeTypeCharts(report.type, all, options.chart_baseline, options.type);
  for (const TypeChart& c : report.charts)
    for (ChartRule rule : {ChartRule::kBeyond3Sigma, ChartRule::kTwoOfThree2Sigma,
                           ChartRule::kFourOfFive1Sigma, ChartRule::kEightOnOneSide}) {
      LineRuleFigures f;
      f.series = c.series;
      f.rule = rule;
      for (int axis = 0; axis < 3; ++axis)
        f.moved |= shift && options.shift_rad[axis] != 0.0 && c.series == report.charts[axis].series;
      for (const RuleFiring& r : c.chart.fired)
        if (r.rule == rule)
          ReadAgainstShift(r, solved_units, report.units, shift ? options.shift_from : -1, f);
      report.rules.push_back(f);
    }

  // SPEC §18: each re-calibration against the unit's first.
  for (LineRecalibration& r : report.recalibrations) {
    const LineUnit& first = report.units[static_cast<size_t>(r.unit)];
    if (!r.solved || !first.solved) continue;
    r.change = CompareVersions(1, "", first.beta_rad, first.P_total_rad2, r.beta_rad, r.P_total_rad2,
                               options.version_false_alarm);
    if (r.slipped) {
      ++report.counts.slipped;
      report.counts.slipped_flagged += r.change.shifted;
    } else {
      ++report.counts.steady;
      report.counts.steady_flagged += r.change.shifted;
    }
  }
  report.elapsed_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

LineCounts& LineCounts::operator+=(const LineCounts& o) {
  judged += o.judged;
  wrong += o.wrong, wrong_flagged += o.wrong_flagged;
  good += o.good, good_flagged += o.good_flagged;
  good_before_shift += o.good_before_shift, good_flagged_before_shift += o.good_flagged_before_shift;
  good_after_shift += o.good_after_shift, good_flagged_after_shift += o.good_flagged_after_shift;
  slipped += o.slipped, slipped_flagged += o.slipped_flagged;
  steady += o.steady, steady_flagged += o.steady_flagged;
  return *this;
}

LinesSummary SummarizeLines(const std::vector<LineReport>& lines, int shift_from) {
  LinesSummary s;
  s.lines = static_cast<int>(lines.size());
  for (const LineReport& r : lines) {
    s.units += static_cast<int>(r.units.size());
    for (const LineUnit& u : r.units) s.solved += u.solved;
    s.counts += r.counts;
    s.elapsed_s += r.elapsed_s;
    int before = 0,
        after = 0;  // the chart's points before (after) the change at units mounted as their type's
    for (int unit : r.chart_units) {
      if (r.units[static_cast<size_t>(unit)].wrong) continue;
      (shift_from < 0 || unit < shift_from ? before : after)++;
    }
    for (size_t k = 0; k < r.rules.size(); ++k) {
      if (s.rules.size() <= k) {
        s.rules.emplace_back();
        s.rules[k].series = r.rules[k].series;
        s.rules[k].rule = r.rules[k].rule;
        s.rules[k].moved = r.rules[k].moved;
      }
      LineRunLengths& l = s.rules[k];
      l.units_to_see_shift.push_back(r.rules[k].units_to_see_shift);
      l.false_signals_before += r.rules[k].false_signals_before;
      l.units_before += before;
      l.signals_after += r.rules[k].signals_after;
      l.units_after += after;
    }
  }
  for (LineRunLengths& l : s.rules) {
    std::vector<double> seen;
    for (int u : l.units_to_see_shift)
      if (u >= 0)
        seen.push_back(u);
      else
        ++l.never;
    l.median = Quantile(seen, 0.5), l.p10 = Quantile(seen, 0.1), l.p90 = Quantile(seen, 0.9);
  }
  return s;
}

}  // namespace astrocal::sim
