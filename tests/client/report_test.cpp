// astrocal report: the paper's figures from a stored calibration and from a file, and the report of a failed
// session, rendered in headless Chromium (issue 14): no console errors, no request outside the page, every
// figure as wide as the page with both axes named and round tick labels, Fig. 3's bands about zero, and a
// screenshot under the build folder for a person to look at.
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <set>

#include "astrocal/core/calibration.h"
#include "astrocal/core/version.h"
#include "report_chromium.h"
#include "server_process.h"
#include "service_client.h"
#include "station_fixture.h"

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

fs::path OutputDir() {
  const fs::path dir = ASTROCAL_TEST_OUTPUT_DIR;
  fs::create_directories(dir);
  return dir;
}

std::string ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), {});
}

size_t Count(const std::string& text, const std::string& what) {
  size_t n = 0;
  for (size_t p = text.find(what); p != std::string::npos; p = text.find(what, p + 1)) ++n;
  return n;
}

// The SVG of one figure in the page's source.
std::string FigureSource(const std::string& page, const std::string& id) {
  const size_t at = page.find("<svg id=\"" + id + "\"");
  if (at == std::string::npos) return "";
  return page.substr(at, page.find("</svg>", at) - at);
}

// Tick labels are round: each parses as a number, they are evenly spaced by 1, 2 or 5 × 10ⁿ, and each is a
// whole multiple of that step.
void ExpectRoundTicks(const std::string& figure, const char* axis, const json& labels) {
  SCOPED_TRACE(figure + " " + axis);
  ASSERT_GE(labels.size(), 3u);
  std::set<double> values;
  for (const json& l : labels) {
    std::string text = l.get<std::string>();
    for (size_t p; (p = text.find("\u2212")) != std::string::npos;) text.replace(p, 3, "-");
    size_t used = 0;
    double v = 0;
    ASSERT_NO_THROW(v = std::stod(text, &used)) << text;
    ASSERT_EQ(used, text.size()) << "not a plain number: " << text;
    values.insert(v);
  }
  ASSERT_GE(values.size(), 3u);
  const std::vector<double> v(values.begin(), values.end());
  const double step = v[1] - v[0];
  for (size_t i = 1; i < v.size(); ++i) EXPECT_NEAR(v[i] - v[i - 1], step, 1e-9 * step) << "uneven ticks";
  const double exponent = std::floor(std::log10(step) + 1e-9), mantissa = step / std::pow(10.0, exponent);
  EXPECT_TRUE(std::abs(mantissa - 1) < 1e-9 || std::abs(mantissa - 2) < 1e-9 || std::abs(mantissa - 5) < 1e-9)
      << "step " << step;
  for (double x : v)
    EXPECT_NEAR(x / step, std::round(x / step), 1e-6) << x << " is not a multiple of " << step;
}

// What the page's figures are in the browser, measured in the DOM after layout.
const char* kFigureFacts = R"JS((() => {
  const bodyWidth = document.body.clientWidth;
  const texts = (svg, sel) => Array.from(svg.querySelectorAll(sel)).map(t => t.textContent.trim());
  return Array.from(document.querySelectorAll('svg.figure')).map(svg => {
    const r = svg.getBoundingClientRect();
    let outside = [];
    for (const t of svg.querySelectorAll('text')) {
      const b = t.getBoundingClientRect();
      if (b.width === 0 || b.left < r.left - 1 || b.right > r.right + 1 || b.top < r.top - 1 ||
          b.bottom > r.bottom + 1) outside.push(t.textContent);
    }
    const zero = svg.querySelector('line.zero');
    let bandPoints = 0, bandOffZero = 0;
    for (const p of svg.querySelectorAll('polygon.band')) {
      const pts = p.getAttribute('points').trim().split(/\s+/).map(s => s.split(',').map(Number));
      const n = pts.length / 2, z = zero ? Number(zero.getAttribute('y1')) : NaN;
      for (let i = 0; i < n; ++i, ++bandPoints)
        if (!(Math.abs((pts[i][1] + pts[2 * n - 1 - i][1]) / 2 - z) < 0.15)) ++bandOffZero;
    }
    // Fig. 1b: a label that covers a marker (a datum, a bundle's ring, the ✕, the view's words) or another label.
    const labels = Array.from(svg.querySelectorAll('text.bundle-name, text.worst-name'));
    const marks = Array.from(svg.querySelectorAll('.datum, circle.bundle, path.worst, text.grat')).concat(labels);
    const meets = (a, b) => a.left < b.right - 0.5 && b.left < a.right - 0.5 && a.top < b.bottom - 0.5 &&
                            b.top < a.bottom - 0.5;
    let labelHits = [];
    for (const l of labels) {
      const b = l.getBoundingClientRect();
      for (const m of marks)
        if (m !== l && meets(b, m.getBoundingClientRect()))
          labelHits.push(l.textContent + ' [' + [b.left, b.top, b.right, b.bottom].map(Math.round) + '] on ' +
                         (m.getAttribute('class') || m.tagName) + ' ' + (m.textContent || '') + ' [' +
                         ['left', 'top', 'right', 'bottom'].map(k => Math.round(m.getBoundingClientRect()[k])) +
                         ']');
    }
    return {id: svg.id, width: r.width, height: r.height, bodyWidth, labels: labels.length, labelHits,
            xLabels: texts(svg, '.axis-label.x'), yLabels: texts(svg, '.axis-label.y'),
            xTicks: texts(svg, '.tick.x'), yTicks: texts(svg, '.tick.y'),
            data: svg.querySelectorAll('.datum').length, outside, bandPoints, bandOffZero};
  });
})())JS";

