#include "http_server.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <fmt/format.h>
#include <netinet/in.h>
#include <openssl/err.h>
#include <openssl/ssl.h>
#include <openssl/x509.h>
#include <poll.h>
#include <spdlog/spdlog.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <chrono>
#include <cstring>

#include "status_map.h"

namespace astrocal::server {

namespace {

using Clock = std::chrono::steady_clock;

constexpr auto kIdleKeepAlive = std::chrono::seconds(5);  // between two requests of one connection
constexpr auto kReadTimeout = std::chrono::seconds(5);    // without a byte while a request comes
constexpr auto kWriteTimeout = std::chrono::seconds(10);  // without a byte leaving
constexpr auto kStopPoll = std::chrono::milliseconds(100);
constexpr int kMaxRequestsPerConnection = 100;
constexpr auto kLinger = std::chrono::milliseconds(200);
constexpr int kListenBacklog = 1024;

int Millis(Clock::duration d) {
  return static_cast<int>(
      std::max<int64_t>(0, std::chrono::duration_cast<std::chrono::milliseconds>(d).count()));
}

// Set by the stream of the request being read on this thread when its deadline passed.
thread_local bool t_request_timed_out = false;
// Set by the stream when a line of the request's head ends in a bare LF (cpp-httplib skips such a line, which
// a proxy in front may have read as a header: a way to smuggle one request inside another).
thread_local bool t_bare_lf_in_head = false;

// Rounded up, so that a wait never ends just before the moment it waits for.
int CeilMillis(Clock::duration d) {
  const auto ms = std::chrono::ceil<std::chrono::milliseconds>(d).count();
  return static_cast<int>(std::clamp<int64_t>(ms, 0, 1 << 30));
}

void Address(const sockaddr_storage& a, std::string& ip, int& port) {
  char text[INET6_ADDRSTRLEN] = {};
  if (a.ss_family == AF_INET) {
    const auto* v4 = reinterpret_cast<const sockaddr_in*>(&a);
    inet_ntop(AF_INET, &v4->sin_addr, text, sizeof text);
    port = ntohs(v4->sin_port);
  } else if (a.ss_family == AF_INET6) {
    const auto* v6 = reinterpret_cast<const sockaddr_in6*>(&a);
    inet_ntop(AF_INET6, &v6->sin6_addr, text, sizeof text);
    port = ntohs(v6->sin6_port);
  }
  ip = text;
}

std::string OpenSslErrors() {
  std::string out;
  while (const unsigned long e = ERR_get_error()) {
    char text[256];
    ERR_error_string_n(e, text, sizeof text);
    if (!out.empty()) out += "; ";
    out += text;
  }
  return out.empty() ? "no detail from OpenSSL" : out;
}

// "CN=station-1,O=Line 3" (RFC 2253, as gRPC names it).
std::string SubjectOf(X509* cert) {
  if (cert == nullptr) return {};
  BIO* bio = BIO_new(BIO_s_mem());
  X509_NAME_print_ex(bio, X509_get_subject_name(cert), 0, XN_FLAG_RFC2253);
  char* data = nullptr;
  const long n = BIO_get_mem_data(bio, &data);
  std::string out(data, static_cast<size_t>(std::max(0L, n)));
  BIO_free(bio);
  return out;
}

thread_local std::string t_peer_subject;

// A connection as cpp-httplib reads and writes it, with a deadline for each request's head and body. Over
// TLS (ssl set) the socket is non-blocking and each SSL_read / SSL_write that wants the socket waits for it
// by poll, within the same deadlines.
class DeadlineStream final : public httplib::Stream {
 public:
  DeadlineStream(socket_t sock, const std::atomic<bool>& stopping, SSL* ssl = nullptr)
      : sock_(sock), stopping_(stopping), ssl_(ssl) {}

  // Waits for the next request's first byte: false when the connection is idle too long, closed, or the
  // server stops.
  bool WaitForRequest() {
    if (begin_ < end_ || Pending()) return true;  // pipelined
    const auto until = Clock::now() + kIdleKeepAlive;
    while (!stopping_) {
      const auto left = until - Clock::now();
      if (left <= Clock::duration::zero()) return false;
      pollfd p{sock_, POLLIN, 0};
      const int r = poll(&p, 1, std::min(Millis(left), Millis(kStopPoll)));
      if (r > 0) return (p.revents & POLLIN) != 0;
      if (r < 0 && errno != EINTR) return false;
    }
    return false;
  }
  void StartRequest(Clock::duration allowed) {
    deadline_ = Clock::now() + allowed;
    t_request_timed_out = false;
    t_bare_lf_in_head = false;
    in_head_ = true;
    head_tail_ = 0;
    expired_ = false;
    written_ = 0;
  }
  // Reads of the handler's response phase (none) and writes are not bound by the request's deadline.
  bool expired() const { return expired_; }
  size_t written() const { return written_; }

