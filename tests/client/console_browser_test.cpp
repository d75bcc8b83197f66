// The operator's console (issue 14) in a real browser: Debian's headless Chromium, driven over the DevTools
// protocol, has the page open on a real astrocal-server while a session of the short schedule is streamed to
// it. The row shows up while the session is OPEN, its condition turns to "holds", β appears and ends as the
// stored β to the printed digits; the session's page draws the axis bundles and the settling; the unit's page
// lists the stored version with its report. The page asks nothing of any other place, says nothing on its
// console, and leaves screenshots under the build folder for a person to look at. With a tokens file, the
// page asks for a token and shows the sessions once it has an operator's.
#include <fmt/format.h>
#include <google/protobuf/util/json_util.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "auth.h"
#include "console_fixture.h"

namespace astrocal::testing {
namespace {

TEST_F(ConsoleInChromium, ASessionStreamedWhileThePageIsOpenShowsUpHoldsAndIsStored) {
  StartServer();
  const std::string serial = "UNIT-CONSOLE-1";
  const Station s = MakeStation(sim::Scenario::kShort, 31, serial, 5000);
  ASSERT_GE(s.packets.size(), 8u);
  OpenPage("#/");
  WaitFor("document.getElementById('link').className === 'live'", "the watch of every session connects");
  EXPECT_NE(Eval("document.body.innerText").get<std::string>().find("No sessions yet"), std::string::npos);

  const std::string id =
      json::parse(Post("/v1/sessions", ProtoJson(OpenRequest(s, "console-1")))).value("session_id", "");
  ASSERT_FALSE(id.empty());
  const std::string row = RowFacts(id);
  WaitFor(row + "?.state === 'OPEN'", "the new session's row, OPEN");
  json facts = Eval(row);
  EXPECT_EQ(facts["condition"], "not yet");
  EXPECT_EQ(facts["beta"], "—");
  EXPECT_EQ(facts["packets"], "0");

  // One packet at a time, each seen on the page before the next goes.
  bool held_while_open = false, shot_while_open = false;  // a screenshot three quarters through
  for (v1::IngestRequest p : s.packets) {
    p.set_session_id(id);
    Post("/v1/sessions/" + id + ":ingest", ProtoJson(p));
    WaitFor(row + "?.packets === '" + std::to_string(p.sequence()) + "'",
            "packet " + std::to_string(p.sequence()) + " on the page");
    facts = Eval(row);
    EXPECT_EQ(facts["state"], "OPEN");
    held_while_open |= facts["condition"] == "holds";
    if (!shot_while_open && facts["betaAngles"].size() == 3 && facts["sparkPaths"] == 3 &&
        p.sequence() >= static_cast<int64_t>(3 * s.packets.size() / 4)) {
      Screenshot("console-sessions-streaming.png");  // the row as an operator sees it while the unit turns
      shot_while_open = true;
    }
  }
  EXPECT_TRUE(held_while_open) << "the condition never turned to holds while the session streamed";
  EXPECT_TRUE(shot_while_open) << "no live β and σ sparkline three quarters through the session";
  // The live estimate of the last burst.
  WaitFor(row + "?.beta.endsWith('°')", "β while the session is OPEN");

  Post("/v1/sessions/" + id + ":finish", "");
  WaitFor(row + "?.state === 'CALIBRATED'", "the session CALIBRATED");
  const json stored = Get("/v1/calibrations/" + serial);
  ASSERT_EQ(stored["beta_deg"].size(), 3u);
  // The CALIBRATED session's estimate is the stored calibration's: β as stored, to the printed digits.
  WaitFor(row + "?.betaAngles.join() === " + PerAngle(stored["beta_deg"], 5).dump() + ".join()",
          "the stored β in the row");
  facts = Eval(row);
  EXPECT_EQ(facts["condition"], "holds");
  EXPECT_EQ(facts["packets"], std::to_string(s.packets.size()));
  EXPECT_EQ(facts["bars"], 3);  // λ1..λ3 of Σ HᵀH against the threshold's mark
  EXPECT_EQ(facts["barsDrawn"], 3);
  EXPECT_EQ(facts["barsOk"], 3);
  EXPECT_EQ(facts["marks"], 3);
  EXPECT_EQ(facts["sparkPaths"], 3) << "σ per angle over the session";
  EXPECT_EQ(facts["sigmaAngles"].size(), 3u) << facts.dump();
  EXPECT_FALSE(
      Eval("document.querySelector('tr[data-session] .advice').textContent").get<std::string>().empty());
  ExpectLaidOut("the sessions list");
  Screenshot("console-sessions.png");

  // The session's page: Fig. 1b live (two views, one marker per bundle), β and σ settling.
  const json session = Get("/v1/sessions/" + id);
  const size_t bundles = session["condition"]["bundles"].size();
  EXPECT_GE(bundles, 2u);
  Eval("location.hash = " + Js("#/session/" + id));
  WaitFor("document.querySelectorAll('svg[data-field=sphere]').length === 2", "the sphere views");
  WaitFor("document.querySelector('#view [data-field=state]')?.textContent === 'CALIBRATED'", "the session");
  const json sphere = Eval(
      "Array.from(document.querySelectorAll('svg[data-field=sphere]')).map(s => "
      "[s.querySelectorAll('g.bundle').length, s.querySelectorAll('g.missing-axis').length])");
  for (const json& view : sphere) {
    EXPECT_EQ(view[0], bundles) << sphere.dump();
    EXPECT_EQ(view[1], 0) << "no missing axis once the condition holds";
  }
  for (const char* chart : {"beta-settling", "sigma-settling"}) {
    const json paths =
        Eval(std::string("document.querySelectorAll('svg[data-field=") + chart + "] path').length");
    EXPECT_EQ(paths, 3) << chart;
  }
  EXPECT_EQ(Eval("document.querySelector('#view [data-field=beta]').textContent"),
            Triple(stored["beta_deg"], 6));
  // Each bundle's marker is drawn (both ends of its axis).
  EXPECT_EQ(Eval("Array.from(document.querySelectorAll('svg[data-field=sphere] g.bundle circle'))"
                 ".filter(c => c.getBoundingClientRect().width > 0).length"),
            4 * bundles);
  ExpectLaidOut("the session's page");
  Screenshot("console-session.png");

  // The unit's page: its versions, the stored β, the report.
  Eval("location.hash = " + Js("#/unit/" + serial));
  WaitFor("document.querySelector('#versions tr[data-version=\"1\"]')", "the versions table");
  WaitFor("document.querySelector('[data-field=stored-beta]')", "the version's detail");
  EXPECT_EQ(Eval("document.querySelector('[data-field=stored-beta]').textContent"),
            Triple(stored["beta_deg"], 7));
  WaitFor("document.querySelector('iframe#reportframe')?.srcdoc.includes('Calibration report')",
          "the report in its frame");
  WaitFor("document.querySelector('iframe#reportframe')?.dataset.loaded === '1'",
          "the report's frame loaded");
  // The model check is shown when the list has it, and nothing is shown when it has not.
  const json list = Get("/v1/calibrations/" + serial + "/versions");
  const json& first = list["calibrations"][0];
  const json check = Eval("document.querySelector('[data-field=model-check]')?.textContent ?? null");
  if (first.contains("model_check")) {
    EXPECT_TRUE(check.is_string());
    const bool consistent = first["model_check"].value("consistent", false);
    if (check.is_string()) {
      EXPECT_NE(check.get<std::string>().find(consistent ? "model check: consistent" : "not consistent"),
                std::string::npos)
          << check;
    }
  } else {
    EXPECT_TRUE(check.is_null()) << check;
  }
  // The unit against its type (SPEC §19), a verdict of its own: the session names no unit type, so the unit
  // is not judged, and the page says so in the document's words.
  ASSERT_TRUE(first["type_check"].is_object()) << first.dump().substr(0, 300);
  EXPECT_EQ(Eval("document.querySelector('[data-field=type-verdict]')?.textContent ?? null"), "not judged");
  EXPECT_EQ(Eval("document.querySelector('[data-field=type-check]')?.dataset.outside ?? null"), "false");
  EXPECT_EQ(Eval("document.querySelector('[data-field=type-advice]')?.textContent ?? null"),
            first["type_check"]["advice"]);
  for (const char* m : {"P_beta_total", "P_beta", "P_clb"})
    EXPECT_EQ(Eval(std::string("document.querySelectorAll('table[data-field=") + m + "] td').length"), 9)
        << m;
  ExpectLaidOut("the unit's page");
  Screenshot("console-unit.png");
  ExpectOnlyServerRequests();
  ExpectNoProblems();
}

// The version detail's model check (SPEC §15), rendered from a list entry that has one: in words and a table
// of its tests; a calibration without it shows nothing.
TEST_F(ConsoleInChromium, TheModelCheckIsShownWhenTheCalibrationHasOne) {
  StartServer();
  OpenPage("#/");
  WaitFor("typeof modelCheckHtml === 'function'", "the page's script");
  const json failing = {{"level", 0.01},
                        {"tests",
                         {{{"group", "gyro_bias"},
                           {"chi2", 40.5},
                           {"dof", 3},
                           {"p_value", 8e-9},
                           {"scale", 13.5},
                           {"scale_upper", 40.1},
                           {"failed", true},
                           {"applied_scale", 13.5}},
                          {{"group", "star_residuals"},
                           {"chi2", 1010.2},
                           {"dof", 998.4},
                           {"p_value", 0.38},
                           {"scale", 1.01},
                           {"scale_upper", 1.1},
                           {"applied_scale", 1}}}},
                        {"advice", "the gyro bias σ of the header looks too small: about ×3.7"},
                        {"widened", true},
                        {"sigma_beta_total_declared_arcsec", {2.1, 2.2, 2.3}}};
  const std::string render = R"JS((mc => {
  const d = document.createElement('div');
  d.innerHTML = modelCheckHtml(mc);
  return {text: d.textContent, rows: d.querySelectorAll('tr[data-group]').length,
          failed: d.querySelectorAll('tr.failed').length, advice: !!d.querySelector('[data-field=model-advice]')};
}))JS";
  json r = Eval(render + "(" + failing.dump() + ")");
  EXPECT_NE(r["text"].get<std::string>().find("model check: not consistent"), std::string::npos) << r;
  EXPECT_NE(r["text"].get<std::string>().find("about ×3.7"), std::string::npos) << r;
  EXPECT_NE(r["text"].get<std::string>().find("widened"), std::string::npos) << r;
  EXPECT_EQ(r["rows"], 2);
  EXPECT_EQ(r["failed"], 1);
  EXPECT_TRUE(r["advice"].get<bool>());
  r = Eval(render + R"(({consistent: true, level: 0.01, tests: [{group: "gyro_bias", chi2: 2, dof: 3,
                         p_value: 0.57, scale: 0.7, scale_upper: 2.9, applied_scale: 1}]}))");
  EXPECT_NE(r["text"].get<std::string>().find("model check: consistent"), std::string::npos) << r;
  EXPECT_EQ(r["rows"], 1);
  EXPECT_EQ(r["failed"], 0);
  EXPECT_FALSE(r["advice"].get<bool>());
  EXPECT_EQ(Eval("modelCheckHtml(undefined) + modelCheckHtml(null)"), "");
  ExpectNoProblems();
}