// Loads the page in Chromium at a wide window, checks it there and writes its screenshot; the facts of its
// figures by id.
std::map<std::string, json> CheckInChromium(const std::string& html, const std::string& png,
                                            std::string* text) {
  std::map<std::string, json> facts;
  std::string error;
  auto browser = HeadlessChromium::Start(
      (TestTempDir() / ("chromium-" + fs::path(png).stem().string())).string(), &error);
  EXPECT_TRUE(browser) << error;
  if (!browser) return facts;
  EXPECT_TRUE(browser->Load("file://" + html, 1600, 1000, &error)) << error;
  EXPECT_TRUE(browser->problems.empty()) << ::testing::PrintToString(browser->problems);
  for (const std::string& url : browser->requested_urls)
    EXPECT_EQ(url.rfind("file://", 0), 0u) << "the page requested " << url;
  const json figures = browser->Evaluate(kFigureFacts, &error);
  EXPECT_TRUE(figures.is_array()) << error;
  for (const json& f : figures) {
    const std::string id = f["id"].get<std::string>();
    facts[id] = f;
    SCOPED_TRACE(id);
    // As wide as the page's text (a 1600-pixel window), with every label inside the figure.
    EXPECT_GE(f["width"].get<double>(), 0.97 * f["bodyWidth"].get<double>());
    EXPECT_GT(f["bodyWidth"].get<double>(), 1400);
    EXPECT_TRUE(f["outside"].empty()) << f["outside"].dump();
    // Both axes named, with their units; round ticks on both.
    EXPECT_FALSE(f["xLabels"].empty());
    EXPECT_FALSE(f["yLabels"].empty());
    for (const json& l : f["xLabels"]) EXPECT_GT(l.get<std::string>().size(), 3u) << l;
    for (const json& l : f["yLabels"]) EXPECT_GT(l.get<std::string>().size(), 3u) << l;
    ExpectRoundTicks(id, "x", f["xTicks"]);
    ExpectRoundTicks(id, "y", f["yTicks"]);
    EXPECT_EQ(f["bandOffZero"].get<int>(), 0) << "a band not centred on zero";
    EXPECT_TRUE(f["labelHits"].empty()) << "labels on markers: " << f["labelHits"].dump();
  }
  *text = browser->Evaluate("document.body.innerText", &error).get<std::string>();
  EXPECT_TRUE(browser->Screenshot(png, &error)) << error;
  EXPECT_GT(fs::file_size(png), 50000u);  // a blank page of that size is a few kB
  EXPECT_TRUE(browser->problems.empty()) << ::testing::PrintToString(browser->problems);
  return facts;
}

