// A model-based test of the service (issue 10): seeded random sequences of operations — open, open again,
// ingest (valid, repeated, a gap, invalid), finish (the condition holds or fails), finish again, every read
// over gRPC and REST, graceful restarts and SIGKILLs — against a real astrocal-server, each answer compared
// with an in-memory model of what must be stored and visible, and every stored β with the core's own solve
// of the same packets (bit for bit).
//
//   service_model_test [--seed N] [--operations N] [--verbose]   (gtest flags as usual)
//
// Since issue 11 the model also has the session lifecycle: cancel (OPEN → CANCELLED, again: the same answer,
// CALIBRATED: refused), the open-session limit (the server runs with limits.max_open_sessions = 8: a new key
// over it is RESOURCE_EXHAUSTED, a known key is always answered), a repeat of an acknowledged sequence with
// other content (ALREADY_EXISTS), and finish failures with the core's own status codes.
//
// CI runs the fixed default seed. A failure prints the seed, the operation that went wrong and the shortest
// failing sequence of operations the shrinker found (each trial on a fresh server and database).
#include <fmt/format.h>
#include <google/protobuf/util/json_util.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <signal.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <random>
#include <set>

#include "model_sessions.h"
#include "postgres_cluster.h"
#include "sanitizer.h"
#include "server_process.h"
#include "test_flags.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

constexpr int kMaxOpenSessions = 8;  // of 10 slots: the limit is met now and then

struct Flags {
  uint64_t seed = 20261215;
  int operations = FullOrUnderSanitizer(2000, 600);  // ROBUSTNESS.md: smaller under a sanitizer
  bool verbose = false;
} g_flags;

enum class Kind {
  kOpen,                 // the slot's current session: created the first time, the same session after
  kOpenNew,              // the slot's next session (a new key, same unit)
  kOpenOtherHeader,      // the current key with another serial: ALREADY_EXISTS
  kIngest,               // the next 1–3 packets
  kIngestRepeat,         // an acknowledged packet again, same content
  kIngestRepeatChanged,  // an acknowledged sequence again with other content: ALREADY_EXISTS
  kIngestGap,            // one packet ahead of the next
  kIngestInvalid,        // the next packet with a NaN in it
  kIngestSequenceZero,
  kFinish,
  kCancel,
  kGetLatest,
  kGetVersion,  // 0 … n + 1, and −1 over gRPC
  kListVersions,
  kListSessions,
  kGetSession,
  kWatch,  // gRPC: the first event
  kRestart,
  kKill,
};

const char* KindName(Kind k) {
  switch (k) {
    case Kind::kOpen:
      return "open";
    case Kind::kOpenNew:
      return "open-new";
    case Kind::kOpenOtherHeader:
      return "open-other-header";
    case Kind::kIngest:
      return "ingest";
    case Kind::kIngestRepeat:
      return "ingest-repeat";
    case Kind::kIngestRepeatChanged:
      return "ingest-repeat-changed";
    case Kind::kIngestGap:
      return "ingest-gap";
    case Kind::kIngestInvalid:
      return "ingest-invalid";
    case Kind::kIngestSequenceZero:
      return "ingest-sequence-0";
    case Kind::kFinish:
      return "finish";
    case Kind::kCancel:
      return "cancel";
    case Kind::kGetLatest:
      return "get-latest";
    case Kind::kGetVersion:
      return "get-version";
    case Kind::kListVersions:
      return "list-versions";
    case Kind::kListSessions:
      return "list-sessions";
    case Kind::kGetSession:
      return "get-session";
    case Kind::kWatch:
      return "watch";
    case Kind::kRestart:
      return "restart";
    case Kind::kKill:
      return "kill-and-restart";
  }
  return "?";
}

struct Op {
  Kind kind;
  int slot;       // which of the scripted sessions
  bool rest;      // REST instead of gRPC
  int count;      // packets for kIngest
  uint32_t pick;  // a free choice (which version, which packet)
};

std::string Describe(const Op& op) {
  return fmt::format("{} slot={} via={} count={} pick={}", KindName(op.kind), op.slot,
                     op.rest ? "rest" : "grpc", op.count, op.pick);
}