// The plan of the next hold (issue 16, SPEC §16) on a session's page, rendered from a progress that has one:
// the advice with its reason, `enough`, or why there is no plan; a session without a stand shows nothing.
TEST_F(ConsoleInChromium, ThePlanOfTheNextHoldIsShownWhenTheSessionHasOne) {
  StartServer();
  OpenPage("#/");
  WaitFor("typeof planCard === 'function'", "the page's script");
  const std::string render = R"JS((p => {
  const d = document.createElement('div');
  d.innerHTML = planCard(p);
  return {text: d.textContent, plan: !!d.querySelector('[data-field=plan]')};
}))JS";
  const json next = {
      {"state", "OPEN"},
      {"plan",
       {{"next_azimuth_deg", 30.0},
        {"next_tilt_deg", -15.0},
        {"hold_epochs", 2},
        {"enough", false},
        {"reason", "turn the azimuth by +15° to 30°: the rotation about VF z is the least determined"},
        {"sigma_total_arcsec", {4.81, 4.05, 3.83}},
        {"predicted_sigma_total_arcsec", {4.5, 3.51, 3.32}},
        {"target_sigma_arcsec", {3.11, 3.12, 2.84}},
        {"floor_sigma_arcsec", {2.31, 2.7, 2.14}}}}};
  json r = Eval(render + "(" + next.dump() + ")");
  const std::string text = r["text"].get<std::string>();
  EXPECT_NE(text.find("Next: azimuth 30.0°, tilt -15.0°, hold 2 epochs."), std::string::npos) << r;
  EXPECT_NE(text.find("the rotation about VF z is the least determined"), std::string::npos) << r;
  EXPECT_NE(text.find("4.50, 3.51, 3.32"), std::string::npos) << r;
  EXPECT_TRUE(r["plan"].get<bool>());
  json enough = next;
  enough["plan"]["enough"] = true;
  r = Eval(render + "(" + enough.dump() + ")");
  EXPECT_NE(r["text"].get<std::string>().find("Enough: finish the session."), std::string::npos) << r;
  r = Eval(render +
           R"JS(({state: 'OPEN', plan: {unavailable: 'epoch 1 carries no stand angles (stand_deg)'}}))JS");
  EXPECT_NE(r["text"].get<std::string>().find("No plan yet: epoch 1 carries no stand angles"),
            std::string::npos)
      << r;
  EXPECT_EQ(Eval("planCard({})"), "");
  // No advice for a session that ended; a session without a target says "none", not zeros.
  json ended = next;
  ended["state"] = "CALIBRATED";
  EXPECT_EQ(Eval("planCard(" + ended.dump() + ")"), "");
  json untargeted = next;
  untargeted["plan"]["target_sigma_arcsec"] = {0, 0, 0};
  r = Eval(R"JS((p => { const d = document.createElement('div'); d.innerHTML = planCard(p);
                       return d.querySelector('[data-field=target]').textContent; }))JS"
           "(" +
           untargeted.dump() + ")");
  EXPECT_EQ(r, "none");
  EXPECT_EQ(text.find("σ total now"), std::string::npos) << "one σ total on a page: the estimate's";
  ExpectNoProblems();
}