  bool is_readable() const override {
    if (begin_ < end_ || Pending()) return true;
    for (;;) {
      const auto now = Clock::now();
      if (now >= deadline_) {
        expired_ = true;
        t_request_timed_out = true;
        return false;
      }
      pollfd p{sock_, POLLIN, 0};
      const int r = poll(&p, 1, CeilMillis(std::min<Clock::duration>(deadline_ - now, kReadTimeout)));
      if (r > 0) return true;
      if (r < 0 && errno != EINTR) return false;
    }
  }
  bool is_writable() const override {
    pollfd p{sock_, POLLOUT, 0};
    int r;
    do {
      r = poll(&p, 1, Millis(kWriteTimeout));
    } while (r < 0 && errno == EINTR);
    return r > 0 && (p.revents & POLLOUT) != 0;
  }
  ssize_t read(char* ptr, size_t size) override {
    if (begin_ == end_) {
      if (!is_readable()) return -1;
      const ssize_t n = Receive();
      if (n <= 0) return n;
      begin_ = 0;
      end_ = static_cast<size_t>(n);
    }
    const size_t n = std::min(size, end_ - begin_);
    std::copy(buffer_ + begin_, buffer_ + begin_ + n, ptr);
    begin_ += n;
    if (in_head_) WatchHead(ptr, n);
    return static_cast<ssize_t>(n);
  }
  ssize_t write(const char* ptr, size_t size) override {
    if (!is_writable()) return -1;
    ssize_t n;
    if (ssl_ != nullptr) {
      for (;;) {
        ERR_clear_error();
        const int r = SSL_write(ssl_, ptr, static_cast<int>(std::min<size_t>(size, 1 << 30)));
        if (r > 0) {
          n = r;
          break;
        }
        const int e = SSL_get_error(ssl_, r);
        if ((e != SSL_ERROR_WANT_WRITE && e != SSL_ERROR_WANT_READ) ||
            !WaitSocket(e == SSL_ERROR_WANT_READ ? POLLIN : POLLOUT, Clock::now() + kWriteTimeout))
          return -1;
      }
    } else {
      do {
        n = send(sock_, ptr, size, MSG_NOSIGNAL);
      } while (n < 0 && errno == EINTR);
    }
    if (n > 0) written_ += static_cast<size_t>(n);
    return n;
  }
  // The TLS handshake, within `allowed`: false (logged at debug) when the client does not complete it.
  bool Handshake(Clock::duration allowed) {
    const auto until = Clock::now() + allowed;
    for (;;) {
      ERR_clear_error();
      const int r = SSL_accept(ssl_);
      if (r == 1) return true;
      const int e = SSL_get_error(ssl_, r);
      if ((e != SSL_ERROR_WANT_READ && e != SSL_ERROR_WANT_WRITE) || stopping_ ||
          !WaitSocket(e == SSL_ERROR_WANT_READ ? POLLIN : POLLOUT, until)) {
        std::string ip;
        int port = 0;
        get_remote_ip_and_port(ip, port);
        spdlog::debug("REST: TLS handshake with {}:{} failed: {}", ip, port, OpenSslErrors());
        return false;
      }
    }
  }
  void get_remote_ip_and_port(std::string& ip, int& port) const override {
    sockaddr_storage a{};
    socklen_t len = sizeof a;
    if (getpeername(sock_, reinterpret_cast<sockaddr*>(&a), &len) == 0) Address(a, ip, port);
  }
  void get_local_ip_and_port(std::string& ip, int& port) const override {
    sockaddr_storage a{};
    socklen_t len = sizeof a;
    if (getsockname(sock_, reinterpret_cast<sockaddr*>(&a), &len) == 0) Address(a, ip, port);
  }
  socket_t socket() const override { return sock_; }