std::vector<Op> Generate(uint64_t seed, int n, int slots) {
  const std::vector<std::pair<Kind, double>> weights = {{Kind::kOpen, 8},
                                                        {Kind::kOpenNew, 5},
                                                        {Kind::kOpenOtherHeader, 1},
                                                        {Kind::kIngest, 30},
                                                        {Kind::kIngestRepeat, 4},
                                                        {Kind::kIngestRepeatChanged, 2},
                                                        {Kind::kCancel, 1},
                                                        {Kind::kIngestGap, 2},
                                                        {Kind::kIngestInvalid, 3},
                                                        {Kind::kIngestSequenceZero, 1},
                                                        {Kind::kFinish, 9},
                                                        {Kind::kGetLatest, 6},
                                                        {Kind::kGetVersion, 6},
                                                        {Kind::kListVersions, 5},
                                                        {Kind::kListSessions, 3},
                                                        {Kind::kGetSession, 6},
                                                        {Kind::kWatch, 2},
                                                        {Kind::kRestart, 0.6},
                                                        {Kind::kKill, 0.6}};
  std::vector<double> w;
  for (const auto& [k, x] : weights) w.push_back(x);
  std::mt19937_64 rng(seed);
  std::discrete_distribution<int> kind(w.begin(), w.end());
  std::uniform_int_distribution<int> slot(0, slots - 1), count(1, 3), coin(0, 1);
  std::vector<Op> ops;
  for (int i = 0; i < n; ++i) {
    Op op{weights[static_cast<size_t>(kind(rng))].first, slot(rng), coin(rng) == 1, count(rng),
          static_cast<uint32_t>(rng())};
    if (op.kind == Kind::kWatch) op.rest = false;
    ops.push_back(op);
  }
  return ops;
}

// gRPC status codes by number; REST answers are mapped to them.
int CodeOfHttp(int status) {
  switch (status) {
    case 200:
      return 0;
    case 400:
      return grpc::StatusCode::INVALID_ARGUMENT;
    case 404:
      return grpc::StatusCode::NOT_FOUND;
    case 409:
      return grpc::StatusCode::ALREADY_EXISTS;
    case 412:
      return grpc::StatusCode::FAILED_PRECONDITION;
    case 413:
      return grpc::StatusCode::RESOURCE_EXHAUSTED;
    case 422:
      return grpc::StatusCode::ABORTED;
    case 503:
      return grpc::StatusCode::UNAVAILABLE;
    default:
      return grpc::StatusCode::INTERNAL;
  }
}

const char* CodeText(int code) {
  switch (code) {
    case 0:
      return "OK";
    case grpc::StatusCode::INVALID_ARGUMENT:
      return "INVALID_ARGUMENT";
    case grpc::StatusCode::NOT_FOUND:
      return "NOT_FOUND";
    case grpc::StatusCode::ALREADY_EXISTS:
      return "ALREADY_EXISTS";
    case grpc::StatusCode::FAILED_PRECONDITION:
      return "FAILED_PRECONDITION";
    case grpc::StatusCode::RESOURCE_EXHAUSTED:
      return "RESOURCE_EXHAUSTED";
    case grpc::StatusCode::UNAVAILABLE:
      return "UNAVAILABLE";
    case grpc::StatusCode::ABORTED:
      return "ABORTED";
    default:
      return "INTERNAL";
  }
}

struct Reply {
  int code = 0;
  std::string message;
};

// The model: what must be stored and visible.
struct Instance {  // one session (a slot's generation)
  int slot = 0;
  std::string key;
  std::string id;              // once opened
  std::string state = "OPEN";  // once opened: OPEN, CALIBRATED or CANCELLED
  int version = 0;             // of its calibration
  int64_t last_sequence = 0;
};
struct StoredVersion {
  std::string session_id;
  int slot = 0;
  int64_t prefix = 0;
};

class Runner {
 public:
  // fresh_database: the --db of a new, empty database for each run (a SQLite file, or a PostgreSQL URL).
  Runner(const std::vector<ScriptedSession>& scripts, Oracle& oracle, fs::path dir,
         std::function<std::string(const fs::path&)> fresh_database)
      : scripts_(scripts),
        oracle_(oracle),
        dir_(std::move(dir)),
        fresh_database_(std::move(fresh_database)) {}

  // Runs the operations; the first that answers otherwise than the model, and why.
  std::optional<std::pair<size_t, std::string>> Run(const std::vector<Op>& ops) {
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    db_ = fresh_database_(dir_);
    if (db_.empty()) return std::make_pair(size_t{0}, std::string("no database for the server"));
    instances_.clear();
    stored_.clear();
    restarts_ = stores_ = 0;
    current_.assign(scripts_.size(), -1);
    if (!Start()) return std::make_pair(size_t{0}, std::string("the server did not start: ") + last_log_);
    for (size_t i = 0; i < ops.size(); ++i) {
      failure_.clear();
      Step(ops[i]);
      if (g_flags.verbose)
        fmt::print(stderr, "{:5d} {} {}\n", i, Describe(ops[i]), failure_.empty() ? "ok" : "FAIL");
      if (!failure_.empty()) {
        StopServer(SIGTERM);
        return std::make_pair(i, failure_);
      }
    }
    StopServer(SIGTERM);
    return std::nullopt;
  }
  int restarts() const { return restarts_; }
  int stores() const { return stores_; }
  size_t sessions() const { return instances_.size(); }