TEST(Report, TheReportHasThePapersFiguresAndRendersInChromium) {
  ServerProcess server({.db = (TestTempDir() / "report.db").string()});
  ASSERT_TRUE(server.ok());
  const Station s = MakeStation(sim::Scenario::kPaper, 14, "UNIT-REPORT");
  const std::string file = (TestTempDir() / "report.jsonl.gz").string();
  ASSERT_TRUE(format::WriteSessionFile(s.file, file).ok());
  std::string out;
  ASSERT_EQ(RunCli("stream " + file + " --server " + server.grpc_address(), &out), 0) << out;
  const std::string html = (TestTempDir() / "report.html").string();
  ASSERT_EQ(RunCli("report UNIT-REPORT --server " + server.grpc_address() + " -o " + html, &out), 0) << out;
  const std::string offline_html = (TestTempDir() / "report_offline.html").string();
  ASSERT_EQ(RunCli("report " + file + " -o " + offline_html, &out), 0) << out;
  for (const std::string& path : {html, offline_html}) {
    SCOPED_TRACE(path);
    const std::string page = ReadAll(path);
    // Self-contained: nothing loaded from elsewhere.
    EXPECT_EQ(page.find("src="), std::string::npos);
    EXPECT_EQ(page.find("href="), std::string::npos);
    EXPECT_EQ(page.find("<script"), std::string::npos);
    // The four figures of the paper (Fig. 3 as one figure per axis), each with data drawn.
    for (const char* id : {"fig1b", "fig2a", "fig2b", "fig3x", "fig3y", "fig3z"}) {
      const std::string figure = FigureSource(page, id);
      ASSERT_FALSE(figure.empty()) << id;
      EXPECT_NE(figure.find("viewBox="), std::string::npos) << id;
      EXPECT_EQ(figure.find(" width=\"7"), std::string::npos) << id << ": a fixed width";
      EXPECT_GE(Count(figure, "class=\"datum\""), std::string(id).rfind("fig3", 0) == 0 ? 1u : 50u) << id;
    }
    // The header: version, date, source, the session's size, the estimator, the §9 figures.
    EXPECT_NE(page.find(std::string("astrocal ") + kVersion), std::string::npos);
    EXPECT_NE(page.find("UNIT-REPORT"), std::string::npos);
    for (const char* key : {"written (UTC)", "source", "duration", "epochs", "IMU samples", "increments",
                            "estimator", "§9 before calibration", "§9 residuals", "§9 dead reckoning"})
      EXPECT_NE(page.find(std::string("<th>") + key), std::string::npos) << key;
  }
  EXPECT_NE(ReadAll(html).find("server " + server.grpc_address() + " · serial UNIT-REPORT · version 1"),
            std::string::npos);
  EXPECT_NE(ReadAll(offline_html).find("file " + fs::absolute(file).string()), std::string::npos);
  // Offline, the document's header keys are empty (version 0): the report does not show them.
  for (const char* stored : {"· version", "· stored", "· session", "stored by"})
    EXPECT_EQ(ReadAll(offline_html).find(stored), std::string::npos) << stored;
  // The same data, the same header row by row offline and served (issue 25), but for who wrote it, when and
  // from where; the sign-off block in both.
  const auto rows = [](const std::string& page) {
    std::map<std::string, std::string> found;
    const std::string head = page.substr(page.find("<table class=\"head\">"));
    const std::string table = head.substr(0, head.find("</table>"));
    for (size_t at = table.find("<tr><th>"); at != std::string::npos; at = table.find("<tr><th>", at + 1)) {
      const size_t th = at + 8, end_th = table.find("</th><td>", th),
                   end_td = table.find("</td></tr>", end_th);
      found[table.substr(th, end_th - th)] = table.substr(end_th + 9, end_td - end_th - 9);
    }
    return found;
  };
  std::map<std::string, std::string> served = rows(ReadAll(html)), offline = rows(ReadAll(offline_html));
  for (const char* differs : {"made by", "written (UTC)", "source"}) {
    EXPECT_EQ(served.erase(differs), 1u) << differs;
    EXPECT_EQ(offline.erase(differs), 1u) << differs;
  }
  // The line's memory (SPEC §19) is the server's: offline there is no line to compare with.
  EXPECT_NE(served["against its type (§19)"].find("not judged"), std::string::npos);
  EXPECT_EQ(served.erase("against its type (§19)"), 1u);
  EXPECT_EQ(offline.count("against its type (§19)"), 0u);
  EXPECT_EQ(served, offline);
  for (const char* key : {"session start (UTC)", "IMU samples", "verdict (§17)", "acceptance limits"})
    EXPECT_TRUE(served.count(key)) << key;
  EXPECT_NE(served["verdict (§17)"].find("ACCEPTED"), std::string::npos) << served["verdict (§17)"];
  // The IMU samples are those the core integrated: every sample of the file between its first and last
  // epoch's intervals, at most the file's.
  const int64_t samples = std::stoll(served["IMU samples"]);
  EXPECT_GT(samples, 0);
  EXPECT_LE(samples, s.file.sample_count());
  for (const std::string& path : {html, offline_html}) {
    const std::string page = ReadAll(path);
    EXPECT_NE(page.find("<h2>Sign-off</h2>"), std::string::npos) << path;
    EXPECT_NE(page.find("<th>accepted by (name)</th>"), std::string::npos) << path;
  }
  // Headless Chromium renders it (Debian's chromium, installed by deploy/install-deps.sh).
  if (access("/usr/bin/chromium", X_OK) != 0)
    GTEST_SKIP() << "chromium is not installed: run deploy/install-deps.sh";
  std::string text;
  const auto facts = CheckInChromium(html, (OutputDir() / "report.png").string(), &text);
  for (const char* id : {"fig1b", "fig2a", "fig2b", "fig3x", "fig3y", "fig3z"})
    EXPECT_TRUE(facts.count(id)) << id;
  if (facts.count("fig3x")) {
    EXPECT_GT(facts.at("fig3x")["bandPoints"].get<int>(), 50);  // Fig. 3's bands
  }
  if (facts.count("fig1b")) {
    EXPECT_GE(facts.at("fig1b")["data"].get<int>(), 100);  // both views
  }
  EXPECT_NE(text.find("calibrated"), std::string::npos);
  std::string offline_text;
  CheckInChromium(offline_html, (OutputDir() / "report_offline.png").string(), &offline_text);
}