 private:
  bool Pending() const { return ssl_ != nullptr && SSL_pending(ssl_) > 0; }
  // Waits until the socket has `events` or `until` passes.
  bool WaitSocket(short events, Clock::time_point until) const {
    for (;;) {
      const auto now = Clock::now();
      if (now >= until) return false;
      pollfd p{sock_, events, 0};
      const int r = poll(&p, 1, CeilMillis(until - now));
      if (r > 0) return true;
      if (r < 0 && errno != EINTR) return false;
    }
  }
  // Bytes into buffer_: recv, or SSL_read waiting (by poll) while it wants the socket, within the request's
  // deadline.
  ssize_t Receive() {
    if (ssl_ == nullptr) {
      ssize_t n;
      do {
        n = recv(sock_, buffer_, sizeof buffer_, 0);
      } while (n < 0 && errno == EINTR);
      return n;
    }
    for (;;) {
      ERR_clear_error();
      const int r = SSL_read(ssl_, buffer_, sizeof buffer_);
      if (r > 0) return r;
      const int e = SSL_get_error(ssl_, r);
      if (e == SSL_ERROR_ZERO_RETURN) return 0;
      const auto until = std::min(deadline_, Clock::now() + kReadTimeout);
      if ((e != SSL_ERROR_WANT_READ && e != SSL_ERROR_WANT_WRITE) ||
          !WaitSocket(e == SSL_ERROR_WANT_READ ? POLLIN : POLLOUT, until)) {
        if (Clock::now() >= deadline_) {
          expired_ = true;
          t_request_timed_out = true;
        }
        return -1;
      }
    }
  }

  // The head's bytes as cpp-httplib reads them: every LF must follow a CR, and the head ends at CRLF CRLF.
  void WatchHead(const char* p, size_t n) {
    for (size_t i = 0; i < n && in_head_; ++i) {
      const char c = p[i];
      if (c == '\n' && (head_tail_ & 0xff) != '\r') t_bare_lf_in_head = true;
      head_tail_ = (head_tail_ << 8) | static_cast<unsigned char>(c);
      if ((head_tail_ & 0xffffffffu) == 0x0d0a0d0au) in_head_ = false;
    }
  }