 private:
  // The clients first, so that no keep-alive connection holds the server's shutdown.
  int StopServer(int signal) {
    http_.reset();
    stub_.reset();
    const int code = server_ ? server_->Stop(signal) : -1;
    server_.reset();
    return code;
  }
  bool Start() {
    ServerOptions o;
    o.db = db_;
    o.config = (dir_ / "model.json").string();
    if (!fs::exists(o.config))
      std::ofstream(o.config) << fmt::format(R"({{"limits": {{"max_open_sessions": {}}}}})",
                                             kMaxOpenSessions);
    server_ = std::make_unique<ServerProcess>(o);
    if (!server_->ok()) {
      last_log_ = server_->Log();
      return false;
    }
    stub_ = server_->Stub();
    http_ = std::make_unique<httplib::Client>("127.0.0.1", server_->http_port());
    http_->set_read_timeout(30, 0);
    return true;
  }
  void Check(bool ok, const std::string& what) {
    if (!ok && failure_.empty()) failure_ = what;
  }
  void CheckCode(const Reply& r, int expected, const std::string& what) {
    Check(r.code == expected, fmt::format("{}: answered {} \"{}\", the model expects {}", what,
                                          CodeText(r.code), r.message, CodeText(expected)));
  }

  // --- calls, over gRPC or REST ---------------------------------------------------------------------------
  static std::string ToJson(const google::protobuf::Message& m) {
    google::protobuf::util::JsonPrintOptions o;
    o.preserve_proto_field_names = true;
    std::string out;
    (void)google::protobuf::util::MessageToJsonString(m, &out, o);
    return out;
  }
  Reply FromHttp(const httplib::Result& res, json* body) {
    if (!res) return {grpc::StatusCode::UNAVAILABLE, "no HTTP answer"};
    Reply r{CodeOfHttp(res->status), ""};
    *body = json::parse(res->body, nullptr, false);
    if (r.code != 0) {
      if (body->is_object() && body->contains("error")) {
        r.message = (*body)["error"].value("message", "");
        Check((*body)["error"].value("status", "") == CodeText(r.code) &&
                  (*body)["error"].value("code", 0) == res->status,
              fmt::format("HTTP {} with the error status {} and code {}", res->status,
                          (*body)["error"].value("status", ""), (*body)["error"].dump()));
      } else {
        Check(false,
              fmt::format("HTTP {} without an error body: \"{}\"", res->status, res->body.substr(0, 200)));
      }
    }
    return r;
  }
  static Reply FromGrpc(const grpc::Status& st) { return {st.error_code(), st.error_message()}; }

