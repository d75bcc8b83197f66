// The report's round ticks (issue 14) against cases worked by hand, and the page of a document without β.
#include <gtest/gtest.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "astrocal/report/report.h"
#include "astrocal/report/ticks.h"

namespace astrocal::report {
namespace {

void ExpectTicks(double a, double b, int intervals, double step, const std::vector<std::string>& labels) {
  const Ticks t = NiceTicks(a, b, intervals);
  SCOPED_TRACE(::testing::Message() << "[" << a << ", " << b << "] in " << intervals);
  EXPECT_DOUBLE_EQ(t.step, step);
  std::vector<std::string> got;
  for (double v : t.values) got.push_back(TickLabel(v, t.decimals));
  EXPECT_EQ(got, labels);
  EXPECT_EQ(t.lo, t.values.front());
  EXPECT_EQ(t.hi, t.values.back());
  if (std::isfinite(a) && std::isfinite(b)) {
    EXPECT_LE(t.lo, std::min(a, b));
    EXPECT_GE(t.hi, std::max(a, b));
  }
}

TEST(NiceTicks, CasesWorkedByHand) {
  // (b − a)/intervals = raw step; the step is the smallest of 1, 2, 5 × 10ⁿ at least as large.
  ExpectTicks(0, 1, 5, 0.2, {"0.0", "0.2", "0.4", "0.6", "0.8", "1.0"});  // raw 0.2 → 0.2
  // The Fig. 2a axis, 18.8 … −22.2″: raw 8.2 → 10; widened to −30 … 20.
  ExpectTicks(18.8, -22.2, 5, 10, {"\u221230", "\u221220", "\u221210", "0", "10", "20"});
  // The time axis, 0.656 … 36 min in 10: raw 3.53 → 5; 0 … 40.
  ExpectTicks(0.656, 36, 10, 5, {"0", "5", "10", "15", "20", "25", "30", "35", "40"});
  ExpectTicks(0, 100, 5, 20, {"0", "20", "40", "60", "80", "100"});             // raw 20 → 20
  ExpectTicks(-1, 1, 4, 0.5, {"\u22121.0", "\u22120.5", "0.0", "0.5", "1.0"});  // raw 0.5 → 0.5
  // raw 1.312e-4 → 2e-4: 0.0012 … 0.0020, four decimals, no 0.0014000000000000002.
  ExpectTicks(0.001234, 0.00189, 5, 0.0002, {"0.0012", "0.0014", "0.0016", "0.0018", "0.0020"});
  // raw 14 900 → 20 000.
  ExpectTicks(-1500, 73000, 5, 20000, {"\u221220000", "0", "20000", "40000", "60000", "80000"});
  // raw 0.3 → 0.5; −0.3 … 1.2 becomes −0.5 … 1.5.
  ExpectTicks(-0.3, 1.2, 5, 0.5, {"\u22120.5", "0.0", "0.5", "1.0", "1.5"});
  // raw 1.02 → 2 (1 is too small by 2 %): 0 … 6.
  ExpectTicks(0, 5.1, 5, 2, {"0", "2", "4", "6"});
  // One value: ±10 % around it, 2.7 … 3.3; raw 0.12 → 0.2: 2.6 … 3.4.
  ExpectTicks(3, 3, 5, 0.2, {"2.6", "2.8", "3.0", "3.2", "3.4"});
  ExpectTicks(0, 0, 5, 0.5, {"\u22121.0", "\u22120.5", "0.0", "0.5", "1.0"});  // zero: ±1, raw 0.4 → 0.5
  ExpectTicks(NAN, 1, 5, 0.2, {"0.0", "0.2", "0.4", "0.6", "0.8", "1.0"});     // not finite: 0 … 1
}

TEST(NiceTicks, EveryStepIsOneTwoOrFiveTimesAPowerOfTenAndEveryTickAMultiple) {
  for (double a : {-1e5, -37.0, -0.004, 0.0, 0.3, 12.0})
    for (double span : {1e-6, 0.013, 0.7, 9.0, 95.0, 2.5e4})
      for (int intervals : {3, 5, 10}) {
        const Ticks t = NiceTicks(a, a + span, intervals);
        EXPECT_TRUE(t.mantissa == 1 || t.mantissa == 2 || t.mantissa == 5);
        EXPECT_NEAR(t.step, t.mantissa * std::pow(10.0, t.exponent), 1e-12 * t.step);
        const double steps = (t.hi - t.lo) / t.step;
        EXPECT_GE(steps, intervals / 2.5 - 1e-9) << a << " " << span;
        EXPECT_LE(steps, intervals + 2 + 1e-9) << a << " " << span;
        for (double v : t.values) {
          const double k = v / t.step;
          EXPECT_NEAR(k, std::round(k), 1e-9 * std::max(1.0, std::abs(k)));
        }
      }
}

TEST(TickLabel, NoMinusZeroAndATypographicMinus) {
  EXPECT_EQ(TickLabel(-0.0, 0), "0");
  EXPECT_EQ(TickLabel(-0.00001, 2), "0.00");
  EXPECT_EQ(TickLabel(-2.5, 1), "\u22122.5");
  EXPECT_EQ(TickLabel(0.6000000000000001, 1), "0.6");
}

TEST(ReportPage, ADocumentWithoutBetaGivesThePageOfAFailedSession) {
  const nlohmann::json doc = {
      {"serial", "UNIT-X"},
      {"estimator", "batch"},
      {"error", {{"code", "FAILED_PRECONDITION"}, {"message", "missing axis"}}},
      {"condition",
       {{"holds", false},
        {"eigenvalues", {1e-5, 0.4, 0.4}},
        {"worst_axis_mf", {0, 0, 1}},
        {"worst_axis_vf", {0, 0, 1}},
        {"increments", 2},
        {"significant_increments", 2},
        {"bundles",
         {{{"axis_vf", {0, 0, 1}},
           {"axis_mf", {0, 0, 1}},
           {"increments", 2},
           {"total_angle_deg", 20.0},
           {"largest_angle_deg", 10.0}}}},
        {"advice", "missing axis: every rotation so far is about one axis"}}},
      {"increments", {{"used", 2}, {"rejected", 0}, {"rejected_list", nlohmann::json::array()}}},
      {"artefacts",
       {{"increments",
         {{{"axis_vf", {0, 0.01, 1}}, {"phi_avu_rad", 0.17}},
          {{"axis_vf", {0, -0.01, -1}}, {"phi_avu_rad", 0.17}}}}}}};
  const std::string page =
      RenderReportHtml(doc, {.generated_utc = "2026-01-02T03:04:05Z", .source = "file f"});
  EXPECT_NE(page.find("NO CALIBRATION"), std::string::npos);
  EXPECT_NE(page.find("missing axis: every rotation"), std::string::npos);
  EXPECT_NE(page.find("id=\"fig1b\""), std::string::npos);
  EXPECT_EQ(page.find("id=\"fig2b\""), std::string::npos);
  EXPECT_EQ(page.find("β, deg"), std::string::npos);  // no β table
  EXPECT_NE(page.find("2026-01-02T03:04:05Z"), std::string::npos);
  EXPECT_NE(page.find("missing axis</text>"), std::string::npos);  // the ✕ of Fig. 1b is named
}

}  // namespace
}  // namespace astrocal::report
