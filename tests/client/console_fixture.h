// The console's tests in Chromium (console_browser_test, console_verdicts_test): a real astrocal-server, the
// page driven over the DevTools protocol, what the page shows read in its DOM.
#pragma once

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "report_chromium.h"
#include "server_process.h"
#include "service_client.h"
#include "station_fixture.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {

namespace fs = std::filesystem;
using nlohmann::json;

constexpr double kGuardS = 60;  // every wait on the page: a guard against a hang, not a measured time
constexpr int kWidth = 1400, kHeight = 900;

inline fs::path OutputDir() {
  const fs::path dir = ASTROCAL_TEST_OUTPUT_DIR;
  fs::create_directories(dir);
  return dir;
}

// A JavaScript string literal (a JSON string is one).
inline std::string Js(const std::string& text) {
  return json(text).dump();
}

// β as the console prints it: three angles in degrees with `digits` decimals.
inline std::string Triple(const json& v, int digits) {
  return fmt::format("{:.{}f}, {:.{}f}, {:.{}f}°", v[0].get<double>(), digits, v[1].get<double>(), digits,
                     v[2].get<double>(), digits);
}
inline json PerAngle(const json& v, int digits) {
  json out = json::array();
  for (int i = 0; i < 3; ++i) out.push_back(fmt::format("{:.{}f}°", v[i].get<double>(), digits));
  return out;
}

// What is wrong with the page's layout: SVG shapes nested in shapes (never drawn: an unquoted attribute value
// before "/>" leaves its element open), boxes that scroll sideways, a page wider than the window.
inline const char* const kLayoutProblems = R"JS((() => {
  const out = [];
  const shapes = 'line,path,circle,rect,polyline,polygon,ellipse';
  for (const e of document.querySelectorAll(shapes.split(',').map(s => 'svg ' + s + ' > *:not(title)').join(',')))
    out.push('a <' + e.tagName + '> inside a <' + e.parentNode.tagName + '>');
  for (const c of document.querySelectorAll('.card'))
    if (c.scrollWidth > c.clientWidth + 1) out.push('a card scrolls sideways: ' + c.scrollWidth + ' > ' + c.clientWidth + ' px: ' + c.textContent.slice(0, 60));
  for (const svg of document.querySelectorAll('svg')) {
    const r = svg.getBoundingClientRect();
    for (const t of svg.querySelectorAll('text')) {
      const b = t.getBoundingClientRect();
      if (b.width > 0 && (b.left < r.left - 1 || b.right > r.right + 1 || b.top < r.top - 1 || b.bottom > r.bottom + 1))
        out.push('a label outside its figure: ' + t.textContent);
    }
  }
  if (document.documentElement.scrollWidth > window.innerWidth) out.push('the page is wider than the window');
  return out;
})())JS";

// What a row of the sessions list shows, read in the DOM.
inline std::string RowFacts(const std::string& id) {
  return R"JS((() => {
  const r = document.querySelector('tr[data-session=' + CSS.escape()JS" +
         Js(id) + R"JS() + ']');
  if (!r) return null;
  const text = f => { const e = r.querySelector('[data-field=' + f + ']'); return e ? e.textContent.trim() : null; };
  const bars = Array.from(r.querySelectorAll('[data-field=excitation] .bar > span'));
  const spark = r.querySelector('svg[data-field=sparkline]');
  const angles = f => Array.from(r.querySelectorAll('[data-field=' + f + '] [data-angle]')).map(e => e.textContent);
  return {state: text('state'), condition: text('condition'), beta: text('beta'), sigma: text('sigma'),
          betaAngles: angles('beta'), sigmaAngles: angles('sigma'),
          packets: text('packets'), bars: bars.length,
          barsDrawn: bars.filter(b => parseFloat(b.style.width) > 0).length,
          barsOk: bars.filter(b => b.classList.contains('ok')).length,
          marks: r.querySelectorAll('[data-field=excitation] .bar > i').length,
          sparkPaths: spark ? Array.from(spark.querySelectorAll('path'))
                                  .filter(p => (p.getAttribute('d').match(/L/g) || []).length >= 1).length : 0};
})())JS";
}