  socket_t sock_;
  const std::atomic<bool>& stopping_;
  SSL* ssl_;
  bool in_head_ = false;
  uint32_t head_tail_ = 0;  // the last four bytes of the head
  Clock::time_point deadline_ = Clock::time_point::max();
  mutable bool expired_ = false;
  size_t written_ = 0;
  char buffer_[4096];
  size_t begin_ = 0, end_ = 0;
};

// A whole response written by hand, for the answers given before cpp-httplib reads anything.
void WriteRaw(DeadlineStream& strm, int status, const char* reason, const std::string& code,
              const std::string& message) {
  const std::string body = ErrorBody(status, code, message);
  const std::string head = fmt::format(
      "HTTP/1.1 {} {}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n{}\r\n",
      status, reason, body.size(), status == 503 ? "Retry-After: 1\r\n" : "");
  (void)strm.write(head.data(), head.size());
  (void)strm.write(body.data(), body.size());
}

thread_local bool t_close_after_response = false;

}  // namespace

namespace {

bool IsTokenChar(unsigned char c) {  // RFC 9110 §5.6.2 tchar
  return std::isalnum(c) || std::strchr("!#$%&'*+-.^_`|~", c) != nullptr;
}

bool IsDecimal(const std::string& s) {
  return !s.empty() && s.size() <= 19 &&
         std::all_of(s.begin(), s.end(), [](unsigned char c) { return c >= '0' && c <= '9'; });
}

}  // namespace

Status HttpServer::CheckFraming(const httplib::Request& req, uint64_t max_body_bytes) {
  const auto bad = [](const std::string& why) {
    return InvalidArgument("the request's framing is not valid HTTP/1.1 (RFC 9112): " + why +
                           "; the connection is closed");
  };
  if (t_bare_lf_in_head) return bad("a line of its head ends in LF without CR");
  for (const auto& [name, value] : req.headers)
    if (name.empty() ||
        !std::all_of(name.begin(), name.end(), [](unsigned char c) { return IsTokenChar(c); }))
      return bad(
          fmt::format("the header name {} is not a token (no spaces before the colon)", Quoted(name, 64)));
  const size_t lengths = req.headers.count("Content-Length");
  const size_t encodings = req.headers.count("Transfer-Encoding");
  if (lengths > 1) return bad("Content-Length is given more than once");
  if (encodings > 1) return bad("Transfer-Encoding is given more than once");
  if (lengths == 1 && encodings == 1) return bad("it has both Content-Length and Transfer-Encoding");
  if (encodings == 1) {
    std::string te = req.get_header_value("Transfer-Encoding");
    std::transform(te.begin(), te.end(), te.begin(), [](unsigned char c) { return std::tolower(c); });
    if (te != "chunked")
      return bad(fmt::format("Transfer-Encoding {} is not \"chunked\" (the one coding this server takes)",
                             Quoted(req.get_header_value("Transfer-Encoding"), 64)));
  }
  if (lengths == 1) {
    const std::string cl = req.get_header_value("Content-Length");
    if (!IsDecimal(cl)) return bad(fmt::format("Content-Length {} is not a number of bytes", Quoted(cl, 64)));
    if (std::stoull(cl) > max_body_bytes)
      return Status(
          StatusCode::kResourceExhausted,
          fmt::format("the request body is over {} bytes (limits.max_message_bytes): Content-Length is {}",
                      max_body_bytes, cl));
  }
  return Status::Ok();
}

void HttpServer::CloseConnectionAfterResponse() {
  t_close_after_response = true;
}

bool HttpServer::RequestTimedOut() {
  return t_request_timed_out;
}

const std::string& HttpServer::PeerCertificateSubject() {
  return t_peer_subject;
}

Status HttpServer::EnableTls(const TlsSettings& tls) {
  std::shared_ptr<SSL_CTX> ctx(SSL_CTX_new(TLS_server_method()), SSL_CTX_free);
  const auto fail = [](const std::string& what) {
    return InvalidArgument("REST TLS: " + what + ": " + OpenSslErrors());
  };
  if (!ctx) return fail("no TLS context");
  SSL_CTX_set_min_proto_version(ctx.get(), TLS1_2_VERSION);
  SSL_CTX_set_mode(ctx.get(), SSL_MODE_ENABLE_PARTIAL_WRITE | SSL_MODE_ACCEPT_MOVING_WRITE_BUFFER);
  if (SSL_CTX_use_certificate_chain_file(ctx.get(), tls.cert.c_str()) != 1)
    return fail("cannot use the certificate " + Quoted(tls.cert, 256) + " (tls.cert)");
  if (SSL_CTX_use_PrivateKey_file(ctx.get(), tls.key.c_str(), SSL_FILETYPE_PEM) != 1)
    return fail("cannot use the key " + Quoted(tls.key, 256) + " (tls.key)");
  if (SSL_CTX_check_private_key(ctx.get()) != 1)
    return fail("the key " + Quoted(tls.key, 256) + " is not the certificate's");
  if (!tls.client_ca.empty()) {
    if (SSL_CTX_load_verify_locations(ctx.get(), tls.client_ca.c_str(), nullptr) != 1)
      return fail("cannot use the client CA " + Quoted(tls.client_ca, 256) + " (tls.client_ca)");
    SSL_CTX_set_verify(ctx.get(), SSL_VERIFY_PEER | SSL_VERIFY_FAIL_IF_NO_PEER_CERT, nullptr);
  }
  tls_ = std::move(ctx);
  return Status::Ok();
}

HttpServer::HttpServer(const Limits& limits) : limits_(limits) {
  // Workers for every connection allowed, and a few more to answer 503 to those over the limit at once.
  const size_t workers = static_cast<size_t>(limits_.max_http_connections) + 8;
  new_task_queue = [workers] { return new httplib::ThreadPool(workers); };
  set_payload_max_length(static_cast<size_t>(limits_.max_message_bytes));
  set_pre_routing_handler([this](const httplib::Request& req, httplib::Response& res) {
    const Status framing = CheckFraming(req, static_cast<uint64_t>(limits_.max_message_bytes));
    if (framing.ok()) return HandlerResponse::Unhandled;
    CloseConnectionAfterResponse();  // what follows a request of doubtful framing cannot be trusted
    res.set_header("Connection", "close");
    res.status = framing.code() == StatusCode::kResourceExhausted ? 413 : 400;
    res.set_content(ErrorBody(framing), "application/json");
    return HandlerResponse::Handled;
  });
  // cpp-httplib calls its logger after each response it wrote (a route's, an error handler's).
  set_logger([this](const httplib::Request&, const httplib::Response& res) { CountAnswer(res.status); });
}

void HttpServer::CountAnswer(int status) const {
  const std::string code = TakeErrorBodyCode();  // taken whatever the status: a watch's error event is 200
  if (status >= 400 && on_error_) on_error_(code.empty() ? "UNKNOWN" : code);
}

void HttpServer::CountErrorEvent() const {
  if (const std::string code = TakeErrorBodyCode(); !code.empty() && on_error_) on_error_(code);
}

HttpServer::~HttpServer() {
  Stop();
}

int HttpServer::Bind(const std::string& host, int port) {
  const int bound = port == 0 ? bind_to_any_port(host) : (bind_to_port(host, port) ? port : -1);
  if (bound > 0) ::listen(svr_sock_, kListenBacklog);  // Linux takes a new backlog for a listening socket
  return bound;
}

void HttpServer::Stop() {
  stopping_ = true;
  if (is_running()) stop();
}

bool HttpServer::process_and_close_socket(socket_t sock) {
  const auto allowed = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(limits_.http_request_timeout_s));
  std::unique_ptr<SSL, decltype(&SSL_free)> ssl(nullptr, SSL_free);
  t_peer_subject.clear();
  if (tls_) {
    fcntl(sock, F_SETFL, fcntl(sock, F_GETFL) | O_NONBLOCK);
    ssl.reset(SSL_new(tls_.get()));
    if (!ssl || SSL_set_fd(ssl.get(), sock) != 1) {
      close(sock);
      return true;
    }
  }
  DeadlineStream strm(sock, stopping_, ssl.get());
  const int active = ++active_;  // a handshake holds a worker too: it counts
  const bool over_limit = active > limits_.max_http_connections;
  if (ssl && !strm.Handshake(over_limit ? std::chrono::seconds(1) : allowed)) {
    // A plaintext client, a wrong CA, no client certificate, or too slow.
    --active_;
    shutdown(sock, SHUT_RDWR);
    close(sock);
    return true;
  }
  if (ssl) {
    X509* peer = SSL_get_peer_certificate(ssl.get());
    if (peer != nullptr && SSL_get_verify_result(ssl.get()) == X509_V_OK) t_peer_subject = SubjectOf(peer);
    X509_free(peer);
  }
  bool linger = false;  // the connection ends on an error: what the client still sends is drained first
  if (over_limit) {
    linger = true;
    strm.StartRequest(std::chrono::seconds(1));
    WriteRaw(strm, 503, "Service Unavailable", "RESOURCE_EXHAUSTED",
             fmt::format("{} connections are open, the limit (limits.max_http_connections): try again in a "
                         "moment",
                         limits_.max_http_connections));
    CountAnswer(503);
  } else {
    for (int count = kMaxRequestsPerConnection; count > 0 && !stopping_; --count) {
      if (!strm.WaitForRequest()) break;
      strm.StartRequest(allowed);
      t_close_after_response = false;
      bool connection_closed = false;
      const bool ok = process_request(strm, count == 1 || stopping_, connection_closed, {});
      if (!ok || t_close_after_response) linger = true;
      if (!ok && strm.expired() && strm.written() == 0) {
        WriteRaw(strm, 408, "Request Timeout", "DEADLINE_EXCEEDED",
                 fmt::format("the request did not arrive within {:g} s (limits.http_request_timeout_s): send "
                             "it at once, not byte by byte",
                             limits_.http_request_timeout_s));
        CountAnswer(408);
      }
      if (!ok || connection_closed || t_close_after_response) break;
    }
  }
  --active_;
  if (ssl) (void)SSL_shutdown(ssl.get());  // close_notify, without waiting for the client's
  if (linger) {
    // The client may still be sending what was not read (a body refused, a request cut off): closing now
    // would answer it with a reset, which can destroy the error response before the client reads it. So: the
    // response is ended (FIN), what comes meanwhile is read and dropped for a moment, then the socket closes.
    shutdown(sock, SHUT_WR);
    const auto until = Clock::now() + kLinger;
    char sink[4096];
    for (;;) {
      const auto left = until - Clock::now();
      if (left <= Clock::duration::zero()) break;
      pollfd p{sock, POLLIN, 0};
      if (poll(&p, 1, Millis(left)) <= 0) break;
      if (recv(sock, sink, sizeof sink, 0) <= 0) break;
    }
  }
  shutdown(sock, SHUT_RDWR);
  close(sock);
  return true;
}

}  // namespace astrocal::server
