#include "report_chromium.h"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <fstream>

namespace astrocal::testing {

using nlohmann::json;

std::unique_ptr<HeadlessChromium> HeadlessChromium::Start(const std::string& user_data_dir,
                                                          std::string* error) {
  signal(SIGPIPE, SIG_IGN);  // a browser that died is a failed write, not the end of the test process
  int to[2], from[2];
  if (pipe(to) != 0 || pipe(from) != 0) {
    *error = "pipe failed";
    return nullptr;
  }
  const pid_t pid = fork();
  if (pid == 0) {
    // The browser reads commands on fd 3 and writes answers on fd 4: move the pipe ends out of the way first.
    const int in = fcntl(to[0], F_DUPFD, 10), out = fcntl(from[1], F_DUPFD, 10);
    dup2(in, 3);
    dup2(out, 4);
    const int null = open("/dev/null", O_WRONLY);
    dup2(null, 1);
    dup2(null, 2);
    for (int fd = 5; fd < 256; ++fd) close(fd);
    const std::string profile = "--user-data-dir=" + user_data_dir;
    execl("/usr/bin/chromium", "chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
          "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
          "--disable-extensions", "--hide-scrollbars", "--remote-debugging-pipe", profile.c_str(),
          static_cast<char*>(nullptr));
    _exit(127);
  }
  close(to[0]);
  close(from[1]);
  std::unique_ptr<HeadlessChromium> c(new HeadlessChromium());
  c->pid_ = pid;
  c->to_browser_ = to[1];
  c->from_browser_ = from[0];
  if (c->Call("Browser.getVersion", json::object(), true, error, 60).is_null()) return nullptr;
  return c;
}

HeadlessChromium::~HeadlessChromium() {
  if (pid_ <= 0) return;
  std::string ignored;
  if (to_browser_ >= 0) Call("Browser.close", json::object(), true, &ignored, 10);
  for (int i = 0; i < 100; ++i) {
    if (waitpid(pid_, nullptr, WNOHANG) == pid_) {
      pid_ = -1;
      break;
    }
    usleep(50000);
  }
  if (pid_ > 0) {
    kill(pid_, SIGKILL);
    waitpid(pid_, nullptr, 0);
  }
  close(to_browser_);
  close(from_browser_);
}

bool HeadlessChromium::ReadMessage(double timeout_s, json* message) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  for (;;) {
    if (const size_t end = buffer_.find('\0'); end != std::string::npos) {
      *message = json::parse(buffer_.substr(0, end), nullptr, false);
      buffer_.erase(0, end + 1);
      return !message->is_discarded();
    }
    const auto left =
        std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) return false;
    pollfd p{from_browser_, POLLIN, 0};
    if (poll(&p, 1, static_cast<int>(left.count())) <= 0) return false;
    char chunk[65536];
    const ssize_t n = read(from_browser_, chunk, sizeof chunk);
    if (n <= 0) return false;
    buffer_.append(chunk, static_cast<size_t>(n));
  }
}

void HeadlessChromium::HandleEvent(const json& e) {
  const std::string method = e.value("method", "");
  const json& p = e.contains("params") ? e["params"] : json::object();
  if (method == "Page.loadEventFired") {
    loaded_ = true;
  } else if (method == "Runtime.consoleAPICalled") {
    const std::string type = p.value("type", "");
    if (type == "error" || type == "warning" || type == "assert") {
      std::string text;
      for (const json& a : p["args"])
        text += a.contains("value") ? a["value"].dump() : a.value("description", "?");
      problems.push_back("console." + type + ": " + text);
    }
  } else if (method == "Runtime.exceptionThrown") {
    problems.push_back("exception: " + p["exceptionDetails"].dump());
  } else if (method == "Log.entryAdded") {
    const std::string level = p["entry"].value("level", "");
    if (level == "error" || level == "warning")
      problems.push_back("log." + level + ": " + p["entry"].value("text", ""));
  } else if (method == "Network.requestWillBeSent") {
    requested_urls.push_back(p["request"].value("url", ""));
  }
}

json HeadlessChromium::Call(const std::string& method, const json& params, bool browser, std::string* error,
                            double timeout_s) {
  const int id = next_id_++;
  json command = {{"id", id}, {"method", method}, {"params", params}};
  if (!browser) command["sessionId"] = session_;
  const std::string text = command.dump() + '\0';
  for (size_t sent = 0; sent < text.size();) {
    const ssize_t n = write(to_browser_, text.data() + sent, text.size() - sent);
    if (n <= 0) {
      *error = method + ": cannot write to the browser";
      return nullptr;
    }
    sent += static_cast<size_t>(n);
  }
  json message;
  while (ReadMessage(timeout_s, &message)) {
    if (message.contains("id") && message["id"] == id) {
      if (message.contains("error")) {
        *error = method + ": " + message["error"].dump();
        return nullptr;
      }
      return message.contains("result") ? message["result"] : json::object();
    }
    if (message.contains("method")) HandleEvent(message);
  }
  *error = method + ": no answer within " + std::to_string(timeout_s) + " s";
  return nullptr;
}