class ConsoleInChromium : public ::testing::Test {
 protected:
  void SetUp() override {
    if (access("/usr/bin/chromium", X_OK) != 0)
      GTEST_SKIP() << "chromium is not installed: run deploy/install-deps.sh";
    dir_ = TestTempDir() / ::testing::UnitTest::GetInstance()->current_test_info()->name();
    fs::create_directories(dir_);
  }
  // config: the server's config file (its limits: a stalled station's time, the condition's due increments).
  void StartServer(std::vector<std::string> extra_args = {},
                   const std::string& config = R"({"limits": {"estimate_refresh_s": 0}})") {
    ServerOptions o;
    o.db = (dir_ / "console.db").string();
    o.config = (dir_ / "console.json").string();
    std::ofstream(o.config) << config;
    o.extra_args = std::move(extra_args);
    server_ = std::make_unique<ServerProcess>(o);
    ASSERT_TRUE(server_->ok()) << server_->Log();
    origin_ = fmt::format("http://127.0.0.1:{}", server_->http_port());
    http_ = std::make_unique<httplib::Client>("127.0.0.1", server_->http_port());
    http_->set_read_timeout(60, 0);
  }
  void OpenPage(const std::string& fragment, int width = kWidth) {
    std::string error;
    browser_.reset();  // one browser on the profile at a time: a second would hand its page to the first
    browser_ = HeadlessChromium::Start((dir_ / "chromium").string(), &error);
    ASSERT_TRUE(browser_) << error;
    ASSERT_TRUE(browser_->Load(origin_ + "/" + fragment, width, kHeight, &error)) << error;
  }
  // Waits (≤ 60 s) until the expression holds on the page.
  void WaitFor(const std::string& expression, const std::string& what) {
    std::string error;
    ASSERT_TRUE(browser_->WaitFor(expression, kGuardS, &error)) << what << ": " << error;
  }
  json Eval(const std::string& expression) {
    std::string error;
    json v = browser_->Evaluate(expression, &error);
    EXPECT_TRUE(error.empty()) << error;
    return v;
  }
  json Get(const std::string& path) {
    auto res = http_->Get(path, headers_);
    EXPECT_TRUE(res && res->status == 200) << path << ": " << (res ? res->body : "no answer");
    return res ? json::parse(res->body, nullptr, false) : json();
  }
  std::string Post(const std::string& path, const std::string& body) {
    auto res = http_->Post(path, headers_, body, "application/json");
    EXPECT_TRUE(res && res->status == 200) << path << ": " << (res ? res->body : "no answer");
    return res ? res->body : "";
  }
  // The page asked only its server (or for data:, blob: and about: URLs, which are its own).
  void ExpectOnlyServerRequests() {
    ASSERT_FALSE(browser_->requested_urls.empty());
    for (const std::string& url : browser_->requested_urls) {
      const bool own = url.rfind(origin_ + "/", 0) == 0 || url.rfind("data:", 0) == 0 ||
                       url.rfind("blob:", 0) == 0 || url.rfind("about:", 0) == 0;
      EXPECT_TRUE(own) << "the page requested " << url;
    }
  }
  void ExpectNoProblems() {
    EXPECT_TRUE(browser_->problems.empty()) << ::testing::PrintToString(browser_->problems) << "\nrequests "
                                            << ::testing::PrintToString(browser_->requested_urls);
  }
  // A screenshot under the build folder; not a blank page.
  void Screenshot(const std::string& name) {
    const std::string png = (OutputDir() / name).string();
    std::string error;
    ASSERT_TRUE(browser_->Screenshot(png, &error)) << error;
    EXPECT_GT(fs::file_size(png), 20000u) << png;
  }
  // Every figure drawn, nothing scrolls sideways at the window's width.
  void ExpectLaidOut(const std::string& view) {
    const json problems = Eval(kLayoutProblems);
    EXPECT_TRUE(problems.empty()) << view << ": " << problems.dump(1);
  }

  fs::path dir_;
  std::unique_ptr<ServerProcess> server_;
  std::unique_ptr<httplib::Client> http_;
  httplib::Headers headers_;
  std::string origin_;
  std::unique_ptr<HeadlessChromium> browser_;
};

}  // namespace astrocal::testing