TEST(Report, AFailedSessionStillGetsItsReportWithTheMissingAxis) {
  const std::string file = (TestTempDir() / "single_axis.jsonl.gz").string();
  std::string out;
  ASSERT_EQ(RunCli("simulate --scenario single-axis --seed 1 -o " + file, &out), 0) << out;
  const std::string html = (TestTempDir() / "report_failed.html").string();
  ASSERT_EQ(RunCli("report " + file + " -o " + html, &out), 2) << out;  // the condition's exit code
  ASSERT_TRUE(fs::exists(html));
  const std::string page = ReadAll(html);
  EXPECT_NE(page.find("NO CALIBRATION"), std::string::npos);
  EXPECT_EQ(page.find("FAILED_PRECONDITION"), std::string::npos) << "no internal status prefix for a person";
  EXPECT_NE(page.find("the two-distinct-axes condition fails"), std::string::npos);
  EXPECT_NE(page.find("FAILS"), std::string::npos);
  EXPECT_NE(page.find("<p class=\"advice\">missing axis"), std::string::npos);  // the advice in words
  EXPECT_EQ(page.find("β, deg"), std::string::npos);                            // no β
  EXPECT_EQ(page.find("P_β (arcsec²)"), std::string::npos);
  const std::string fig1b = FigureSource(page, "fig1b");
  ASSERT_FALSE(fig1b.empty());
  EXPECT_NE(fig1b.find("missing axis</text>"), std::string::npos);  // the ✕, named, in each view
  EXPECT_EQ(Count(fig1b, "class=\"worst\""), 3u);                   // two views and the legend
  EXPECT_GE(Count(fig1b, "class=\"datum\""), 10u);
  EXPECT_FALSE(FigureSource(page, "fig2a").empty());  // needs no β
  EXPECT_TRUE(FigureSource(page, "fig2b").empty());
  EXPECT_TRUE(FigureSource(page, "fig3x").empty());
  EXPECT_NE(page.find("<th>IMU samples</th>"), std::string::npos);
  if (access("/usr/bin/chromium", X_OK) != 0)
    GTEST_SKIP() << "chromium is not installed: run deploy/install-deps.sh";
  std::string text;
  const auto facts = CheckInChromium(html, (OutputDir() / "report_failed.png").string(), &text);
  EXPECT_TRUE(facts.count("fig1b"));
  EXPECT_TRUE(facts.count("fig2a"));
  EXPECT_NE(text.find("NO CALIBRATION"), std::string::npos);
  EXPECT_NE(text.find("missing axis"), std::string::npos);
}

// The browser check itself: it sees what a page says on its console, throws, and fetches from elsewhere.
TEST(Report, TheBrowserCheckSeesConsoleErrorsExceptionsAndRequestsElsewhere) {
  if (access("/usr/bin/chromium", X_OK) != 0)
    GTEST_SKIP() << "chromium is not installed: run deploy/install-deps.sh";
  const std::string html = (TestTempDir() / "bad_page.html").string();
  std::ofstream(html)
      << "<!DOCTYPE html><html><body><p>bad</p><script>console.error('boom');</script>"
         "<img src=\"http://127.0.0.1:65530/x.png\"><script>throw new Error('thrown');</script>"
         "</body></html>";
  std::string error;
  auto browser = HeadlessChromium::Start((TestTempDir() / "chromium-bad").string(), &error);
  ASSERT_TRUE(browser) << error;
  ASSERT_TRUE(browser->Load("file://" + html, 800, 600, &error)) << error;
  std::string problems;
  for (const std::string& p : browser->problems) problems += p + "\n";
  EXPECT_NE(problems.find("console.error: \"boom\""), std::string::npos) << problems;
  EXPECT_NE(problems.find("thrown"), std::string::npos) << problems;
  EXPECT_NE(std::find(browser->requested_urls.begin(), browser->requested_urls.end(),
                      "http://127.0.0.1:65530/x.png"),
            browser->requested_urls.end());
  EXPECT_EQ(browser->Evaluate("document.querySelector('p').textContent", &error), "bad") << error;
}

}  // namespace
}  // namespace astrocal::testing
