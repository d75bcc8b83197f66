// libFuzzer target: packets as a station streams them → SessionManager::Ingest, the path of README "Exactly
// once": the adapter's checks, the job's copy, the store (MemoryStorage here), the acknowledgement and the
// live estimate; and at will the finish that solves and stores the unit's calibration.
//
// An input is a run of packets, each: one flag byte, a 16-bit little-endian length, that many bytes of a
// serialized astrocal.v1.IngestRequest (fewer where the input ends). Flags: bit 0 sets the packet's sequence
// to the one the session expects next, bit 1 its session id to the open session's (so that mutated packets
// are not all refused at the door); bit 2 finishes the session after the packet; bit 3 sends the packet
// again. Each input opens a new session of the fuzz unit (fuzz_session.h) on a new session layer, so that an
// input replays alone exactly as it ran.
//
// What must hold: an acknowledgement names the packet's sequence (a repeat: the last one); a repeat of an
// acknowledged packet is acknowledged again; a refused packet changes nothing the station can see; storage
// holds exactly the acknowledged packets.
#include <google/protobuf/stubs/logging.h>
#include <spdlog/spdlog.h>

#include <cstdint>
#include <string>

#include "astrocal/v1/calibration.pb.h"
#include "auth.h"
#include "fuzz_session.h"
#include "memory_storage.h"
#include "metrics.h"
#include "session_manager.h"

namespace {

using namespace astrocal;

void Fail(const std::string& what) {
  fuzz::Fail("fuzz_ingest", what);
}

constexpr int kMaxPacketsPerInput = 64;

server::ServerConfig FuzzConfig() {
  server::ServerConfig config;
  config.estimator = EstimatorKind::kPaper;  // a finish in milliseconds, not the batch's factor graph
  config.limits.estimate_refresh_s = 0.0;    // the live estimate after every packet: no clock in the outcome
  return config;
}

// One station's view of the session layer. Every call into SessionManager is here, as the caller a server
// without a tokens file sees (auth.h): authorization is not what this target is about.
class Station {
 public:
  explicit Station(const server::ServerConfig& config) : manager_(storage_, config, metrics_) {
    v1::OpenSessionRequest open;
    *open.mutable_header() = fuzz::FuzzHeader();
    open.set_session_key("fuzz-station-1");
    Result<v1::OpenSessionResponse> opened = manager_.Open(caller_, open);
    if (!opened.ok()) Fail("the fuzz unit's session could not be opened: " + opened.status().ToString());
    session_id_ = opened->session_id();
  }

  const std::string& session_id() const { return session_id_; }
  Result<v1::IngestResponse> Ingest(const v1::IngestRequest& packet) {
    return manager_.Ingest(caller_, packet);
  }
  Result<v1::Calibration> Finish() { return manager_.Finish(caller_, session_id_); }
  // What the station can see of its session, once the layer is at rest: a live estimate asked for by an
  // earlier packet lands on the solve pool whenever it is done, and is not what a refused packet changed.
  std::string Seen() {
    manager_.WaitUntilIdle();
    Result<v1::Progress> p = manager_.Get(caller_, session_id_);
    if (!p.ok()) Fail("the open session is not found: " + p.status().ToString());
    return p->SerializeAsString();
  }
  int64_t StoredPackets() {
    int64_t n = 0;
    const Status st = storage_.ForEachPacket(session_id_, [&](int64_t, const std::string&) {
      ++n;
      return Status::Ok();
    });
    if (!st.ok()) Fail("the stored packets cannot be read: " + st.ToString());
    return n;
  }

 private:
  const server::Caller caller_ = server::AnonymousCaller();
  server::MemoryStorage storage_;
  server::Metrics metrics_;
  server::SessionManager manager_;
  std::string session_id_;
};

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const server::ServerConfig config = FuzzConfig();
  // The session layer's log lines, and protobuf's on a string field that is not UTF-8: thousands a second.
  static const bool quiet =
      (spdlog::set_level(spdlog::level::off), google::protobuf::SetLogHandler(nullptr), true);
  (void)quiet;
  Station station(config);
  int64_t acknowledged = 0;
  size_t pos = 0;
  for (int packets = 0; pos < size && packets < kMaxPacketsPerInput; ++packets) {
    const uint8_t flags = data[pos++];
    size_t length = 0;
    for (int b = 0; b < 2 && pos < size; ++b) length |= size_t{data[pos++]} << (8 * b);
    if (length > size - pos) length = size - pos;
    v1::IngestRequest packet;
    const bool parsed = packet.ParseFromArray(data + pos, static_cast<int>(length));
    pos += length;
    if (!parsed) continue;
    if (flags & 1) packet.set_sequence(acknowledged + 1);
    if (flags & 2) packet.set_session_id(station.session_id());

    const std::string before = station.Seen();
    const Result<v1::IngestResponse> answer = station.Ingest(packet);
    if (!answer.ok()) {
      if (station.Seen() != before)
        Fail("a refused packet changed the session: " + answer.status().ToString());
    } else {
      const int64_t expected = packet.sequence() <= acknowledged ? acknowledged : packet.sequence();
      if (answer->acknowledged_sequence() != expected || expected > acknowledged + 1)
        Fail("packet " + std::to_string(packet.sequence()) + " was acknowledged as " +
             std::to_string(answer->acknowledged_sequence()) + " after " + std::to_string(acknowledged));
      acknowledged = expected;
      if (flags & 8) {
        const std::string seen = station.Seen();
        const Result<v1::IngestResponse> again = station.Ingest(packet);
        if (!again.ok() || again->acknowledged_sequence() != acknowledged)
          Fail("an acknowledged packet sent again was not acknowledged again: " + again.status().ToString());
        if (station.Seen() != seen) Fail("a repeated packet changed the session");
      }
    }
    if (flags & 4) (void)station.Finish();
  }
  if (station.StoredPackets() != acknowledged)
    Fail(std::to_string(station.StoredPackets()) + " packets are stored, " + std::to_string(acknowledged) +
         " were acknowledged");
  return 0;
}