  Reply Open(const v1::OpenSessionRequest& req, bool rest, v1::OpenSessionResponse* out) {
    if (rest) {
      json body;
      Reply r = FromHttp(http_->Post("/v1/sessions", ToJson(req), "application/json"), &body);
      if (r.code == 0) (void)google::protobuf::util::JsonStringToMessage(body.dump(), out);
      return r;
    }
    grpc::ClientContext ctx;
    return FromGrpc(stub_->OpenSession(&ctx, req, out));
  }
  // Sends packets in order until one is refused; the acknowledgements received.
  Reply Ingest(const std::string& id, const std::vector<v1::IngestRequest>& packets, bool rest,
               std::vector<int64_t>* acks) {
    if (rest) {
      for (v1::IngestRequest p : packets) {
        p.set_session_id(id);
        json body;
        Reply r =
            FromHttp(http_->Post("/v1/sessions/" + id + ":ingest", ToJson(p), "application/json"), &body);
        if (r.code != 0) return r;
        acks->push_back(std::stoll(body.value("acknowledged_sequence", std::string("-1"))));
      }
      return {};
    }
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
    auto stream = stub_->Ingest(&ctx);
    v1::IngestResponse ack;
    for (v1::IngestRequest p : packets) {
      p.set_session_id(id);
      if (!stream->Write(p) || !stream->Read(&ack)) break;
      acks->push_back(ack.acknowledged_sequence());
    }
    stream->WritesDone();
    return FromGrpc(stream->Finish());
  }
  Reply Finish(const std::string& id, bool rest, json* doc) {
    if (rest) return FromHttp(http_->Post("/v1/sessions/" + id + ":finish", "{}", "application/json"), doc);
    grpc::ClientContext ctx;
    v1::FinishSessionRequest req;
    req.set_session_id(id);
    v1::Calibration cal;
    Reply r = FromGrpc(stub_->FinishSession(&ctx, req, &cal));
    if (r.code == 0) *doc = json::parse(cal.calibration_json(), nullptr, false);
    return r;
  }
  Reply Cancel(const std::string& id, const std::string& reason, bool rest, v1::Progress* out) {
    v1::CancelSessionRequest req;
    req.set_session_id(id);
    req.set_reason(reason);
    if (rest) {
      json body;
      Reply r =
          FromHttp(http_->Post("/v1/sessions/" + id + ":cancel", ToJson(req), "application/json"), &body);
      if (r.code == 0) (void)google::protobuf::util::JsonStringToMessage(body.dump(), out);
      return r;
    }
    grpc::ClientContext ctx;
    return FromGrpc(stub_->CancelSession(&ctx, req, out));
  }
  int OpenCount() const {
    int n = 0;
    for (const Instance& i : instances_) n += !i.id.empty() && i.state == "OPEN" ? 1 : 0;
    return n;
  }
  Reply GetCalibration(const std::string& serial, int version, bool rest, json* doc) {
    if (rest)
      return FromHttp(
          http_->Get(version == 0 ? "/v1/calibrations/" + serial
                                  : fmt::format("/v1/calibrations/{}/versions/{}", serial, version)),
          doc);
    grpc::ClientContext ctx;
    v1::GetCalibrationRequest req;
    req.set_serial(serial);
    req.set_version(version);
    v1::Calibration cal;
    Reply r = FromGrpc(stub_->GetCalibration(&ctx, req, &cal));
    if (r.code == 0) *doc = json::parse(cal.calibration_json(), nullptr, false);
    return r;
  }
  Reply ListCalibrations(const std::string& serial, bool rest, v1::ListCalibrationsResponse* out) {
    if (rest) {
      json body;
      Reply r = FromHttp(http_->Get("/v1/calibrations/" + serial + "/versions"), &body);
      if (r.code == 0) (void)google::protobuf::util::JsonStringToMessage(body.dump(), out);
      return r;
    }
    grpc::ClientContext ctx;
    v1::ListCalibrationsRequest req;
    req.set_serial(serial);
    return FromGrpc(stub_->ListCalibrations(&ctx, req, out));
  }
  Reply ListSessions(bool rest, v1::ListSessionsResponse* out) {
    if (rest) {
      json body;
      Reply r = FromHttp(http_->Get("/v1/sessions"), &body);
      if (r.code == 0) (void)google::protobuf::util::JsonStringToMessage(body.dump(), out);
      return r;
    }
    grpc::ClientContext ctx;
    return FromGrpc(stub_->ListSessions(&ctx, v1::ListSessionsRequest(), out));
  }
  Reply GetSession(const std::string& id, bool rest, v1::Progress* out) {
    if (rest) {
      json body;
      Reply r = FromHttp(http_->Get("/v1/sessions/" + id), &body);
      if (r.code == 0) (void)google::protobuf::util::JsonStringToMessage(body.dump(), out);
      return r;
    }
    grpc::ClientContext ctx;
    v1::GetSessionRequest req;
    req.set_session_id(id);
    return FromGrpc(stub_->GetSession(&ctx, req, out));
  }
  Reply WatchFirst(const std::string& id, v1::Progress* out) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    v1::WatchSessionRequest req;
    req.set_session_id(id);
    auto reader = stub_->WatchSession(&ctx, req);
    const bool got = reader->Read(out);
    if (got) ctx.TryCancel();  // one event is enough
    const grpc::Status st = reader->Finish();
    if (got) return {};
    return FromGrpc(st.ok() ? grpc::Status(grpc::StatusCode::INTERNAL, "the watch ended without an event")
                            : st);
  }

  // --- the model ------------------------------------------------------------------------------------------
  Instance* Current(int slot) {
    const int i = current_[static_cast<size_t>(slot)];
    return i < 0 ? nullptr : &instances_[static_cast<size_t>(i)];
  }
  Instance& NewInstance(int slot) {
    Instance in;
    in.slot = slot;
    in.key = fmt::format("{}-g{}", scripts_[static_cast<size_t>(slot)].key, instances_.size());
    instances_.push_back(in);
    current_[static_cast<size_t>(slot)] = static_cast<int>(instances_.size()) - 1;
    return instances_.back();
  }
  const ScriptedSession& Script(int slot) const { return scripts_[static_cast<size_t>(slot)]; }
  // The id to use for a slot's current session: its id, or an id the server cannot know.
  std::string IdOf(const Instance* in) const { return in && !in->id.empty() ? in->id : "s-00000000deadbeef"; }

  // A stored document against the model and the core's own solve.
  void CheckDocument(const json& doc, const std::string& serial, int version, const std::string& what) {
    if (!doc.is_object()) return Check(false, what + ": the document is not JSON");
    const auto& versions = stored_[serial];
    if (version < 1 || version > static_cast<int>(versions.size()))
      return Check(false, fmt::format("{}: version {} of {} is not in the model", what, version, serial));
    const StoredVersion& v = versions[static_cast<size_t>(version - 1)];
    Check(doc.value("serial", "") == serial, what + ": serial " + doc.value("serial", ""));
    Check(doc.value("version", -1) == version,
          fmt::format("{}: version {} instead of {}", what, doc.value("version", -1), version));
    Check(doc.value("session_id", "") == v.session_id,
          fmt::format("{}: session {} instead of {}", what, doc.value("session_id", ""), v.session_id));
    const PrefixResult& r = oracle_.At(scripts_, static_cast<size_t>(v.slot), v.prefix);
    if (!r.calibration) return Check(false, what + ": the model has no calibration for this prefix");
    if (!doc.contains("beta_rad") || doc["beta_rad"].size() != 3) return Check(false, what + ": no beta_rad");
    for (int i = 0; i < 3; ++i)
      Check(doc["beta_rad"][static_cast<size_t>(i)].get<double>() == r.calibration->estimate.beta_rad[i],
            fmt::format("{}: beta_rad[{}] = {:.17g}, the core's solve of the same packets gives {:.17g}",
                        what, i, doc["beta_rad"][static_cast<size_t>(i)].get<double>(),
                        r.calibration->estimate.beta_rad[i]));
  }
  void CheckProgress(const v1::Progress& p, const Instance& in, const std::string& what) {
    Check(p.session_id() == in.id, what + ": session id " + p.session_id());
    Check(v1::SessionState_Name(p.state()) == in.state,
          fmt::format("{}: state {} instead of {}", what, v1::SessionState_Name(p.state()), in.state));
    Check(p.last_acknowledged_sequence() == in.last_sequence,
          fmt::format("{}: last acknowledged {} instead of {}", what, p.last_acknowledged_sequence(),
                      in.last_sequence));
    if (in.state == "CALIBRATED") return;  // a finished session's counts are those of its calibration
    const PrefixResult& r = oracle_.At(scripts_, static_cast<size_t>(in.slot), in.last_sequence);
    Check(p.epochs() == r.epochs, fmt::format("{}: {} epochs instead of {}", what, p.epochs(), r.epochs));
    Check(p.samples() == r.samples,
          fmt::format("{}: {} samples instead of {}", what, p.samples(), r.samples));
    Check(p.increments_used() == r.increments_used,
          fmt::format("{}: {} increments instead of {}", what, p.increments_used(), r.increments_used));
  }

  void Step(const Op& op) {
    const std::string what = Describe(op);
    const ScriptedSession& script = Script(op.slot);
    Instance* in = Current(op.slot);
    switch (op.kind) {
      case Kind::kOpen:
      case Kind::kOpenNew: {
        // A slot's next session once its current one has ended (an OPEN one is opened again instead).
        if (!in || (op.kind == Kind::kOpenNew && !in->id.empty() && in->state != "OPEN"))
          in = &NewInstance(op.slot);
        v1::OpenSessionRequest req;
        *req.mutable_header() = script.header;
        req.set_session_key(in->key);
        v1::OpenSessionResponse r;
        const Reply reply = Open(req, op.rest, &r);
        // A new key over the limit of open sessions is refused (nothing stored); a known key is answered.
        if (in->id.empty() && OpenCount() >= kMaxOpenSessions) {
          CheckCode(reply, grpc::StatusCode::RESOURCE_EXHAUSTED, what);
          return;
        }
        CheckCode(reply, 0, what);
        if (reply.code != 0) return;
        Check(r.created() == in->id.empty(), fmt::format("{}: created = {}", what, r.created()));
        if (!in->id.empty()) Check(r.session_id() == in->id, what + ": another session id " + r.session_id());
        in->id = r.session_id();
        Check(r.last_acknowledged_sequence() == in->last_sequence,
              fmt::format("{}: last acknowledged {} instead of {}", what, r.last_acknowledged_sequence(),
                          in->last_sequence));
        Check(v1::SessionState_Name(r.state()) == in->state,
              what + ": state " + v1::SessionState_Name(r.state()));
        return;
      }
      case Kind::kOpenOtherHeader: {
        if (!in || in->id.empty()) return Step({Kind::kOpen, op.slot, op.rest, op.count, op.pick});
        v1::OpenSessionRequest req;
        *req.mutable_header() = script.header;
        req.mutable_header()->set_serial(script.serial + "-OTHER");
        req.set_session_key(in->key);
        v1::OpenSessionResponse r;
        return CheckCode(Open(req, op.rest, &r), grpc::StatusCode::ALREADY_EXISTS, what);
      }
      case Kind::kIngest:
      case Kind::kIngestRepeat:
      case Kind::kIngestRepeatChanged:
      case Kind::kIngestGap:
      case Kind::kIngestInvalid:
      case Kind::kIngestSequenceZero: {
        const int64_t n = static_cast<int64_t>(script.packets.size());
        std::vector<v1::IngestRequest> send;
        Kind kind = op.kind;
        const int64_t last = in ? in->last_sequence : 0;
        if ((kind == Kind::kIngestRepeat || kind == Kind::kIngestRepeatChanged) && last == 0)
          kind = Kind::kIngest;
        if (kind == Kind::kIngest && last >= n) kind = Kind::kIngestRepeat;
        if (kind == Kind::kIngestGap && last + 2 > n) kind = Kind::kIngestSequenceZero;
        int expected = 0;
        int64_t advance = 0;
        switch (kind) {
          case Kind::kIngest:
            for (int64_t s = last + 1; s <= std::min(n, last + op.count); ++s, ++advance)
              send.push_back(script.packets[static_cast<size_t>(s - 1)]);
            break;
          case Kind::kIngestRepeat:
            send.push_back(script.packets[static_cast<size_t>(op.pick % static_cast<uint32_t>(last))]);
            break;
          case Kind::kIngestRepeatChanged: {
            v1::IngestRequest p = script.packets[static_cast<size_t>(op.pick % static_cast<uint32_t>(last))];
            if (p.imu().rho_rad_size() > 0)
              p.mutable_imu()->set_rho_rad(0, p.imu().rho_rad(0) + 1e-9);
            else
              p.mutable_epochs(0)->set_t_s(p.epochs(0).t_s() + 1e-6);
            send.push_back(p);
            expected = grpc::StatusCode::ALREADY_EXISTS;
            break;
          }
          case Kind::kIngestGap:
            send.push_back(script.packets[static_cast<size_t>(last + 1)]);  // sequence last + 2
            expected = grpc::StatusCode::FAILED_PRECONDITION;
            break;
          case Kind::kIngestInvalid: {
            v1::IngestRequest p = script.packets[static_cast<size_t>(std::min(last, n - 1))];
            p.set_sequence(last + 1);
            if (p.imu().rho_rad_size() > 0)
              p.mutable_imu()->set_rho_rad(
                  static_cast<int>(op.pick % static_cast<uint32_t>(p.imu().rho_rad_size())), std::nan(""));
            else
              p.mutable_epochs(0)->mutable_stars(0)->set_b(1, std::nan(""));
            send.push_back(p);
            expected = grpc::StatusCode::INVALID_ARGUMENT;
            break;
          }
          default: {  // sequence 0
            v1::IngestRequest p = script.packets[0];
            p.set_sequence(0);
            send.push_back(p);
            expected = grpc::StatusCode::INVALID_ARGUMENT;
            break;
          }
        }
        if (!in || in->id.empty()) {
          expected = kind == Kind::kIngestSequenceZero ? grpc::StatusCode::INVALID_ARGUMENT
                                                       : grpc::StatusCode::NOT_FOUND;
          advance = 0;
        } else if (in->state != "OPEN" && kind != Kind::kIngestSequenceZero) {
          expected = grpc::StatusCode::FAILED_PRECONDITION;
          advance = 0;
        }
        std::vector<int64_t> acks;
        const Reply reply = Ingest(IdOf(in), send, op.rest, &acks);
        CheckCode(reply, expected, what);
        if (expected == 0) {
          Check(acks.size() == send.size(),
                fmt::format("{}: {} acknowledgements for {} packets", what, acks.size(), send.size()));
          for (size_t i = 0; i < acks.size(); ++i) {
            const int64_t want = kind == Kind::kIngestRepeat ? last : last + static_cast<int64_t>(i) + 1;
            Check(acks[i] == want, fmt::format("{}: acknowledged {} instead of {}", what, acks[i], want));
          }
          in->last_sequence += advance;
        } else {
          Check(acks.empty(), what + ": a refused packet was acknowledged");
          if (kind == Kind::kIngestGap && in && !in->id.empty() && in->state == "OPEN")
            Check(reply.message.find(fmt::format("send {} next", last + 1)) != std::string::npos,
                  what + ": the gap message does not name the sequence expected: " + reply.message);
        }
        return;
      }
      case Kind::kFinish: {
        json doc;
        const Reply reply = Finish(IdOf(in), op.rest, &doc);
        if (!in || in->id.empty()) return CheckCode(reply, grpc::StatusCode::NOT_FOUND, what);
        if (in->state == "CANCELLED") return CheckCode(reply, grpc::StatusCode::FAILED_PRECONDITION, what);
        if (in->state == "CALIBRATED") {
          CheckCode(reply, 0, what + " (again)");
          if (reply.code == 0) CheckDocument(doc, script.serial, in->version, what + " (again)");
          return;
        }
        const PrefixResult& r = oracle_.At(scripts_, static_cast<size_t>(op.slot), in->last_sequence);
        if (!r.calibration) {  // the core's own status, faithfully
          const int code =
              r.solve_status.code() == StatusCode::kInvalidArgument ? grpc::StatusCode::INVALID_ARGUMENT
              : r.solve_status.code() == StatusCode::kNotConverged  ? grpc::StatusCode::ABORTED
                                                                    : grpc::StatusCode::FAILED_PRECONDITION;
          CheckCode(reply, code, what + " (" + r.solve_status.message() + ")");
          return;
        }
        CheckCode(reply, 0, what);
        if (reply.code != 0) return;
        auto& versions = stored_[script.serial];
        versions.push_back({in->id, op.slot, in->last_sequence});
        in->state = "CALIBRATED";
        in->version = static_cast<int>(versions.size());
        ++stores_;
        CheckDocument(doc, script.serial, in->version, what);
        return;
      }
      case Kind::kCancel: {
        v1::Progress p;
        const Reply reply = Cancel(IdOf(in), "model test", op.rest, &p);
        if (!in || in->id.empty()) return CheckCode(reply, grpc::StatusCode::NOT_FOUND, what);
        if (in->state == "CALIBRATED") return CheckCode(reply, grpc::StatusCode::FAILED_PRECONDITION, what);
        CheckCode(reply, 0, what);
        in->state = "CANCELLED";
        if (reply.code == 0) CheckProgress(p, *in, what);
        return;
      }
      case Kind::kGetLatest:
      case Kind::kGetVersion: {
        const auto& versions = stored_[script.serial];
        const int n = static_cast<int>(versions.size());
        int version = 0;
        if (op.kind == Kind::kGetVersion)
          version = static_cast<int>(op.pick % static_cast<uint32_t>(n + 3)) - 1;
        if (op.rest && version < 1 && op.kind == Kind::kGetVersion) version = std::max(version, 0) + 1;
        json doc;
        const Reply reply = GetCalibration(script.serial, version, op.rest, &doc);
        if (version < 0) return CheckCode(reply, grpc::StatusCode::INVALID_ARGUMENT, what);
        const int want = version == 0 ? n : version;
        if (want == 0 || want > n) return CheckCode(reply, grpc::StatusCode::NOT_FOUND, what);
        CheckCode(reply, 0, fmt::format("{} (version {} of {})", what, want, n));
        if (reply.code == 0) CheckDocument(doc, script.serial, want, what);
        return;
      }
      case Kind::kListVersions: {
        v1::ListCalibrationsResponse list;
        const Reply reply = ListCalibrations(script.serial, op.rest, &list);
        CheckCode(reply, 0, what);
        const auto& versions = stored_[script.serial];
        Check(list.calibrations_size() == static_cast<int>(versions.size()),
              fmt::format("{}: {} versions listed, the model has {}", what, list.calibrations_size(),
                          versions.size()));
        for (int i = 0; i < list.calibrations_size() && i < static_cast<int>(versions.size()); ++i) {
          Check(list.calibrations(i).version() == i + 1,
                fmt::format("{}: entry {} is version {}", what, i, list.calibrations(i).version()));
          Check(
              list.calibrations(i).session_id() == versions[static_cast<size_t>(i)].session_id,
              fmt::format("{}: version {} from session {}", what, i + 1, list.calibrations(i).session_id()));
        }
        return;
      }
      case Kind::kListSessions: {
        v1::ListSessionsResponse list;
        CheckCode(ListSessions(op.rest, &list), 0, what);
        std::map<std::string, const Instance*> want;
        for (const Instance& i : instances_)
          if (!i.id.empty()) want[i.id] = &i;
        Check(
            list.sessions_size() == static_cast<int>(want.size()),
            fmt::format("{}: {} sessions listed, the model has {}", what, list.sessions_size(), want.size()));
        for (const v1::Progress& p : list.sessions()) {
          auto it = want.find(p.session_id());
          Check(it != want.end(), what + ": an unknown session " + p.session_id());
          if (it != want.end()) CheckProgress(p, *it->second, what);
        }
        // The places among the open sessions (issue 24, item 7): the server's count is the model's, whatever
        // sequence of opens, finishes, cancels, refusals and restarts came before.
        auto metrics = http_->Get("/metrics");
        Check(metrics && metrics->status == 200, what + ": /metrics");
        if (metrics) {
          const std::string key = "\nastrocal_open_sessions ";
          const size_t at = metrics->body.find(key);
          Check(at != std::string::npos, what + ": no astrocal_open_sessions in /metrics");
          if (at != std::string::npos) {
            const long long counted = std::stoll(metrics->body.substr(at + key.size()));
            Check(counted == OpenCount(),
                  fmt::format("{}: astrocal_open_sessions is {}, the model has {} OPEN", what, counted,
                              OpenCount()));
          }
        }
        return;
      }
      case Kind::kGetSession:
      case Kind::kWatch: {
        v1::Progress p;
        const Reply reply =
            op.kind == Kind::kWatch ? WatchFirst(IdOf(in), &p) : GetSession(IdOf(in), op.rest, &p);
        if (!in || in->id.empty()) return CheckCode(reply, grpc::StatusCode::NOT_FOUND, what);
        CheckCode(reply, 0, what);
        if (reply.code == 0) CheckProgress(p, *in, what);
        return;
      }
      case Kind::kRestart:
      case Kind::kKill: {
        const int code = StopServer(op.kind == Kind::kKill ? SIGKILL : SIGTERM);
        if (op.kind == Kind::kRestart)
          Check(code == 0, fmt::format("{}: the server exited with {}", what, code));
        ++restarts_;
        if (!Start()) Check(false, what + ": the server did not start again: " + last_log_);
        return;
      }
    }
  }

  const std::vector<ScriptedSession>& scripts_;
  Oracle& oracle_;
  fs::path dir_;
  std::function<std::string(const fs::path&)> fresh_database_;
  std::string db_;
  std::unique_ptr<ServerProcess> server_;
  std::unique_ptr<v1::CalibrationService::Stub> stub_;
  std::unique_ptr<httplib::Client> http_;
  std::string last_log_;
  std::string failure_;
  std::vector<Instance> instances_;
  std::vector<int> current_;
  std::map<std::string, std::vector<StoredVersion>> stored_;
  int restarts_ = 0;
  int stores_ = 0;
};