bool HeadlessChromium::Load(const std::string& url, int width, int height, std::string* error) {
  const json target = Call("Target.createTarget", {{"url", "about:blank"}}, true, error);
  if (target.is_null()) return false;
  const json attached =
      Call("Target.attachToTarget", {{"targetId", target["targetId"]}, {"flatten", true}}, true, error);
  if (attached.is_null()) return false;
  session_ = attached["sessionId"].get<std::string>();
  for (const char* domain : {"Page.enable", "Runtime.enable", "Log.enable", "Network.enable"})
    if (Call(domain, json::object(), false, error).is_null()) return false;
  if (Call("Emulation.setDeviceMetricsOverride",
           {{"width", width}, {"height", height}, {"deviceScaleFactor", 1}, {"mobile", false}}, false, error)
          .is_null())
    return false;
  loaded_ = false;
  if (Call("Page.navigate", {{"url", url}}, false, error).is_null()) return false;
  return WaitForLoad("Page.navigate", error);
}

bool HeadlessChromium::WaitForLoad(const std::string& what, std::string* error) {
  json message;
  while (!loaded_) {
    if (!ReadMessage(60, &message)) {
      *error = what + ": no load event within 60 s";
      return false;
    }
    if (message.contains("method")) HandleEvent(message);
  }
  return true;
}

bool HeadlessChromium::Reload(std::string* error) {
  loaded_ = false;
  if (Call("Page.reload", json::object(), false, error).is_null()) return false;
  return WaitForLoad("Page.reload", error);
}

void HeadlessChromium::Pump(double seconds) {
  const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  json message;
  for (;;) {
    const double left = std::chrono::duration<double>(until - std::chrono::steady_clock::now()).count();
    if (left <= 0 || !ReadMessage(left, &message)) return;
    if (message.contains("method")) HandleEvent(message);
  }
}

bool HeadlessChromium::WaitFor(const std::string& expression, double timeout_s, std::string* error) {
  const auto until = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  std::string last;
  for (;;) {
    std::string why;
    const json value = Evaluate("!!(" + expression + ")", &why);
    if (value.is_boolean() && value.get<bool>()) return true;
    last = why.empty() ? value.dump() : why;
    if (std::chrono::steady_clock::now() >= until) break;
    Pump(0.1);
  }
  *error = "waited " + std::to_string(static_cast<int>(timeout_s)) + " s for `" + expression +
           "` (last: " + last + ")";
  return false;
}

json HeadlessChromium::Evaluate(const std::string& expression, std::string* error) {
  const json r =
      Call("Runtime.evaluate", {{"expression", expression}, {"returnByValue", true}, {"awaitPromise", true}},
           false, error);
  if (r.is_null()) return nullptr;
  if (r.contains("exceptionDetails")) {
    *error = "Runtime.evaluate: " + r["exceptionDetails"].dump();
    return nullptr;
  }
  return r["result"].contains("value") ? r["result"]["value"] : json();
}

bool HeadlessChromium::Screenshot(const std::string& path, std::string* error) {
  const json r =
      Call("Page.captureScreenshot", {{"format", "png"}, {"captureBeyondViewport", true}}, false, error);
  if (r.is_null()) return false;
  std::ofstream out(path, std::ios::binary);
  out << DecodeBase64(r["data"].get<std::string>());
  return static_cast<bool>(out);
}

std::string DecodeBase64(const std::string& text) {
  std::string out;
  unsigned bits = 0;
  int count = 0;
  for (char c : text) {
    int v;
    if (c >= 'A' && c <= 'Z')
      v = c - 'A';
    else if (c >= 'a' && c <= 'z')
      v = c - 'a' + 26;
    else if (c >= '0' && c <= '9')
      v = c - '0' + 52;
    else if (c == '+')
      v = 62;
    else if (c == '/')
      v = 63;
    else
      continue;  // '=' and line breaks
    bits = (bits << 6) | static_cast<unsigned>(v);
    if ((count += 6) >= 8) {
      count -= 8;
      out += static_cast<char>((bits >> count) & 0xFF);
    }
  }
  return out;
}

}  // namespace astrocal::testing
