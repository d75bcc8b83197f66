// The console tells the truth at a glance (issue 25): one case per verdict of SPEC §17 on a real server — a
// unit whose σ the model check widened, a unit turned about one axis only (failing), a silent station
// (stalled), a cancelled session, an accepted one, an adaptive station that reached its target — each shown
// the same way in the list (its badge in words and colour, its reason) and on its page; sessions still going
// above those that ended; a page opened after the end draws its settling whole from the session's history; a
// unit without a calibration links its sessions; and at 1024 px the list keeps every column.
#include <gtest/gtest.h>

#include <chrono>
#include <map>
#include <set>
#include <thread>

#include "console_fixture.h"
#include "sanitizer.h"

namespace astrocal::testing {
namespace {

// The points a settling chart draws of a history: one per epoch reached (its latest estimate).
size_t EpochsOf(const json& history) {
  std::set<std::string> epochs;
  for (const json& e : history["estimates"]) epochs.insert(e.value("epoch_n", json("0")).dump());
  return epochs.size();
}

class ConsoleVerdicts : public ConsoleInChromium {
 protected:
  // Opens a session over REST and sends its packets [from, to); the session id.
  std::string Stream(const Station& s, const std::string& key, size_t from, size_t to,
                     const std::string& id_in = "") {
    std::string id = id_in;
    if (id.empty())
      id = json::parse(Post("/v1/sessions", ProtoJson(OpenRequest(s, key)))).value("session_id", "");
    EXPECT_FALSE(id.empty());
    for (size_t i = from; i < to && i < s.packets.size(); ++i) {
      v1::IngestRequest p = s.packets[i];
      p.set_session_id(id);
      Post("/v1/sessions/" + id + ":ingest", ProtoJson(p));
    }
    return id;
  }
  // Opens a session over REST and sends its packets [0, to) in `parts`, after each part waiting (once the
  // condition holds) until the live estimate is of every increment received (issue 24: it is, within a
  // bounded time of the last packet), so that the session's history has a point per part however loaded the
  // machine is.
  std::string StreamInParts(const Station& s, const std::string& key, size_t to, int parts) {
    std::string id;
    for (int k = 1; k <= parts; ++k) {
      id = Stream(s, key, to * static_cast<size_t>(k - 1) / static_cast<size_t>(parts),
                  to * static_cast<size_t>(k) / static_cast<size_t>(parts), id);
      for (int i = 0; i < 2400; ++i) {  // a guard of 120 s, not a time
        const json p = Get("/v1/sessions/" + id);
        if (!p["condition"].value("holds", false)) break;
        if (p.contains("estimate") && p["estimate"].value("increments", -1) == p.value("increments_used", -2))
          break;
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
      }
    }
    return id;
  }
  // Opens a session's page and waits until its verdict card shows `verdict`.
  void OpenSessionPage(const std::string& id, const std::string& verdict, const std::string& what) {
    Eval("location.hash = " + Js("#/session/" + id));
    WaitFor("document.querySelector('[data-field=verdict-card] [data-field=verdict]')?.dataset.verdict === " +
                Js(verdict),
            what);
  }
  // Waits until the page's β or σ settling chart ("beta", "sigma") draws a point per epoch of `history`.
  void WaitForWholeSettling(const std::string& chart, const json& history, const std::string& what) {
    WaitFor("(document.querySelector('svg[data-field=" + chart +
                "-settling] path')?.getAttribute('d').match(/L/g) || []).length === " +
                std::to_string(EpochsOf(history) - 1),
            what);
  }
  // What the list's row and the session's own page say of its verdict.
  json RowVerdict(const std::string& id) {
    return Eval(R"JS((id => { const r = document.querySelector('tr[data-session=' + CSS.escape(id) + ']');
      if (!r) return null;
      const b = r.querySelector('[data-field=verdict]');
      return {verdict: r.dataset.verdict, badge: b ? b.textContent : null,
              colour: b ? getComputedStyle(b).color : null,
              reason: r.querySelector('[data-field=verdict-reason]').textContent,
              index: Array.from(document.querySelectorAll('#sessions tbody tr')).indexOf(r)}; }))JS"
                "(" +
                Js(id) + ")");
  }
};