// A server with a tokens file: the page asks for a token when the server answers 401, and with an operator's
// token in the tab's sessionStorage it shows every session.
TEST_F(ConsoleInChromium, WithTokensThePageAsksForOneAndThenShowsTheSessions) {
  const std::string station = "tok-console-station-5e1a", op = "tok-console-operator-0b7c";
  json tokens = {{"tokens", json::array()}};
  tokens["tokens"].push_back(
      {{"name", "line-1"}, {"role", "station"}, {"sha256", server::Sha256Hex(station)}});
  tokens["tokens"].push_back(
      {{"name", "shift-lead"}, {"role", "operator"}, {"sha256", server::Sha256Hex(op)}});
  const std::string path = (dir_ / "tokens.json").string();
  std::ofstream(path) << tokens.dump(2);
  StartServer({"--auth-tokens", path});
  headers_ = {{"Authorization", "Bearer " + station}};
  const Station s = MakeStation(sim::Scenario::kShort, 32, "UNIT-CONSOLE-2", 50000);
  const std::string id =
      json::parse(Post("/v1/sessions", ProtoJson(OpenRequest(s, "console-2")))).value("session_id", "");
  ASSERT_FALSE(id.empty());

  OpenPage("#/");
  WaitFor("document.getElementById('tokenbox').classList.contains('shown')", "the token box on 401");
  EXPECT_EQ(Eval("document.querySelectorAll('tr[data-session]').length"), 0);
  EXPECT_EQ(Eval("document.getElementById('link').textContent"), "token needed");
  EXPECT_NE(Eval("document.getElementById('view').textContent").get<std::string>().find("accepts a token"),
            std::string::npos);
  // What the browser said is only the 401 itself.
  for (const std::string& p : browser_->problems) EXPECT_NE(p.find("401"), std::string::npos) << p;
  Screenshot("console-token.png");
  browser_->problems.clear();

  Eval("sessionStorage.setItem('astrocal-token', " + Js(op) + ")");
  std::string error;
  ASSERT_TRUE(browser_->Reload(&error)) << error;
  WaitFor("document.querySelector('tr[data-session=' + CSS.escape(" + Js(id) + ") + ']')",
          "the session with the operator's token");
  EXPECT_FALSE(Eval("document.getElementById('tokenbox').classList.contains('shown')").get<bool>());
  EXPECT_EQ(Eval("document.getElementById('link').textContent"), "live");

  // The unit's report opens by its route in a new tab: the token goes as the report cookie, which the
  // report routes take and the JSON routes do not.
  for (v1::IngestRequest p : s.packets) {
    p.set_session_id(id);
    Post("/v1/sessions/" + id + ":ingest", ProtoJson(p));
  }
  Post("/v1/sessions/" + id + ":finish", "");
  Eval("location.hash = '#/unit/UNIT-CONSOLE-2'");
  WaitFor("document.querySelector('iframe#reportframe')?.dataset.loaded === '1'",
          "the report's frame loaded");
  const std::string route = "/v1/calibrations/UNIT-CONSOLE-2/versions/1/report";
  EXPECT_EQ(Eval("document.getElementById('reportlink').getAttribute('href')"), route)
      << "the link is the report's route, not a copy of the page";
  const json plain = Eval("Promise.all([" + Js(route) +
                          ", '/v1/calibrations/UNIT-CONSOLE-2'].map(p => "
                          "fetch(p, {credentials: 'same-origin'}).then(r => r.status)))");
  EXPECT_EQ(plain, json::array({200, 401})) << "without the header: the report by its cookie, the JSON not";
  // The route as a new tab reads it: the page of the report, with the token only in the cookie.
  auto opened = httplib::Client("127.0.0.1", server_->http_port())
                    .Get(route, {{"Cookie", std::string("astrocal_report_token=") + op}});
  ASSERT_TRUE(opened);
  EXPECT_EQ(opened->status, 200);
  EXPECT_NE(opened->body.find("Calibration report"), std::string::npos);
  EXPECT_EQ(httplib::Client("127.0.0.1", server_->http_port())
                .Get(route, {{"Cookie", "astrocal_report_token=not-a-token"}})
                ->status,
            401);
  browser_->problems.erase(
      std::remove_if(browser_->problems.begin(), browser_->problems.end(),
                     [](const std::string& p) { return p.find("401") != std::string::npos; }),
      browser_->problems.end());
  ExpectOnlyServerRequests();
  ExpectNoProblems();
}

