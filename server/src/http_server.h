// The REST port's HTTP server: cpp-httplib parses and routes the requests; the connections are ours (issue
// 11), so that careless and hostile clients cannot take the port from the others:
// - at most limits.max_http_connections at once; one more is answered 503 at once and closed;
// - each request's head and body must arrive within limits.http_request_timeout_s of its first byte, however
//   slowly they trickle (a client one byte every few seconds is answered 408 and cut off);
// - an idle keep-alive connection is closed after 5 s, and at once when the server stops.
#pragma once

// The session layer (and Eigen) first: httplib.h pulls in system headers whose macros break Eigen's.
#include "config.h"
// clang-format off
#include <httplib.h>
// clang-format on

#include <atomic>
#include <functional>
#include <memory>

typedef struct ssl_ctx_st SSL_CTX;

namespace astrocal::server {

class HttpServer final : public httplib::Server {
 public:
  explicit HttpServer(const Limits& limits);
  // TLS on this port (before Bind): the certificate chain and key; with client_ca, a client certificate
  // signed by it is required. An error names the file and what OpenSSL found.
  Status EnableTls(const TlsSettings& tls);
  ~HttpServer() override;
  HttpServer(const HttpServer&) = delete;
  HttpServer& operator=(const HttpServer&) = delete;

  // Binds HOST:PORT (port 0: any free port) with a listen queue of 1024 (cpp-httplib's own is 5, which makes
  // a burst of connections wait seconds for SYN retries). The port bound, or -1.
  int Bind(const std::string& host, int port);
  int active_connections() const { return active_.load(); }
  bool stopping() const { return stopping_.load(); }
  // Called by a route that did not read its whole body: the connection closes after the response.
  static void CloseConnectionAfterResponse();
  // Whether the request being read on this thread ran out of its time (limits.http_request_timeout_s).
  static bool RequestTimedOut();
  // The subject of the verified client certificate of the connection this thread serves ("" without one).
  static const std::string& PeerCertificateSubject();
  // Stops listening and ends every connection (after the response being written, if any).
  void Stop();
  // The request's framing as RFC 9112 wants it, checked before any route reads its body: header names are
  // tokens, every line of the head ends in CRLF, at most one Content-Length (digits only, within
  // max_body_bytes: else kResourceExhausted) and one Transfer-Encoding ("chunked"), never both. A request
  // that fails is answered 400 (413) and its connection closed, before its body is read.
  static Status CheckFraming(const httplib::Request& req, uint64_t max_body_bytes);
  // Called once for every answer with an HTTP status of 400 or more, as it leaves, with the gRPC status name
  // its body gives ("NOT_FOUND"): the routes' errors, cpp-httplib's own, the 408 and 503 written by hand (set
  // before Bind; the metrics count them).
  void OnErrorAnswered(std::function<void(const std::string& code)> counter) {
    on_error_ = std::move(counter);
  }
  // An event stream's last event was an error (a watch whose token was revoked, `event: error`): counted as
  // an error answer by the code its body gave, though the stream's status is 200.
  void CountErrorEvent() const;

 private:
  // Overrides cpp-httplib's own connection loop (a private virtual of httplib::Server).
  bool process_and_close_socket(socket_t sock) override;

  // One answer left with this HTTP status: counted when it is an error (on_error_).
  void CountAnswer(int status) const;

  const Limits limits_;
  std::function<void(const std::string& code)> on_error_;
  std::shared_ptr<SSL_CTX> tls_;
  std::atomic<int> active_{0};
  std::atomic<bool> stopping_{false};
};

}  // namespace astrocal::server