TEST_F(ConsoleVerdicts, EachVerdictIsShownTheSameWayInTheListAndOnItsPage) {
  StartServer({}, R"({"limits": {"stalled_after_s": 1, "condition_due_increments": 12}})");
  const Station widened = MakeStation(sim::Scenario::kShort, 31, "UNIT-WIDE", 5000, 28.0);
  const Station good = MakeStation(sim::Scenario::kShort, 33, "UNIT-GOOD", 5000);
  const Station one_axis = MakeStation(sim::Scenario::kSingleAxis, 34, "UNIT-ONE-AXIS", 50000);
  const Station silent = MakeStation(sim::Scenario::kShort, 35, "UNIT-SILENT", 5000);
  const Station cancelled = MakeStation(sim::Scenario::kShort, 36, "UNIT-CANCEL", 5000);
  // Before the page opens: two finished units, a single-axis one that streamed all it has, a station that
  // went silent three quarters through, and a cancelled session.
  const std::string wide_id = StreamInParts(widened, "wide", widened.packets.size(), 5);
  Post("/v1/sessions/" + wide_id + ":finish", "");
  const std::string good_id = Stream(good, "good", 0, good.packets.size());
  Post("/v1/sessions/" + good_id + ":finish", "");
  const std::string axis_id = Stream(one_axis, "one-axis", 0, one_axis.packets.size());
  const std::string silent_id = StreamInParts(silent, "silent", 3 * silent.packets.size() / 4, 4);
  const std::string cancel_id = Stream(cancelled, "cancel", 0, 2);
  Post("/v1/sessions/" + cancel_id + ":cancel", R"({"reason": "the stand's tilt axis jammed"})");
  // And an adaptive station that followed the server's plan to its target and finished.
  std::string out;
  ASSERT_EQ(RunCli("simulate --scenario adaptive --seed 41 --serial UNIT-ADAPT --target-sigma-arcsec 4" +
                       FullOrUnderSanitizer<std::string>("", " --imu-rate-hz 50") + " --server " +
                       server_->grpc_address() + " -o " + (dir_ / "adaptive.jsonl").string(),
                   &out, "timeout 600 "),
            0)
      << out;
  std::string adaptive_id;
  const json listed = Get("/v1/sessions");
  for (const json& row : listed["sessions"])
    if (row.value("serial", "") == "UNIT-ADAPT") adaptive_id = row.value("session_id", "");
  ASSERT_FALSE(adaptive_id.empty()) << out;

  OpenPage("#/");
  WaitFor("document.querySelectorAll('#sessions tbody tr').length === 6", "six rows");
  WaitFor("document.querySelector('tr[data-session=' + CSS.escape(" + Js(silent_id) +
              ") + ']')?.dataset.verdict === 'STALLED'",
          "the silent station's session stalled");
  const std::map<std::string, std::pair<std::string, std::string>> expected = {
      {wide_id, {"ACCEPTED_WIDENED", "⚠ accepted, σ widened"}},
      {good_id, {"ACCEPTED", "✓ accepted"}},
      {adaptive_id, {"ACCEPTED", "✓ accepted"}},
      {axis_id, {"FAILING", "✕ failing"}},
      {silent_id, {"STALLED", "‖ stalled"}},
      {cancel_id, {"CANCELLED", "– cancelled"}}};
  std::map<std::string, json> rows;
  for (const auto& [id, want] : expected) {
    const json row = RowVerdict(id);
    ASSERT_TRUE(row.is_object()) << id;
    EXPECT_EQ(row["verdict"], want.first) << row;
    EXPECT_EQ(row["badge"], want.second) << row;  // in words, not in colour alone
    // The same verdict and reason as the server's own answer.
    const json progress = Get("/v1/sessions/" + id);
    EXPECT_EQ(progress["verdict"], want.first) << progress.dump().substr(0, 400);
    EXPECT_EQ(row["reason"], progress["verdict_reason"]) << row;
    rows[id] = row;
  }
  // Colours: green, amber, red, grey.
  EXPECT_EQ(rows[good_id]["colour"], "rgb(28, 124, 60)");
  EXPECT_EQ(rows[wide_id]["colour"], "rgb(154, 103, 0)");
  EXPECT_EQ(rows[axis_id]["colour"], "rgb(179, 38, 30)");
  EXPECT_EQ(rows[silent_id]["colour"], rows[cancel_id]["colour"]);
  EXPECT_NE(rows[wide_id]["reason"].get<std::string>().find("camera"), std::string::npos) << rows[wide_id];
  EXPECT_NE(rows[axis_id]["reason"].get<std::string>().find("condition still fails"), std::string::npos);
  EXPECT_NE(rows[silent_id]["reason"].get<std::string>().find("no packet for"), std::string::npos);
  EXPECT_NE(rows[cancel_id]["reason"].get<std::string>().find("the stand's tilt axis jammed"),
            std::string::npos);
  // Still going first (the failing and the stalled one), then those that ended.
  for (const std::string& ended : {wide_id, good_id, cancel_id, adaptive_id})
    for (const std::string& going : {axis_id, silent_id})
      EXPECT_LT(rows[going]["index"], rows[ended]["index"]) << going << " after " << ended;
  EXPECT_NE(Eval("document.querySelector('[data-field=counts]').textContent")
                .get<std::string>()
                .find("0 live, 1 stalled, 1 failing; 4 ended"),
            std::string::npos);
  EXPECT_NE(Eval("document.querySelector('tr[data-session=' + CSS.escape(" + Js(silent_id) +
                 ") + '] [data-field=age]').textContent")
                .get<std::string>()
                .find("last packet"),
            std::string::npos);
  // The filter by state keeps only the open ones.
  Eval(
      "(() => { const s = document.getElementById('statefilter'); s.value = 'OPEN'; "
      "s.dispatchEvent(new Event('change')); })()");
  EXPECT_EQ(Eval("document.querySelectorAll('#sessions tbody tr').length"), 2);
  ExpectLaidOut("the sessions list");
  Screenshot("console-verdicts.png");

  // A finished session's page, opened after its end: the verdict as in the list, no plan, charts whole.
  OpenSessionPage(wide_id, "ACCEPTED_WIDENED", "the widened session's page");
  const json history = Get("/v1/sessions/" + wide_id + "/history");
  ASSERT_GE(EpochsOf(history), 3u) << history.dump().substr(0, 300);
  WaitForWholeSettling("sigma", history, "the σ settling of every estimate of the session");
  EXPECT_EQ(
      Eval("document.querySelector('[data-field=verdict-card] [data-field=verdict-reason]').textContent"),
      rows[wide_id]["reason"]);
  EXPECT_EQ(Eval("document.querySelectorAll('[data-field=plan]').length"), 0);
  ExpectLaidOut("the widened session's page");
  // The adaptive session's page, after its end: accepted at its target, no plan card (nothing is left to
  // turn), the σ settling of every epoch of its history; the stored σ meets the target.
  OpenSessionPage(adaptive_id, "ACCEPTED", "the adaptive session's page");
  const json adaptive_history = Get("/v1/sessions/" + adaptive_id + "/history");
  ASSERT_GE(EpochsOf(adaptive_history), 3u);
  size_t planned = 0;
  for (const json& e : adaptive_history["estimates"]) planned += e.contains("plan");
  EXPECT_GT(planned, 0u) << "the history of an adaptive session carries its plans";
  WaitForWholeSettling("sigma", adaptive_history, "the σ settling of every estimate of the adaptive session");
  EXPECT_EQ(Eval("document.querySelectorAll('[data-field=plan]').length"), 0);
  EXPECT_EQ(Eval("document.querySelectorAll('#view [data-field=advice]').length"), 0);
  const json adaptive_stored = Get("/v1/calibrations/UNIT-ADAPT");
  for (int i = 0; i < 3; ++i)
    EXPECT_LE(adaptive_stored["sigma_beta_total_arcsec"][i].get<double>(), 4.0) << i;
  ExpectLaidOut("the adaptive session's page");
  // The stalled session's page, opened mid-way: its charts from the history, its verdict.
  Eval("location.hash = " + Js("#/session/" + silent_id));
  const json silent_history = Get("/v1/sessions/" + silent_id + "/history");
  ASSERT_GE(EpochsOf(silent_history), 2u);
  WaitForWholeSettling("beta", silent_history, "the β settling of a session opened mid-way");

  // A cancelled session's page: its reason, and no advice to turn the unit.
  OpenSessionPage(cancel_id, "CANCELLED", "the cancelled session's page");
  EXPECT_EQ(Eval("document.querySelectorAll('#view [data-field=advice]').length"), 0);

  // A unit with no calibration yet: its failing session, linked.
  Eval("location.hash = " + Js("#/unit/UNIT-ONE-AXIS"));
  WaitFor("document.querySelector('#unitsessions tr[data-session=' + CSS.escape(" + Js(axis_id) + ") + ']')",
          "the unit's sessions");
  EXPECT_EQ(Eval("document.querySelector('[data-field=version-count]').textContent"),
            "(0 calibration versions)");
  EXPECT_EQ(Eval("document.getElementById('link').textContent"), "connected");
  // A unit with one: "1 calibration version", labelled matrices.
  Eval("location.hash = " + Js("#/unit/UNIT-WIDE"));
  WaitFor("document.querySelector('[data-field=stored-verdict-reason]')", "the version's detail");
  EXPECT_EQ(Eval("document.querySelector('[data-field=version-count]').textContent"),
            "(1 calibration version)");
  EXPECT_EQ(Eval("Array.from(document.querySelectorAll('table[data-field=P_clb] th')).map(t => "
                 "t.textContent).join()"),
            ",x_mf,y_mf,z_mf,x_mf,y_mf,z_mf");
  EXPECT_EQ(Eval("document.querySelectorAll('table[data-field=P_clb] td').length"), 9);
  ExpectOnlyServerRequests();
  ExpectNoProblems();

  // At 1024 px the list keeps every column, nothing cut off.
  OpenPage("#/", 1024);
  WaitFor("document.querySelectorAll('#sessions tbody tr').length === 6", "six rows at 1024 px");
  ExpectLaidOut("the sessions list at 1024 px");
  EXPECT_EQ(Eval("document.querySelectorAll('#sessions thead th').length"), 8);
  Screenshot("console-verdicts-1024.png");
}

}  // namespace
}  // namespace astrocal::testing