// Issue 28, items 2 and 4 (SPEC §19–§20): a unit type's page. Eleven units of one type, the twelfth with its
// star unit 0.05° off (180″ turned into its gyro data): the unit's version card says it is outside its type
// and links the type's page; that page draws the four control charts, a point per unit, and rings the twelfth
// on the γ chart as beyond 3σ, named in the rules' list.
TEST_F(ConsoleInChromium, AUnitTypesPageDrawsItsChartsAndRingsTheUnitMountedWrong) {
  StartServer({}, R"({"limits": {"estimate_refresh_s": 0}, "line": {"type_min_units": 10}})");
  for (int i = 1; i <= 12; ++i) {
    Station s =
        MakeStation(sim::Scenario::kShort, 100 + static_cast<uint64_t>(i), fmt::format("T-{:02}", i), 50000);
    s.file.device.unit_type = "SNS-4 rev B";
    const Matrix3d turn = so3::Exp(Vector3d(0, i == 12 ? 180.0 * so3::kArcsecToRad : 0.0, 0));
    const std::string id =
        json::parse(Post("/v1/sessions", ProtoJson(OpenRequest(s, fmt::format("t-{}", i)))))
            .value("session_id", "");
    for (v1::IngestRequest p : s.packets) {
      for (int k = 0; k + 2 < p.imu().rho_rad_size(); k += 3) {
        const Vector3d rho =
            turn * Vector3d(p.imu().rho_rad(k), p.imu().rho_rad(k + 1), p.imu().rho_rad(k + 2));
        for (int c = 0; c < 3; ++c) p.mutable_imu()->set_rho_rad(k + c, rho[c]);
      }
      p.set_session_id(id);
      Post("/v1/sessions/" + id + ":ingest", ProtoJson(p));
    }
    Post("/v1/sessions/" + id + ":finish", "");
  }
  const json stats = Get("/v1/types/SNS-4%20rev%20B/statistics?baseline=11");
  ASSERT_EQ(stats["units"], 12);
  OpenPage("#/unit/T-12");
  WaitFor("document.querySelector('[data-field=type-verdict]')?.textContent === 'outside its type'",
          "the twelfth unit outside its type");
  EXPECT_EQ(Eval("document.querySelector('[data-field=type-check]').dataset.outside"), "true");
  Eval("document.querySelector('[data-field=type-link]').click()");
  WaitFor("document.querySelectorAll('svg[data-field=control-chart]').length === 4",
          "the type's four charts");
  EXPECT_EQ(Eval("location.hash"), "#/type/SNS-4%20rev%20B");
  EXPECT_EQ(Eval("document.querySelector('[data-field=type-units]').textContent.split(' ')[0]"), "12");
  for (const char* series :
       {"beta_psi_arcsec", "beta_theta_arcsec", "beta_gamma_arcsec", "sigma_total_arcsec"})
    EXPECT_EQ(Eval(std::string("document.querySelectorAll('svg[data-series=") + series +
                   "] circle[data-point]').length"),
              12)
        << series;
  // The γ chart: its limits from the first 50 (here all 12) units; the unit mounted wrong is far out of them
  // all the same, and the page rings the first firing of each rule the server found, as the statistics say.
  const json gamma = Get("/v1/types/SNS-4%20rev%20B/statistics")["charts"][2];
  ASSERT_EQ(gamma["series"], "beta_gamma_arcsec");
  ASSERT_FALSE(gamma["fired"].empty()) << gamma.dump();
  EXPECT_EQ(gamma["fired"][0]["first_serial"], "T-12");
  EXPECT_EQ(
      Eval("document.querySelectorAll('svg[data-series=beta_gamma_arcsec] [data-field=rule-mark]').length"),
      gamma["fired"].size());
  EXPECT_EQ(
      Eval("document.querySelectorAll('[data-chart=beta_gamma_arcsec] [data-field=rules-fired] li').length"),
      gamma["fired"].size());
  // The unit mounted wrong is left out of the limits it is among (SPEC §20.1): drawn hollow, named under it.
  ASSERT_FALSE(gamma["baseline_excluded"].empty()) << gamma.dump();
  EXPECT_EQ(gamma["baseline_excluded"].back(), 11);
  EXPECT_EQ(Eval("document.querySelectorAll('svg[data-series=beta_gamma_arcsec] "
                 "circle[data-field=baseline-excluded]').length"),
            gamma["baseline_excluded"].size());
  EXPECT_NE(Eval("document.querySelector('[data-chart=beta_gamma_arcsec] "
                 "[data-field=baseline-excluded-list]').textContent")
                .get<std::string>()
                .find("T-12"),
            std::string::npos);
  ExpectLaidOut("the type's page");
  Screenshot("console-type.png");
  ExpectNoProblems();
  // The type's report (astrocal report --type): a figure per chart, a point per unit in each, the rules'
  // tables.
  const std::string html_path = (dir_ / "type-report.html").string();
  std::string out;
  ASSERT_EQ(
      RunCli("report --type 'SNS-4 rev B' --server " + server_->grpc_address() + " -o " + html_path, &out), 0)
      << out;
  std::ifstream in(html_path);
  const std::string html((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const auto count = [&](const std::string& what) {
    size_t n = 0;
    for (size_t at = html.find(what); at != std::string::npos; at = html.find(what, at + 1)) ++n;
    return n;
  };
  EXPECT_EQ(count("<figure>"), 4u);
  EXPECT_EQ(count("<circle class=\"datum\""), 4u * 12u);
  EXPECT_NE(html.find("Unit type report — SNS-4 rev B"), std::string::npos);
  const size_t table = html.find("data-chart=\"beta_gamma_arcsec\"");
  ASSERT_NE(table, std::string::npos);
  EXPECT_NE(html.find("<td>T-12</td>", table), std::string::npos);
  EXPECT_EQ(RunCli("report --type 'SNS-4 rev B' -o " + html_path, &out), 3) << "no --server: " << out;
}

}  // namespace
}  // namespace astrocal::testing
