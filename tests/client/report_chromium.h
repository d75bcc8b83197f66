// Headless Chromium (Debian's) driven over the DevTools protocol for the browser tests of the report and the
// operator's console (issue 14):
// the browser is started with --remote-debugging-pipe, so the protocol runs on two pipes (fds 3 and 4, each
// message a JSON text ending in NUL) and needs neither a port nor a WebSocket. It loads a page at a given
// window size, collects its console messages, exceptions, log entries and requests, evaluates JavaScript and
// takes a full-page screenshot.
#pragma once

#include <sys/types.h>

#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace astrocal::testing {

class HeadlessChromium {
 public:
  // nullptr with *error when /usr/bin/chromium cannot be started or does not answer.
  static std::unique_ptr<HeadlessChromium> Start(const std::string& user_data_dir, std::string* error);
  ~HeadlessChromium();

  // One page: a new tab of width × height CSS pixels that loads `url` and waits for its load event.
  // False with *error on a protocol error or a timeout.
  bool Load(const std::string& url, int width, int height, std::string* error);
  // The value of a JavaScript expression on the page (returned by value; a promise is awaited), or null with
  // *error.
  nlohmann::json Evaluate(const std::string& expression, std::string* error);
  // A PNG of the whole page (beyond the window), written to `path`.
  bool Screenshot(const std::string& path, std::string* error);
  // Polls (every 100 ms, handling the page's events meanwhile) until the JavaScript expression is truthy.
  // False after `timeout_s` with *error naming the expression and its last value or exception.
  bool WaitFor(const std::string& expression, double timeout_s, std::string* error);
  // Reloads the page and waits for its load event.
  bool Reload(std::string* error);

  // What the page said while loading and since: console calls of type error or warning, uncaught
  // exceptions, log entries of level error or warning ("type: text" each).
  std::vector<std::string> problems;
  std::vector<std::string> requested_urls;  // every URL the page requested

 private:
  HeadlessChromium() = default;
  // Sends a command (to the page's session unless `browser`) and waits for its answer; events read meanwhile
  // are handled. The answer's "result", or null with *error.
  nlohmann::json Call(const std::string& method, const nlohmann::json& params, bool browser,
                      std::string* error, double timeout_s = 60);
  bool ReadMessage(double timeout_s, nlohmann::json* message);
  void HandleEvent(const nlohmann::json& event);
  // Handles the events that come within `seconds`.
  void Pump(double seconds);
  bool WaitForLoad(const std::string& what, std::string* error);

  pid_t pid_ = -1;
  int to_browser_ = -1, from_browser_ = -1;
  std::string buffer_, session_;
  int next_id_ = 1;
  bool loaded_ = false;
};

// Standard base64 (the screenshot's encoding) to bytes.
std::string DecodeBase64(const std::string& text);

}  // namespace astrocal::testing
