// A simulated production line (issue 28 item 5, SPEC §18–§20): units of one type calibrated one after the
// other, each unit's true β its type's mean plus its own mounting error, with some units mounted wrong, a
// fixture change that moves every β after it, and some units calibrated again, a few after their mount
// slipped. Each unit is checked against the units before it as the service checks it at its finish (§19),
// the line's control charts are drawn over all of them (§20), and each re-calibration is compared with the
// unit's first (§18): what `astrocal line` prints and docs/ACCURACY.md measures.
#pragma once

#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "astrocal/core/calibration.h"
#include "astrocal/core/type_check.h"
#include "astrocal/core/version_change.h"
#include "astrocal/sim/catalog.h"
#include "astrocal/sim/station.h"

namespace astrocal::sim {

struct LineOptions {
  // Each unit's session: base with seed base.seed + i (unit i, from 0), serial "LINE-0001"…; base.beta_rad
  // is the type's mean β. A re-calibration j is seeded base.seed + units + j.
  SimulationOptions base;
  int units = 300;
  double mounting_sigma_rad = 0.0;  // σ of each unit's mounting error, per Euler angle, about the type mean
  // Units mounted wrong: these indices (from 0), each off by `wrong_rad` in a direction drawn per unit.
  std::vector<int> wrong_units;
  double wrong_rad = 0.0;
  // A fixture change: from unit `shift_from` on (none when negative or ≥ units), every β + shift_rad.
  int shift_from = -1;
  Vector3d shift_rad = Vector3d::Zero();
  // Units calibrated again after the line (a second session of the same mount), in this order; of them
  // `slipped` (indices into recalibrated) with the mount moved by `slip_rad` in a direction drawn per unit.
  std::vector<int> recalibrated;
  std::vector<int> slipped;
  double slip_rad = 0.0;
  // The service's settings: line.type_history, line.type_min_units, line.type_false_alarm, the chart's
  // baseline (SPEC §20.1) and the version change's false-alarm level (§18).
  int type_history = 200;
  TypeCheckOptions type;
  int chart_baseline = 50;
  double version_false_alarm = 1e-3;
  CalibrationOptions calibration;
  int threads = 1;
  std::function<void(int finished, int total)> progress;  // after each session solved (any thread)
};

struct LineUnit {
  std::string serial;
  Vector3d true_beta_rad = Vector3d::Zero();
  bool wrong = false;    // mounted wrong
  bool shifted = false;  // after the fixture change
  bool solved = false;
  std::string error;  // why not solved
  Vector3d beta_rad = Vector3d::Zero();
  Matrix3d P_total_rad2 = Matrix3d::Zero();
  TypeCheck check;  // against the units before it (SPEC §19.2), as the service checks it at its finish
};

struct LineRecalibration {
  int unit = 0;  // index into units
  bool slipped = false;
  Vector3d true_slip_rad = Vector3d::Zero();
  bool solved = false;
  std::string error;
  Vector3d beta_rad = Vector3d::Zero();
  Matrix3d P_total_rad2 = Matrix3d::Zero();
  VersionChange change;  // against the unit's first calibration (SPEC §18)
};

// A chart rule's firings read against the fixture change.
struct LineRuleFigures {
  std::string series;  // the chart's
  ChartRule rule = ChartRule::kBeyond3Sigma;
  bool moved = false;  // the change moves this chart's series (a β angle it shifts); else its firings after
                       // the change are false signals too
  // Firings before the change at units mounted as their type's: false signals of the line's own scatter.
  int false_signals_before = 0;
  int signals_after = 0;  // firings from the change on at such units (on a chart it does not move: false too)
  // The first firing from the change on at a unit not mounted wrong: units calibrated since the change, that
  // unit included (1: the first unit after the change); -1: never.
  int units_to_see_shift = -1;
  int first_unit_seeing_shift = -1;  // index into units, -1: never
};

// What the checks found on a line (or on many, summed).
struct LineCounts {
  // SPEC §19 at each finish:
  int judged = 0;  // units checked against enough others
  int wrong = 0, wrong_flagged = 0;
  int good = 0, good_flagged = 0;  // the others judged: false alarms (the shifted ones among them)
  int good_before_shift = 0, good_flagged_before_shift = 0;
  int good_after_shift = 0, good_flagged_after_shift = 0;
  // SPEC §18 of the re-calibrations:
  int slipped = 0, slipped_flagged = 0;
  int steady = 0, steady_flagged = 0;
  LineCounts& operator+=(const LineCounts& o);
};

struct LineReport {
  std::vector<LineUnit> units;
  std::vector<LineRecalibration> recalibrations;
  std::vector<TypeChart> charts;       // over every solved unit in order (the service's type statistics)
  std::vector<int> chart_units;        // the unit of each chart point
  TypeStatistics type;                 // of every solved unit
  std::vector<LineRuleFigures> rules;  // per chart and rule, in chart then rule order
  LineCounts counts;
  double elapsed_s = 0.0;
};

// The line as LineOptions describes it. Units whose session fails are kept with their error, unjudged and
// left out of the others' comparisons and of the charts.
LineReport RunLine(const LineOptions& options, const SkyIndex& sky);

// Many lines of the same options (line l seeded base.seed + l × its sessions), summed: the run lengths of
// one line are too few to read a rule by.
struct LineRunLengths {
  std::string series;
  ChartRule rule = ChartRule::kBeyond3Sigma;
  bool moved = false;
  std::vector<int> units_to_see_shift;     // per line, −1: never
  int false_signals_before = 0;            // over every line
  int units_before = 0;                    // the units mounted as their type's before the change, every line
  int signals_after = 0, units_after = 0;  // the same from the change on
  double median = 0.0, p10 = 0.0, p90 = 0.0;  // of the lines that saw it (NaN: none did)
  int never = 0;
};
struct LinesSummary {
  int lines = 0;
  int units = 0, solved = 0;
  LineCounts counts;                  // summed
  std::vector<LineRunLengths> rules;  // in the order of each report's rules
  double elapsed_s = 0.0;
};
LinesSummary SummarizeLines(const std::vector<LineReport>& lines, int shift_from);

// The usual placement: `count` indices spread evenly over [first, end) (first + (k + 1)(end − first)/(count
// + 1)), e.g. 3 over [10, 300) → 82, 155, 227.
std::vector<int> SpreadIndices(int count, int first, int end);

}  // namespace astrocal::sim