std::vector<ScriptedSession> Scripts() {
  const char* serials[] = {"MODEL-A", "MODEL-B", "MODEL-C", "MODEL-D"};
  std::vector<ScriptedSession> out;
  for (int i = 0; i < 10; ++i)
    out.push_back(MakeScriptedSession(serials[i % 4], fmt::format("model-{}", i), /*two_axis=*/i < 8,
                                      static_cast<unsigned>(i + 1)));
  return out;
}

// The model's run against one backend (the server's --db); `operations` of the seed's sequence.
void CheckTheModel(const std::string& backend, int operations,
                   std::function<std::string(const fs::path&)> fresh_database) {
  const std::vector<ScriptedSession> scripts = Scripts();
  Oracle oracle;
  const std::vector<Op> ops = Generate(g_flags.seed, operations, static_cast<int>(scripts.size()));
  Runner runner(scripts, oracle, TestTempDir() / ("model-" + backend), std::move(fresh_database));
  const auto t0 = std::chrono::steady_clock::now();
  const auto failed = runner.Run(ops);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (!failed) {
    fmt::print(
        "service model on {}: seed {}, {} operations, {} sessions, {} calibrations stored, {} restarts: "
        "every "
        "answer as the model says ({:.1f} s)\n",
        backend, g_flags.seed, ops.size(), runner.sessions(), runner.stores(), runner.restarts(), seconds);
    // The sequence did exercise the service (2000 operations store ≈ 40 calibrations, restart ≈ 25 times).
    EXPECT_GE(runner.stores(), static_cast<int>(ops.size()) / 200 + 1);
    EXPECT_GE(runner.restarts(), static_cast<int>(ops.size()) / 400);
    return;
  }
  // Shrink: the prefix up to the failure, then drop chunks while it still fails (each trial from scratch).
  std::vector<Op> shortest(ops.begin(), ops.begin() + static_cast<long>(failed->first) + 1);
  std::string why = failed->second;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(120);
  for (size_t chunk = shortest.size() / 2; chunk >= 1 && std::chrono::steady_clock::now() < deadline;
       chunk /= 2) {
    for (size_t at = 0; at + chunk <= shortest.size() && std::chrono::steady_clock::now() < deadline;) {
      std::vector<Op> trial(shortest.begin(), shortest.begin() + static_cast<long>(at));
      trial.insert(trial.end(), shortest.begin() + static_cast<long>(at + chunk), shortest.end());
      if (const auto f = runner.Run(trial)) {
        shortest.assign(trial.begin(), trial.begin() + static_cast<long>(f->first) + 1);
        why = f->second;
      } else {
        at += chunk;
      }
    }
    if (chunk == 1) break;
  }
  std::string listing;
  for (size_t i = 0; i < shortest.size(); ++i)
    listing += fmt::format("  {:4d}. {}\n", i + 1, Describe(shortest[i]));
  ADD_FAILURE() << fmt::format(
      "service model: seed {} ({} operations): operation {} ({}) differs from the model: {}\n"
      "shortest failing sequence found ({} operations; rerun with --seed {} --verbose):\n{}last answer: {}",
      g_flags.seed, ops.size(), failed->first + 1, Describe(ops[failed->first]), failed->second,
      shortest.size(), g_flags.seed, listing, why);
}

TEST(ServiceModel, RandomOperationSequencesMatchTheModel) {
  CheckTheModel("sqlite", g_flags.operations,
                [](const fs::path& dir) { return (dir / "model.db").string(); });
}

// The same on PostgreSQL (issue 15): the server with --db postgresql://… on the tests' own cluster.
TEST(ServiceModel, RandomOperationSequencesMatchTheModelOnPostgres) {
  CheckTheModel("postgresql", g_flags.operations, [](const fs::path&) {
    std::string error;
    const std::string url = FreshPostgresDatabase("service_model", &error);
    EXPECT_FALSE(url.empty()) << error;
    return url;
  });
}

}  // namespace
}  // namespace astrocal::testing

int main(int argc, char** argv) {
  ::testing::InitGoogleTest(&argc, argv);
  auto& flags = astrocal::testing::g_flags;
  if (!astrocal::testing::ParseTestFlags(
          argc, argv, "service_model_test",
          {{"--seed", [&](const std::string& v) { flags.seed = std::stoull(v); }},
           {"--operations", [&](const std::string& v) { flags.operations = std::stoi(v); }}},
          {{"--verbose", [&] { flags.verbose = true; }}}))
    return 2;
  return RUN_ALL_TESTS();
}
